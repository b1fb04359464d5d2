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
def agent_node(tmp_path: Path, env_node_stand_in):
    """``agent_node(fear_sync)``: an AgentNode with fear on, a sync every 5 steps, and no fear node at all."""

    def make(fear_sync: str, total_steps: int = 1000):
        params = {
            "fear_sync": fear_sync,
            "fear_sync_interval": SYNC_INTERVAL,
            "snapshot_timeout_s": 0.3,
            "fear_factor": 1.0,
            "learning_starts": 1,
            "batch_size": 2,
            "total_steps": total_steps,
            "checkpoint_interval": 0,
            "output_dir": str(tmp_path),
        }
        rclpy.init(args=ros_arguments("sync", params))
        from fear_ros.nodes.agent_node import AgentNode

        node = AgentNode()
        env_node_stand_in(node)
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


def spy_on_acting_and_training(node) -> list[tuple[str, int]]:
    """Record ('act', step) / ('train', step) in call order (the step the agent has ingested up to)."""
    calls: list[tuple[str, int]] = []
    act, train = node.agent.act, node.learning.train

    def spied_act(*args, **kwargs):
        calls.append(("act", node.step))
        return act(*args, **kwargs)

    def spied_train(*args, **kwargs):
        calls.append(("train", node.step))
        return train(*args, **kwargs)

    node.agent.act, node.learning.train = spied_act, spied_train
    return calls


@pytest.mark.parametrize(
    ("fear_sync", "first", "second"),
    [("exact", "train", "act"), ("pipelined", "act", "train")],
)
def test_exact_acts_after_the_steps_update_pipelined_before_it(agent_node, fear_sync, first, second):
    """Exact is the trainer's order (the action comes from the updated network); pipelined publishes the
    action first, so env_node steps while the Q update runs."""
    node, deliver = agent_node(fear_sync)
    calls = spy_on_acting_and_training(node)
    feed(node, deliver, 4)
    learnt = [call for call in calls if call[1] >= 1]  # record 1 is the reset: acted on, nothing to learn
    assert learnt == [(first, 1), (second, 1), (first, 2), (second, 2), (first, 3), (second, 3)]
    node.destroy_node()


def test_pipelined_sends_no_action_for_the_runs_last_record(agent_node):
    """The record that completes total_steps is learnt but not acted on: env_node gets no extra step."""
    node, deliver = agent_node("pipelined", total_steps=3)
    calls = spy_on_acting_and_training(node)
    feed(node, deliver, 4)
    assert node.finished and node.step == 3
    assert calls[-1] == ("train", 3) and ("act", 3) not in calls
    node.destroy_node()
