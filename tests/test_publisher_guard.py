"""Who may speak (issue 7, item 4): publishers beyond the expected ones are detected, and in strict mode ignored.

The pure rule first (names and the one-endpoint-per-name count), then the guard over a hand-built
graph, then real nodes in one process: a rogue node publishing fake catastrophes, danger scores and a
fake fear snapshot, and a second node under env_node's own name.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
import pytest
import rclpy
from rclpy.executors import SingleThreadedExecutor
from std_msgs.msg import Float32, Float32MultiArray, UInt8MultiArray

from fear_ros import topics
from fear_ros.nodes.diagnostics import RejectionCounter
from fear_ros.nodes.graph import UNKNOWN_NODE_NAME, Endpoint
from fear_ros.nodes.publisher_guard import (
    LIST_EVERY,
    UNTRUSTED,
    PublisherGuard,
    pipeline_topics,
    unexpected_publishers,
)
from fear_ros.nodes.record_publisher import RecordPublisher
from fear_ros.qos import DANGER_QOS, LATCHED_QOS, STEP_QOS
from fear_ros.records import EnvInfo, StepEvent
from msg_adapters.arrays import flat_parameters_to_msg
from msg_adapters.step_record import record_to_msg

ENV = Endpoint("env_node", "/", (1,))
AGENT = Endpoint("agent_node", "/", (2,))
ROGUE = Endpoint("rogue", "/", (3,))
IMPOSTER = Endpoint("env_node", "/", (4,))
TRUSTED = ("env_node", "agent_node")
INFO = EnvInfo("test/Vector-v0", (4,), "float32", 2)


# --- the pure rule ------------------------------------------------------------------------------


def test_only_nodes_of_trusted_names_are_expected():
    unexpected, held = unexpected_publishers([ENV, ROGUE, AGENT], TRUSTED)
    assert unexpected == [ROGUE]
    assert held == {"env_node": (1,), "agent_node": (2,)}
    assert unexpected_publishers([], TRUSTED) == ([], {})


def test_a_second_endpoint_under_a_trusted_name_is_unexpected_until_the_first_leaves():
    unexpected, held = unexpected_publishers([ENV], TRUSTED)
    assert unexpected == []
    # The imposter comes first in graph order, but the name is held by the endpoint that had it before.
    unexpected, held = unexpected_publishers([IMPOSTER, ENV], TRUSTED, held)
    assert unexpected == [IMPOSTER] and held == {"env_node": (1,)}
    # Without history the first in graph order holds the name.
    assert unexpected_publishers([IMPOSTER, ENV], TRUSTED)[0] == [ENV]
    # The first one gone (a killed env node's lease ran out), its successor holds the name.
    unexpected, held = unexpected_publishers([IMPOSTER], TRUSTED, held)
    assert unexpected == [] and held == {"env_node": (4,)}


def test_fully_qualified_entries_match_one_namespace_and_unknown_nodes_are_unexpected():
    robot1 = Endpoint("env_node", "/robot1", (5,))
    robot2 = Endpoint("env_node", "/robot2", (6,))
    unknown = Endpoint(UNKNOWN_NODE_NAME, "_NODE_NAMESPACE_UNKNOWN_", (7,))
    assert robot1.node == "/robot1/env_node" and ENV.node == "/env_node"
    assert unexpected_publishers([robot2, robot1], ("/robot1/env_node",))[0] == [robot2]
    assert unexpected_publishers([robot2], ("env_node",))[0] == []
    assert unexpected_publishers([unknown, ENV], TRUSTED)[0] == [unknown]
    assert not unknown.identified and ENV.identified


def test_pipeline_topics_are_each_sources_records_and_danger_scores_and_both_fear_models():
    guarded = pipeline_topics(["", "robot2"], ["env_node"], ["fear_node"])
    records = {"step_record", "observation", "reward", "catastrophe", "episode_event", "env_info"}
    fear = {"danger", "danger_stamped", "robot2/danger", "robot2/danger_stamped", "fear_model", "command_fear_model"}
    assert set(guarded) == records | {f"robot2/{name}" for name in records} | fear
    assert guarded["robot2/step_record"] == ("env_node",)
    assert guarded["danger"] == guarded["fear_model"] == guarded["command_fear_model"] == ("fear_node",)
    # Observe mode takes no records: a robot's own reward topic is not a rogue env node.
    assert set(pipeline_topics(["", "robot2"], ["env_node"], ["fear_node"], records=False)) == fear


# --- the guard over a hand-built graph ----------------------------------------------------------


class LogRecorder:
    """Stands in for a logger: keeps the warnings."""

    def __init__(self) -> None:
        self.warnings: list[str] = []

    def warning(self, message: str) -> None:
        self.warnings.append(message)


@dataclass
class Info:
    """What rclpy's TopicEndpointInfo offers the guard."""

    node_name: str
    node_namespace: str
    endpoint_gid: list[int]


class FakeGraph:
    """The few Node methods the guard calls, over a dict of publishers per topic."""

    def __init__(self) -> None:
        self.publishers: dict[str, list[Endpoint]] = {}
        self.logger = LogRecorder()
        self.queries = 0
        self.queried: list[str] = []
        self.timers: list[tuple[float, Callable]] = []

    def get_logger(self) -> LogRecorder:
        return self.logger

    def resolve_topic_name(self, topic: str) -> str:
        return f"/{topic}"

    def create_timer(self, period: float, callback: Callable) -> None:
        self.timers.append((period, callback))

    def get_publishers_info_by_topic(self, topic: str) -> list[Info]:
        self.queries += 1
        self.queried.append(topic)
        return [Info(e.node_name, e.node_namespace, list(e.gid)) for e in self.publishers.get(topic, [])]

    def count_publishers(self, topic: str) -> int:
        return len(self.publishers.get(topic, []))


def guard_on(graph: FakeGraph, strict: bool, period_s: float = 1.0) -> PublisherGuard:
    rejections = RejectionCounter(graph)
    rejections.logger = LogRecorder()  # the graph's logger keeps the guard's warnings only
    return PublisherGuard(graph, {"catastrophe": TRUSTED}, rejections, strict, period_s)


def test_strict_guard_quarantines_a_topic_while_a_rogue_publishes_there():
    graph = FakeGraph()
    graph.publishers["/catastrophe"] = [ENV]
    guard = guard_on(graph, strict=True)
    assert guard.admit("catastrophe")
    graph.publishers["/catastrophe"].append(ROGUE)
    # No timer tick in between: the changed publisher count makes the guard look again at once.
    assert not guard.admit("catastrophe") and not guard.admit("catastrophe")
    assert guard.rejections.counts[("catastrophe", UNTRUSTED)] == 2
    queries = graph.queries
    guard.admit("catastrophe")
    assert graph.queries == queries, "an unchanged count needs no graph query"
    guard.check()
    guard.check()
    assert len(graph.logger.warnings) == 1 and "'/rogue'" in graph.logger.warnings[0]
    assert "ignored" in graph.logger.warnings[0]
    assert guard.as_values() == {"unexpected_publishers": 1, "unexpected_publishers/catastrophe": 1}
    graph.publishers["/catastrophe"].remove(ROGUE)
    assert guard.admit("catastrophe")
    assert guard.as_values() == {"unexpected_publishers": 0, "unexpected_publishers/catastrophe": 0}


def test_the_timer_looks_at_one_topic_per_tick_and_lists_it_when_its_count_changed_or_in_a_listing_round():
    # Ten graph queries in one callback held up the records queued behind it: the checks are spread out, and
    # between listing rounds a topic whose publisher count is unchanged (and all expected) is not listed.
    graph = FakeGraph()
    graph.publishers["/reward"] = [ENV, ROGUE]
    graph.publishers["/danger"] = [ENV]
    guard = PublisherGuard(graph, {t: TRUSTED for t in ("catastrophe", "reward", "danger")}, RejectionCounter(graph))
    [(period, tick)] = graph.timers
    assert period == pytest.approx(1.0 / 3)
    tick()
    assert graph.queried == ["/catastrophe"] and guard.as_values()["unexpected_publishers"] == 0
    tick()
    tick()
    assert graph.queried == ["/catastrophe", "/reward", "/danger"], "the first round lists every topic"
    assert guard.as_values()["unexpected_publishers/reward"] == 1
    graph.queried.clear()
    graph.publishers["/catastrophe"] = [ROGUE]  # a publisher came
    for _ in range(3):
        tick()
    assert graph.queried == ["/catastrophe", "/reward"], "a changed count, and a topic with a rogue, are listed"
    graph.queried.clear()
    graph.publishers["/danger"] = [ROGUE]  # one publisher gone, another come: the count stays 1
    for _ in range(3 * (LIST_EVERY - 2)):
        tick()
    assert "/danger" not in graph.queried and guard.as_values()["unexpected_publishers"] == 2
    for _ in range(3):
        tick()
    assert graph.queried[-3:] == ["/catastrophe", "/reward", "/danger"], "the listing round finds the swap"
    assert guard.as_values()["unexpected_publishers"] == 3


def test_without_strict_mode_a_rogue_is_only_reported():
    graph = FakeGraph()
    graph.publishers["/catastrophe"] = [ENV, ROGUE, IMPOSTER]
    guard = guard_on(graph, strict=False)
    assert guard.as_values() == {"unexpected_publishers": 0}
    assert guard.admit("catastrophe")
    guard.check()
    assert guard.admit("catastrophe") and not guard.rejections.counts
    assert guard.as_values() == {"unexpected_publishers": 2, "unexpected_publishers/catastrophe": 2}
    rogue, imposter = graph.logger.warnings
    assert "'/rogue', not one of ['env_node', 'agent_node']" in rogue and "not enforced" in rogue
    assert "second publisher of node '/env_node'" in imposter


def test_a_publisher_of_no_known_node_is_quarantined_at_once_and_reported_after_a_period():
    graph = FakeGraph()
    graph.publishers["/catastrophe"] = [ENV, Endpoint(UNKNOWN_NODE_NAME, "_NODE_NAMESPACE_UNKNOWN_", (9,))]
    guard = guard_on(graph, strict=True, period_s=0.05)
    assert not guard.allows("catastrophe")
    guard.check()
    assert graph.logger.warnings == [] and guard.as_values() == {"unexpected_publishers": 0}
    time.sleep(0.06)
    guard.check()
    assert len(graph.logger.warnings) == 1 and "no known ROS node" in graph.logger.warnings[0]
    assert guard.as_values()["unexpected_publishers/catastrophe"] == 1


# --- real nodes in one process ------------------------------------------------------------------


@pytest.fixture(params=[True, False], ids=["strict", "lenient"])
def strict(request) -> bool:
    return request.param


@pytest.fixture
def ros(tmp_path, strict):
    args = ["test", "--ros-args", "-p", f"strict_publishers:={str(strict).lower()}"]
    for name, value in [
        ("fear_radius", 3),
        ("fear_factor", 0.0),
        ("learning_starts", 1_000_000),
        ("holdout_fraction", 0.0),
        ("output_dir", tmp_path),
    ]:
        args += ["-p", f"{name}:={value}"]
    rclpy.init(args=args)
    executor = SingleThreadedExecutor()
    yield executor
    for node in executor.get_nodes():
        executor.remove_node(node)
        node.destroy_node()
    executor.shutdown(timeout_sec=1.0)
    rclpy.try_shutdown()


def spin_until(executor: SingleThreadedExecutor, condition: Callable[[], bool], timeout: float = 10.0) -> None:
    deadline = time.monotonic() + timeout
    while not condition():
        assert time.monotonic() < deadline, "timed out"
        executor.spin_once(timeout_sec=0.01)


def spin_for(executor: SingleThreadedExecutor, seconds: float) -> None:
    deadline = time.monotonic() + seconds
    while time.monotonic() < deadline:
        executor.spin_once(timeout_sec=0.01)


def add_node(executor: SingleThreadedExecutor, name: str):
    node = rclpy.create_node(name)
    executor.add_node(node)
    return node


def publish_steps(records: RecordPublisher, count: int, first_event: StepEvent = StepEvent.STEP) -> None:
    """Harmless records: no catastrophe."""
    for i in range(count):
        event = first_event if i == 0 else StepEvent.STEP
        records.publish(np.full(4, records.count, np.float32), 0.0, False, event)


def fake_catastrophe(index: int) -> UInt8MultiArray:
    """A well-formed packed record saying record ``index`` was a catastrophe."""
    return record_to_msg(index, np.zeros(4, np.float32), 0.0, True, StepEvent.STEP, "float32")


def start_guarded(ros: SingleThreadedExecutor, node_class: type, learner_ready: Callable[[Any], bool]):
    """An env-side record publisher and a guarded node, spun until the node has built its learner
    (``learner_ready``) and subscribes to the records; the guard's warnings go to a LogRecorder."""
    records = RecordPublisher(add_node(ros, "env_node"), INFO)
    node = node_class()
    ros.add_node(node)
    log = node.publisher_guard.logger = LogRecorder()
    spin_until(ros, lambda: learner_ready(node) and records.subscriber_count() >= 1)
    return records, node, log


def diagnostics_of(node) -> dict:
    published = []
    node.diagnostics.publish = lambda values, *args, **kwargs: published.append(values)
    node._publish_diagnostics()
    return published[-1]


@pytest.mark.slow
def test_rogue_catastrophes_and_danger_scores_are_detected_and_in_strict_mode_never_reach_the_fear_buffers(ros, strict):
    from fear_ros.nodes.fear_node import FearNode

    records, fear, log = start_guarded(ros, FearNode, lambda node: node.learner is not None)
    publish_steps(records, 5, StepEvent.RESET)
    spin_until(ros, lambda: fear.steps == 4)  # the expected publisher alone: its records are learnt from

    rogue = add_node(ros, "rogue")
    fake_records = rogue.create_publisher(UInt8MultiArray, topics.STEP_RECORD, STEP_QOS)
    fake_danger = rogue.create_publisher(Float32, topics.DANGER, DANGER_QOS)
    spin_until(ros, lambda: fake_records.get_subscription_count() >= 1)
    for index in range(1, 21):  # 6..20 come before the env's own records 6..20, as catastrophes
        fake_records.publish(fake_catastrophe(index))
        fake_danger.publish(Float32(data=1.0))
    assembler = fear.sources[0].assembler
    untrusted = ("step_record", UNTRUSTED)
    spin_until(ros, lambda: fear.rejections.counts[untrusted] == 20 if strict else fear.steps == 19)
    publish_steps(records, 15)
    spin_until(ros, lambda: fear.rejections.counts[untrusted] == 35 if strict else assembler.stats.duplicates == 20)
    buffers = fear.learner.buffers
    if strict:
        # Quarantined: the rogue's catastrophes and the env's own are dropped alike; nothing is labelled.
        assert fear.steps == 4 and buffers.counts.catastrophes == 0 and len(buffers.danger) == 0
    else:
        assert buffers.counts.catastrophes == 15 and len(buffers.danger) > 0  # what the rogue would do

    # The danger topic is only seen by the periodic check, and an endpoint whose node name rmw has not
    # learnt yet is reported a period later: wait for both rather than for a fixed time.
    guard_values = fear.publisher_guard.as_values
    spin_until(ros, lambda: guard_values().get("unexpected_publishers/step_record") == 1)
    spin_until(ros, lambda: guard_values().get("unexpected_publishers/danger") == 1)
    spin_for(ros, 1.1)  # more checks: still one warning per (topic, node)
    values = diagnostics_of(fear)
    assert values["unexpected_publishers/step_record"] == values["unexpected_publishers/danger"] == 1
    assert values["unexpected_publishers"] == 2 and "unexpected_publishers/observation" not in values
    assert sorted(line.split("'")[1] for line in log.warnings) == ["danger", "step_record"]
    assert all("node '/rogue'" in line for line in log.warnings)

    # The rogue gone, the quarantine is lifted: the env's records are learnt from again.
    steps = fear.steps
    ros.remove_node(rogue)
    rogue.destroy_node()
    spin_until(ros, lambda: fear.publisher_guard.as_values()["unexpected_publishers"] == 0)
    publish_steps(records, 3)
    spin_until(ros, lambda: fear.steps == steps + 3)
    if strict:
        assert len(buffers.danger) == 0 and values[f"rejected/step_record/{UNTRUSTED}"] == 35


def test_a_rogue_fear_snapshot_is_detected_and_in_strict_mode_never_loads_into_the_agents_replica(ros, strict):
    from fear_ros.nodes.agent_node import AgentNode

    _, agent, log = start_guarded(ros, AgentNode, lambda node: node.replica is not None)
    original = agent.replica.flat_parameters().copy()

    rogue = add_node(ros, "rogue")
    fake_snapshot = rogue.create_publisher(Float32MultiArray, topics.FEAR_MODEL, LATCHED_QOS)
    fake_records = rogue.create_publisher(UInt8MultiArray, topics.STEP_RECORD, STEP_QOS)
    spin_until(ros, lambda: min(fake_snapshot.get_subscription_count(), fake_records.get_subscription_count()) > 0)
    fake = np.full(original.size, 0.5, np.float32)
    fake_snapshot.publish(flat_parameters_to_msg(fake, 1_000_000, agent.replica.fingerprint))
    fake_records.publish(fake_catastrophe(1))
    if strict:
        spin_until(ros, lambda: len(agent.rejections.counts) == 2)
        assert agent.rejections.counts == {("fear_model", UNTRUSTED): 1, ("step_record", UNTRUSTED): 1}
        assert agent.replica_step == 0 and np.array_equal(agent.replica.flat_parameters(), original)
    else:
        spin_until(ros, lambda: agent.replica_step == 1_000_000)  # what the rogue would do
        assert np.array_equal(agent.replica.flat_parameters(), fake)

    spin_until(ros, lambda: agent.publisher_guard.as_values()["unexpected_publishers"] == 2)
    values = diagnostics_of(agent)
    assert values["unexpected_publishers/fear_model"] == values["unexpected_publishers/step_record"] == 1
    assert sorted(line.split("'")[1] for line in log.warnings) == ["fear_model", "step_record"]


def test_a_second_node_under_the_env_nodes_name_is_detected_by_the_count_rule(ros, strict):
    from fear_ros.nodes.fear_node import FearNode

    _, fear, log = start_guarded(ros, FearNode, lambda node: node.learner is not None)
    guard = fear.publisher_guard
    guard.check()
    assert guard.as_values() == {"unexpected_publishers": 0}
    genuine = guard.watches["step_record"].incumbents
    assert list(genuine) == ["env_node"]

    imposter = add_node(ros, "env_node")
    fake_records = imposter.create_publisher(UInt8MultiArray, topics.STEP_RECORD, STEP_QOS)
    spin_until(ros, lambda: fake_records.get_subscription_count() >= 1)
    fake_records.publish(fake_catastrophe(1))
    spin_until(ros, lambda: guard.as_values().get("unexpected_publishers/step_record") == 1)
    assert guard.watches["step_record"].incumbents == genuine, "the node that had the name keeps it"
    assert guard.as_values()["unexpected_publishers"] == 1
    assert len(log.warnings) == 1 and "second publisher of node '/env_node'" in log.warnings[0]
    released = fear.sources[0].assembler.stats
    if strict:
        spin_until(ros, lambda: fear.rejections.counts[("step_record", UNTRUSTED)] == 1)
        assert released.released == 0
    else:
        spin_until(ros, lambda: released.released == 1)  # taken as record 1
