"""fear_node's training schedule: 'exact' trains each record's update before the next record; 'pipelined'
labels and scores a record as it arrives and then takes a training turn: every record already queued is
taken and scored first, then one owed update runs (a zero-period timer brings the next turn). At most
MAX_TRAINING_DEBT updates are owed, older ones skipped and counted; snapshots carry the step trained up to.

The queued bursts are real: records published over DDS while the node does not spin."""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import pytest
import rclpy
from std_msgs.msg import UInt8MultiArray

from fear_ros.qos import STEP_QOS
from fear_ros.records import EnvInfo, StepEvent
from msg_adapters.env_info import env_info_to_msg
from msg_adapters.step_record import record_to_msg
from tests.configs import ros_arguments

INFO = EnvInfo("test/Vector-v0", (4,), "float32", 2)
SYNC_INTERVAL = 5


@pytest.fixture
def fear_node(tmp_path: Path):
    """``fear_node(fear_sync)``: a FearNode on a 4-float env (fear radius 2, batch 2), fed by hand."""

    def make(fear_sync: str):
        params = {
            "fear_sync": fear_sync,
            "fear_sync_interval": SYNC_INTERVAL,
            "fear_radius": 2,
            "fear_batch_size": 2,
            "fear_warmup_steps": 0,
            "fear_checkpoint_interval": 0,
            "output_dir": str(tmp_path),
        }
        rclpy.init(args=ros_arguments("fear_training", params))
        from fear_ros.nodes.fear_node import FearNode

        node = FearNode()
        receive = {s.topic_name: s.callback for s in node.subscriptions}
        receive["/env_info"](env_info_to_msg(INFO))
        receive = {s.topic_name: s.callback for s in node.subscriptions}
        snapshots: list[int] = []
        publish = node.snapshot_publisher.publish
        node.snapshot_publisher.publish = lambda msg: (snapshots.append(snapshot_step(msg)), publish(msg))
        dangers: list[float] = []
        for publisher in node.danger_publishers.values():
            plain = publisher.publish
            publisher.publish = lambda msg, plain=plain: (dangers.append(msg.data), plain(msg))
        return node, receive["/step_record"], snapshots, dangers

    yield make
    rclpy.try_shutdown()


def snapshot_step(msg) -> int:
    """The step a fear_model snapshot says its parameters were taken at."""
    return int(msg.layout.dim[0].label.split("step=")[1].split()[0])


def feed(deliver, records: int, start: int = 1) -> None:
    """Records 1.. of episodes of 4 steps, the last step of each a catastrophe (so D_D and D_S both fill)."""
    for index in range(start, start + records):
        position = (index - 1) % 5
        event = StepEvent.RESET if position == 0 else (StepEvent.TERMINATED if position == 4 else StepEvent.STEP)
        observation = np.full(4, index % 7, np.float32)
        deliver(record_to_msg(index, observation, 1.0, position == 4, event, "float32"))


def spin_until(node, condition, timeout_s: float = 20.0) -> None:
    deadline = time.monotonic() + timeout_s
    while not condition():
        assert time.monotonic() < deadline, "condition not reached"
        rclpy.spin_once(node, timeout_sec=0.05)


def test_exact_trains_each_record_before_the_next(fear_node):
    node, deliver, snapshots, dangers = fear_node("exact")
    feed(deliver, 40)
    assert node.steps == 32  # 40 records, 8 of them episode starts (no step)
    assert node.trained_steps == node.steps and node.learner.updates > 0
    assert snapshots == [5, 10, 15, 20, 25, 30]  # every sync step, as its record arrived
    assert len(dangers) == 40
    node.destroy_node()


def test_pipelined_trains_a_record_that_did_not_queue_at_once_as_exact_does(fear_node):
    node, deliver, snapshots, dangers = fear_node("pipelined")
    feed(deliver, 40)  # handed over one by one: nothing is ever queued behind a record
    assert node.trained_steps == node.steps == 32 and node.learner.updates > 0
    assert snapshots == [5, 10, 15, 20, 25, 30] and len(dangers) == 40
    assert node.training_timer.is_canceled()  # nothing owed
    node.destroy_node()


@pytest.mark.parametrize("fear_sync", ["exact", "pipelined"])
def test_a_catastrophe_records_danger_goes_out_before_its_window_is_fsynced(fear_node, fear_sync):
    """Labelling a catastrophe fsyncs its window (ms on a busy disk); the record's danger must not wait for it."""
    node, deliver, _, dangers = fear_node(fear_sync)
    events: list[tuple[str, int]] = []
    append = node.danger_log.append
    node.danger_log.append = lambda states: (events.append(("logged", len(dangers))), append(states))
    feed(deliver, 10)  # two episodes, each ending in a catastrophe (records 5 and 10)
    assert events == [("logged", 5), ("logged", 10)], "each window logged after its own record's danger"
    assert node.danger_log.entries == 2 and len(dangers) == 10
    node.destroy_node()


def publish_burst(node, records: int, start: int = 1) -> None:
    """Publish records over DDS from another node without letting ``node`` spin: they queue for it."""
    sender = rclpy.create_node("burst_sender")
    publisher = sender.create_publisher(UInt8MultiArray, "/step_record", STEP_QOS)
    deadline = time.monotonic() + 10
    while publisher.get_subscription_count() == 0:
        assert time.monotonic() < deadline, "fear_node's record subscription never matched"
        time.sleep(0.01)
    feed(publisher.publish, records, start)
    time.sleep(0.3)  # delivered into fear_node's queue
    sender.destroy_node()


def test_pipelined_scores_a_queued_burst_at_once_and_trains_the_owed_steps_in_between(fear_node):
    node, _, snapshots, dangers = fear_node("pipelined")
    publish_burst(node, 40)
    spin_until(node, lambda: node.steps > 0)  # the first record's callback takes the other 39, trains once
    assert len(dangers) == 40 and node.steps == 32 and node.trained_steps == 1
    assert len(node.learner.buffers.danger) > 0 and not node.training_timer.is_canceled()
    spin_until(node, lambda: node.trained_steps == node.steps)
    assert node.learner.updates > 0 and node.skipped_updates == 0
    assert snapshots == [5, 10, 15, 20, 25, 30]  # each carries the step its model was trained up to
    assert node.training_timer.is_canceled()  # idle: nothing owed
    node.destroy_node()


def test_a_queued_burst_is_scored_before_its_windows_are_fsynced_and_trained_on_only_after(fear_node):
    """The env publishes its reset right after a catastrophe: that record's danger must not wait for the fsync
    either, and no fear update may run on a window that is not on disk yet."""
    node, _, _, dangers = fear_node("pipelined")
    logged: list[tuple[int, int, int]] = []  # (dangers published, fear updates, log entries before) per append
    append = node.danger_log.append
    node.danger_log.append = lambda states: (
        logged.append((len(dangers), node.trained_steps, node.danger_log.entries)),
        append(states),
    )
    publish_burst(node, 10)  # catastrophes at records 5 and 10, all ten queued
    spin_until(node, lambda: node.steps > 0)
    assert logged == [(10, 0, 0), (10, 0, 1)], "both windows after every queued danger, before any update"
    assert node.trained_steps == 1 and node.learner.buffers.counts.danger == 4  # k_r = 2 states per window
    node.save()
    assert node.danger_log.entries == 2
    node.destroy_node()


def test_records_before_env_info_and_those_queued_meanwhile_are_labelled_in_publication_order(tmp_path, monkeypatch):
    """Composed, env_info can come after the first records (the record subscription exists from the start): the
    held ones are handed on first, and what queued meanwhile (a training turn takes it) after them, none lost."""
    from fear_ros.nodes.node_main import FearRosNode

    monkeypatch.setattr(FearRosNode, "composed", True)
    params = {"fear_sync": "pipelined", "fear_radius": 2, "fear_batch_size": 2, "fear_warmup_steps": 0}
    rclpy.init(args=ros_arguments("fear_training", {**params, "output_dir": str(tmp_path)}))
    try:
        from fear_ros.nodes.fear_node import FearNode

        node = FearNode()
        receive = {s.topic_name: s.callback for s in node.subscriptions}
        feed(receive["/step_record"], 10)  # held: env_info not known yet
        publish_burst(node, 10, start=11)  # queued in the subscription meanwhile
        receive["/env_info"](env_info_to_msg(INFO))
        spin_until(node, lambda: node.steps == 16 and node.trained_steps == node.steps)
        stats = node.sources[0].assembler.stats
        assert (stats.released, stats.duplicates, stats.lost) == (20, 0, 0)
        assert node.learner.buffers.counts.catastrophes == 4  # records 5, 10, 15 and 20
        node.destroy_node()
    finally:
        rclpy.try_shutdown()


def test_pipelined_owes_at_most_max_training_debt_steps_and_counts_what_it_skipped(fear_node, monkeypatch):
    monkeypatch.setattr("fear_ros.nodes.fear_node.MAX_TRAINING_DEBT", 10)
    node, _, _, dangers = fear_node("pipelined")
    publish_burst(node, 40)
    spin_until(node, lambda: node.steps > 0)
    assert node.steps == 32 and len(dangers) == 40
    assert node.steps - node.trained_steps == 10 - 1  # 10 owed when the burst was taken, then one turn
    assert node.skipped_updates == 32 - 10
    spin_until(node, lambda: node.trained_steps == node.steps)
    assert node.skipped_updates == 32 - 10  # paid, none skipped since
    node.destroy_node()


def test_the_run_plan_gives_an_exact_agent_an_exact_fear_node(tmp_path: Path):
    from fear_ros.run_plan import RunRequest, plan_run
    from tests.configs import CONFIG_DIR

    def fear_sync(agent_sync: str | None) -> str:
        parameters = {"agent_node": {"fear_sync": agent_sync}} if agent_sync else {}
        request = RunRequest(str(CONFIG_DIR / "cartpole.yaml"), str(tmp_path / str(agent_sync)), parameters=parameters)
        plan = plan_run(request)
        return plan.files[plan.params_path]["/**/fear_node"]["ros__parameters"]["fear_sync"]

    assert fear_sync("exact") == "exact"
    assert fear_sync(None) == "pipelined"


def test_the_stamped_danger_carries_the_records_time_and_is_built_only_for_a_subscriber(fear_node):
    """danger_stamped keeps no history: with nobody subscribed fear_node skips it, with a subscriber every record's
    score goes out stamped with the record's own time, equal to the plain danger."""
    from geometry_msgs.msg import Vector3Stamped

    from fear_ros.qos import DANGER_QOS
    from msg_adapters.danger import stamped_danger_from_msg

    node, deliver, _, dangers = fear_node("exact")
    (stamped_publisher,) = node.stamped_danger_publishers.values()
    built = []
    publish = stamped_publisher.publish
    stamped_publisher.publish = lambda msg: (built.append(msg), publish(msg))
    feed(deliver, 5)
    assert len(dangers) == 5 and built == []

    listener = rclpy.create_node("stamped_danger_listener")
    received: list[tuple[float, int]] = []
    listener.create_subscription(
        Vector3Stamped, "/danger_stamped", lambda msg: received.append(stamped_danger_from_msg(msg)), DANGER_QOS
    )
    spin_until(listener, lambda: stamped_publisher.get_subscription_count() == 1)
    stamps = [1_700_000_000_000_000_000 + 100_000_000 * k for k in range(6, 11)]
    for index, stamp_ns in zip(range(6, 11), stamps, strict=True):
        observation = np.full(4, index % 7, np.float32)
        deliver(record_to_msg(index, observation, 1.0, False, StepEvent.STEP, "float32", stamp_ns=stamp_ns))
    spin_until(listener, lambda: len(received) == 5)
    assert [stamp for _, stamp in received] == stamps
    assert [score for score, _ in received] == pytest.approx(dangers[5:], abs=0)
    listener.destroy_node()
