"""agent_node's fear_sync: 'exact' waits at each sync step for that step's fear snapshot (and gives up after
snapshot_timeout_s, a stale sync); 'pipelined' never waits and counts a replica over one interval old as late."""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import pytest
import rclpy

from fear_ros.records import EnvInfo, StepEvent
from msg_adapters.env_info import env_info_to_msg
from msg_adapters.step_record import record_to_msg
from tests.configs import ros_arguments

INFO = EnvInfo("test/Vector-v0", (4,), "float32", 2)
SYNC_INTERVAL = 5


@pytest.fixture
def agent_node(tmp_path: Path):
    """``agent_node(fear_sync)``: an AgentNode with fear on, a sync every 5 steps, and no fear node at all."""

    def make(fear_sync: str):
        params = {
            "fear_sync": fear_sync,
            "fear_sync_interval": SYNC_INTERVAL,
            "snapshot_timeout_s": 0.3,
            "fear_factor": 1.0,
            "learning_starts": 1,
            "batch_size": 2,
            "total_steps": 1000,
            "checkpoint_interval": 0,
            "output_dir": str(tmp_path),
        }
        rclpy.init(args=ros_arguments("sync", params))
        from fear_ros.nodes.agent_node import AgentNode

        node = AgentNode()
        receive = {s.topic_name: s.callback for s in node.subscriptions}
        receive["/env_info"](env_info_to_msg(INFO))
        receive = {s.topic_name: s.callback for s in node.subscriptions}
        return node, receive["/step_record"]

    yield make
    rclpy.try_shutdown()


def feed(node, deliver, records: int, start: int = 1) -> None:
    for index in range(start, start + records):
        event = StepEvent.RESET if index == 1 else StepEvent.STEP
        deliver(record_to_msg(index, np.full(4, index, np.float32), 1.0, False, event, "float32"))


def test_exact_waits_for_the_sync_steps_snapshot_then_gives_up_as_a_stale_sync(agent_node):
    node, deliver = agent_node("exact")
    feed(node, deliver, 12)
    assert node.step == SYNC_INTERVAL, "blocked at the first sync step: its snapshot has not come"
    deadline = time.monotonic() + 10
    while node.step < 11:  # the 0.1 s timer retries; after snapshot_timeout_s it trains on the old replica
        assert time.monotonic() < deadline, node.step
        rclpy.spin_once(node, timeout_sec=0.05)
    # Given up once, it waits no more: at step 10 the replica (still step 0's) is late, not awaited.
    assert node.stale_syncs == 1 and node.late_syncs == 1
    node.destroy_node()


def test_pipelined_never_waits_and_counts_a_replica_over_one_interval_old_as_late(agent_node):
    node, deliver = agent_node("pipelined")
    feed(node, deliver, 12)
    assert node.step == 11 and node.stale_syncs == 0, "every record was learnt at once, no snapshot awaited"
    # The replica is still the one built at start (step 0): at step 5 it is one interval old (on time), at 10 late.
    assert node.late_syncs == 1
    node.destroy_node()
