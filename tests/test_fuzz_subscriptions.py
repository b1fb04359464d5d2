"""Hostile input (issue 7, item 2): seeded fuzzing of every subscription callback of every node.

Valid and bad messages are mixed (wrong lengths and shapes, NaN/inf, wrong image encodings, huge
arrays, out-of-range actions and events, duplicated and reordered records) and handed to the
callbacks of nodes built in this process, taken from ``node.subscriptions`` as the executor takes
them. Every test checks three claims: no exception escapes a callback; no buffer (replay, danger /
safe, the robot's state readings) holds anything of a bad message; the per-(topic, kind) rejection
counts equal the bad messages of each kind that were sent, with one log line per (topic, kind).
The last test does the same over real DDS and reads the counts from the diagnostics topic.
"""

from __future__ import annotations

import array
import contextlib
import json
import math
import time
from collections import Counter
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from functools import cache
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import rclpy
import yaml
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import Twist
from nav_msgs.msg import Odometry
from rclpy.executors import SingleThreadedExecutor
from sensor_msgs.msg import Image, LaserScan
from std_msgs.msg import (
    Bool,
    Float32,
    Float32MultiArray,
    Float64MultiArray,
    Int32,
    MultiArrayDimension,
    String,
    UInt8,
    UInt8MultiArray,
    UInt64,
)

from fear_ros.nodes.diagnostics import rejection_counts, status_values
from fear_ros.records import EnvInfo, ExecutedCommand, StepEvent, StepRecord
from fear_ros.rules.robot import RobotInterface
from msg_adapters import KINDS, MessageRejected, arrays, image, laser
from msg_adapters.composite import StatePart
from msg_adapters.env_info import env_info_to_msg
from msg_adapters.observation import observation_to_msg
from msg_adapters.odometry import OdometryAdapter, quaternion_from_yaw
from msg_adapters.step_record import HEADER_BYTES, LABEL, LABEL_V2, record_to_msg
from tests.configs import ros_arguments

SEED = 20240607
CONFIG = Path(__file__).resolve().parents[1] / "config" / "robot_sim.yaml"
FLOAT32_MAX = float(np.finfo(np.float32).max)
#: Subscriptions rclpy makes by itself (the time source's, under use_sim_time): not the nodes' input.
RCLPY_TOPICS = {"/clock"}

VECTOR_INFO = EnvInfo("fuzz/Vector-v0", (4,), "float32", 2)
IMAGE_INFO = EnvInfo("fuzz/Image-v0", (2, 40, 40), "uint8", 3)  # the smallest stack the Nature CNN takes is 36x36

#: A message and what the node must make of it: ``None`` to accept it, else the rejection kind.
Fuzzed = tuple[Any, str | None]


# --- helpers ------------------------------------------------------------------------------------


class LogRecorder:
    """Stands in for a node's logger inside its RejectionCounter: keeps the warnings."""

    def __init__(self) -> None:
        self.warnings: list[str] = []

    def warning(self, message: str) -> None:
        self.warnings.append(message)


def watch_rejections(node: Any) -> LogRecorder:
    node.rejections.logger = LogRecorder()
    return node.rejections.logger


def assert_counted(node: Any, expected: Counter, log: LogRecorder) -> None:
    """Counts per (topic, kind) as sent, as diagnostics values too, and logged once per (topic, kind)."""
    counter = node.rejections
    assert dict(counter.counts) == dict(expected)
    assert counter.as_values() == {f"rejected/{topic}/{kind}": n for (topic, kind), n in sorted(expected.items())}
    assert len(log.warnings) == len(expected), "one log line per (topic, kind), however many messages"
    for topic, kind in expected:
        assert sum(f"'{topic}' ({kind})" in line for line in log.warnings) == 1
    assert {kind for _, kind in expected} <= KINDS | {"duplicate", "unexpected", "changed"}


def fuzzed_node(ros: Callable[..., None], make_node: Callable[[], Any], *seed: int) -> tuple[Any, Any, LogRecorder]:
    """``ros()``, the node ``make_node()`` builds, a generator seeded by ``[SEED, *seed]`` and its rejection log."""
    ros()
    rng = np.random.default_rng([SEED, *seed])
    node = make_node()
    return node, rng, watch_rejections(node)


@contextlib.contextmanager
def fuzzed_from_params(params: Path, make_node: Callable[[], Any], *seed: int) -> Iterator[tuple[Any, ...]]:
    """rclpy on a parameter file, the node ``make_node()`` builds, a generator seeded by ``[SEED, *seed]``,
    its rejection log and its callbacks; the node destroyed and rclpy shut down afterwards."""
    rclpy.init(args=["fuzz", "--ros-args", "--params-file", str(params)])
    try:
        node = make_node()
        yield node, np.random.default_rng([SEED, *seed]), watch_rejections(node), callbacks(node)
        node.destroy_node()
    finally:
        rclpy.try_shutdown()


def callbacks(node: Any) -> dict[str, Callable]:
    """The node's subscription callbacks by resolved topic name (rclpy's own subscriptions left out)."""
    return {s.topic_name: s.callback for s in node.subscriptions if s.topic_name not in RCLPY_TOPICS}


def finite_and_shaped(values: np.ndarray, shape: tuple[int, ...]) -> bool:
    values = np.asarray(values)
    return values.shape == shape and bool(np.isfinite(values.astype(np.float64)).all())


@pytest.fixture
def ros(tmp_path: Path) -> Iterator[Callable[..., None]]:
    """``ros(*extra_args)`` inits rclpy with small buffers and no learning; shut down at teardown."""

    def init(*extra: str) -> None:
        params = {
            "env_id": "CartPole-v0",
            "wait_for_subscribers": 0,
            "fear_radius": 5,
            "fear_factor": 0.0,
            "fear_warmup_steps": 1_000_000,
            "learning_starts": 1_000_000,
            "holdout_fraction": 0.0,
            "replay_capacity": 2000,
            "danger_capacity": 2000,
            "safe_capacity": 2000,
            "output_dir": str(tmp_path),
        }
        rclpy.init(args=[*ros_arguments("fuzz", params), *extra])

    yield init
    rclpy.try_shutdown()


# --- the diagnostics keys -----------------------------------------------------------------------


def test_rejection_counter_values_and_one_log_line_per_kind(ros):
    from fear_ros.nodes.diagnostics import RejectionCounter

    ros()
    node = rclpy.create_node("fuzz_counter")
    counter = RejectionCounter(node)
    counter.logger = log = LogRecorder()
    for _ in range(1000):
        counter.reject("robot2/reward", "nan", "NaN reward")
    counter.reject("action", "range", "action 9 outside [0, 2)")
    counter.reject("action", "range", "action -1 outside [0, 2)")
    values = counter.as_values()
    assert values == {"rejected/action/range": 2, "rejected/robot2/reward/nan": 1000}
    assert list(values) == sorted(values)
    assert len(log.warnings) == 2 and counter.total == 1002
    # what a subscriber of the diagnostics topic reads back (values travel as strings)
    received = {"steps": "3", "rejected": "1002", **{k: str(v) for k, v in values.items()}}
    assert rejection_counts(received) == {("action", "range"): 2, ("robot2/reward", "nan"): 1000}
    node.destroy_node()


# --- record topics: fear_node and agent_node through RecordSubscriber ----------------------------


def with_bytes(msg: UInt8MultiArray, offset: int, value: bytes) -> UInt8MultiArray:
    """A copy of a packed record with ``value`` written over its data at ``offset``."""
    data = bytearray(msg.data)
    data[offset : offset + len(value)] = value
    return resized(msg, bytes(data))


def resized(msg: UInt8MultiArray, data: bytes, dim_size: int | None = None) -> UInt8MultiArray:
    """A copy of a packed record with other data; the layout follows it unless ``dim_size`` is given."""
    size = len(data) if dim_size is None else dim_size
    label = msg.layout.dim[0].label
    copy = UInt8MultiArray()
    copy.layout.dim = [MultiArrayDimension(label=label, size=size, stride=size)]
    copy.data = array.array("B", data)
    return copy


def relabelled(msg: UInt8MultiArray, label: str | None = None, offset: int = 0) -> UInt8MultiArray:
    copy = resized(msg, bytes(msg.data))
    copy.layout.dim = (
        [] if label is None else [MultiArrayDimension(label=label, size=len(msg.data), stride=len(msg.data))]
    )
    copy.layout.data_offset = offset
    return copy


@cache
def huge_record() -> UInt8MultiArray:
    return resized(record_to_msg(1, np.zeros(4, np.float32), 0.0, False, 0, "float32"), bytes(2**22))


def record_messages(info: EnvInfo, record: SentRecord, rng: np.random.Generator) -> list[Fuzzed]:
    """The valid packed message of ``record`` and bad ones of every kind, one fault each."""
    valid = record_to_msg(
        record.index, record.observation, record.reward, record.catastrophe, record.event, info.observation_dtype
    )
    observation = np.asarray(record.observation)
    payload = bytes(valid.data)
    bad: list[Fuzzed] = [
        (observation_to_msg(observation), "type"),  # a plain observation on the record topic
        (UInt8(data=1), "type"),
        (relabelled(valid, "fear_ros/step_record/3"), "layout"),  # a version this reader does not know
        (relabelled(valid, None), "layout"),  # no dimension
        (relabelled(valid, LABEL, offset=1), "layout"),
        (resized(valid, payload, dim_size=len(payload) + 1), "layout"),
        (resized(valid, payload[: rng.integers(0, len(payload))]), "size"),  # truncated, even inside the header
        (resized(valid, payload + bytes(int(rng.integers(1, 64)))), "size"),
        (huge_record(), "size"),
        (with_bytes(valid, 8, np.float32(rng.choice([np.nan, np.inf, -np.inf])).tobytes()), "nan"),  # reward
        (with_bytes(valid, 0, bytes(8)), "range"),  # index 0
        (with_bytes(valid, 12, bytes([int(rng.integers(2, 256))])), "range"),  # catastrophe flag byte
        (with_bytes(valid, 13, bytes([int(rng.integers(4, 256))])), "range"),  # unknown event
    ]
    # Version 2 (with the executed command): an unknown command flag, a NaN twist, a v1 body labelled v2.
    commanded = record_to_msg(
        record.index,
        record.observation,
        record.reward,
        record.catastrophe,
        record.event,
        info.observation_dtype,
        ExecutedCommand(action=0, twist=(0.1, 0.0)),
    )
    bad += [
        (with_bytes(commanded, 14, bytes([int(rng.integers(4, 256))])), "range"),
        (with_bytes(commanded, 32 + 8 * int(rng.integers(2)), np.float64(np.nan).tobytes()), "nan"),
        (relabelled(valid, LABEL_V2), "size"),
    ]
    if info is VECTOR_INFO:  # float observations: a NaN/inf inside the observation
        poisoned = np.float32(rng.choice([np.nan, np.inf, -np.inf])).tobytes()
        bad.append((with_bytes(valid, HEADER_BYTES + 4 * int(rng.integers(4)), poisoned), "nan"))
    return [(valid, None), *bad]


@dataclass
class SentRecord:
    index: int
    observation: np.ndarray
    reward: float
    catastrophe: bool
    event: StepEvent
    valid: bool = True


def record_stream(info: EnvInfo, count: int, rng: np.random.Generator, bad_fraction: float = 0.06):
    """Records as an env node makes them, each replaced by a bad message with ``bad_fraction``.

    Returns the records and the list of ``(index, message, kind)`` in publication order.
    """
    records, published = [], []
    event = StepEvent.RESET
    for index in range(1, count + 1):
        if info is VECTOR_INFO:
            observation = rng.standard_normal(4).astype(np.float32)
            if rng.random() < 0.05:
                observation[rng.integers(4)] = rng.choice([FLOAT32_MAX, -FLOAT32_MAX, 1e-45, -0.0])
        else:
            observation = rng.integers(0, 256, size=info.observation_shape, dtype=np.uint8)
        reward = 0.0 if event == StepEvent.RESET else float(rng.choice([rng.normal(), 1.0, FLOAT32_MAX, -1e-40]))
        reward = float(np.float32(reward))  # what the record's float32 carries
        catastrophe = event == StepEvent.TERMINATED and bool(rng.random() < 0.7)
        record = SentRecord(index, observation, reward, catastrophe, event)
        options = record_messages(info, record, rng)
        bad = options[1:]
        message, kind = bad[rng.integers(len(bad))] if rng.random() < bad_fraction else options[0]
        record.valid = kind is None
        published.append((index, message, kind))
        records.append(record)
        if event.ends_episode:
            event = StepEvent.RESET
        else:
            roll = rng.random()
            event = StepEvent.TERMINATED if roll < 0.08 else StepEvent.TRUNCATED if roll < 0.1 else StepEvent.STEP
    return records, published


def deliveries(published: list, rng: np.random.Generator, keep_order: bool):
    """``(index, message, kind, duplicate)`` in arrival order, with duplicates.

    With ``keep_order`` the records arrive in publication order (as reliable DDS delivers them);
    otherwise neighbours swap places now and then (as from a best-effort or restarted publisher).
    """
    queue = list(published)
    if not keep_order:
        for i in np.flatnonzero(rng.random(len(queue) - 1) < 0.1):
            queue[i], queue[i + 1] = queue[i + 1], queue[i]
    arrivals = []
    for item in queue:
        arrivals.append((*item, False))
        if rng.random() < 0.05:
            arrivals.append((*item, True))  # the same message again, right away
    return arrivals


BAD_ENV_INFO: list[Fuzzed] = [
    (String(data="{not json"), "layout"),
    (String(data="[1, 2, 3]"), "layout"),
    (String(data='"CartPole-v0"'), "layout"),
    (String(data='{"env_id": "x", "observation_shape": [4]}'), "layout"),
    (String(data='{"env_id": "x", "observation_shape": "abc", "observation_dtype": "f", "num_actions": 2}'), "layout"),
]


def build(node_name: str, info: EnvInfo):
    from fear_ros.nodes.agent_node import AgentNode
    from fear_ros.nodes.fear_node import FearNode

    node = FearNode() if node_name == "fear_node" else AgentNode()
    subscriber = node.sources[0] if node_name == "fear_node" else node.streams[""].records
    return node, subscriber


@pytest.mark.parametrize("keep_order", [True, False], ids=["in_order", "reordered"])
@pytest.mark.parametrize("info", [VECTOR_INFO, IMAGE_INFO], ids=["vector", "image"])
@pytest.mark.parametrize("node_name", ["fear_node", "agent_node"])
def test_record_topics_survive_fuzzing(ros, env_node_stand_in, node_name, info, keep_order):
    ros()
    rng = np.random.default_rng([SEED, len(node_name), len(info.observation_shape), int(keep_order)])
    node, subscriber = build(node_name, info)
    if node_name == "agent_node":
        env_node_stand_in(node)  # the agent acts, and so learns, only once its actions reach an env node
    log = watch_rejections(node)
    expected = Counter()
    released: list[StepRecord] = []
    on_record = subscriber.on_record
    subscriber.on_record = lambda source, record: (released.append(record), on_record(source, record))

    initial = {"/env_info"} | ({"/fear_model", "/labelled_record"} if node_name == "agent_node" else set())
    assert set(callbacks(node)) == initial
    callbacks(node)["/env_info"](env_info_to_msg(info))
    assert set(callbacks(node)) == initial | {"/step_record"}, "every subscription is fuzzed below"
    receive = callbacks(node)

    records, published = record_stream(info, 240, rng)
    arrivals = deliveries(published, rng, keep_order)
    env_info_at = set(rng.choice(len(arrivals), size=12, replace=False).tolist())
    other_info = json.dumps({**json.loads(env_info_to_msg(info).data), "num_actions": info.num_actions + 1})
    env_infos = [*BAD_ENV_INFO, (String(data=other_info), "changed"), (env_info_to_msg(info), None)]
    valid_duplicates = 0
    for position, (_, message, kind, duplicate) in enumerate(arrivals):
        if position in env_info_at:  # env_info again, among the records: bad, changed, or the same (fine)
            extra, extra_kind = env_infos[rng.integers(len(env_infos))]
            receive["/env_info"](extra)
            if extra_kind is not None:
                expected[("env_info", extra_kind)] += 1
        receive["/step_record"](message)
        if kind is not None:
            expected[("step_record", kind)] += 1
        valid_duplicates += duplicate and kind is None

    assert_counted(node, expected, log)
    sent = {r.index: r for r in records}
    valid_indices = [r.index for r in records if r.valid]
    indices = [r.index for r in released]
    assert indices == sorted(set(indices)) and set(indices) <= set(valid_indices)
    for record in released:
        truth = sent[record.index]
        assert np.array_equal(record.observation, truth.observation) and record.reward == truth.reward
        assert (record.catastrophe, record.event) == (truth.catastrophe, truth.event)
    stats = subscriber.assembler.stats
    if keep_order:  # reliable DDS order: every valid record is released, every duplicate caught
        assert indices == valid_indices
        assert stats.duplicates == valid_duplicates > 0
    assert len(released) > 100, "enough valid records got through for the buffers to mean something"

    valid_states = {r.observation.tobytes() for r in records if r.valid}
    if node_name == "fear_node":
        buffers = node.learner.buffers
        stored = [*buffers.danger.contents(), *buffers.safe.contents()]
        stored += [state for labeller in buffers.labellers.values() for state in labeller.window]
        assert len(buffers.danger) > 0 and len(buffers.safe) > 0
    else:
        replay = node.agent.replay
        n = len(replay)
        expected_transitions = [
            (before, after)
            for before, after in zip(released, released[1:], strict=False)
            if after.index == before.index + 1 and not before.event.ends_episode
        ]
        assert n == len(expected_transitions) == node.step > 50
        for slot, (before, after) in enumerate(expected_transitions):
            assert np.array_equal(replay.observations[slot], before.observation)
            assert np.array_equal(replay.next_observations[slot], after.observation)
            assert replay.rewards[slot] == np.float32(after.reward)
        assert ((replay.actions[:n] >= 0) & (replay.actions[:n] < info.num_actions)).all()
        assert np.isfinite(replay.rewards[:n]).all()
        stored = [*replay.observations[:n], *replay.next_observations[:n]]
    for state in stored:
        assert finite_and_shaped(state, info.observation_shape)
        assert np.asarray(state).tobytes() in valid_states, "a state of a rejected or incomplete record was stored"
    node.destroy_node()


@pytest.mark.parametrize("node_name", ["fear_node", "agent_node"])
def test_records_before_env_info_are_held_until_it_comes(ros, node_name, monkeypatch):
    """Composed, the record subscription exists from the start; what arrives before env_info waits, a queue's
    depth of it. In a process of its own the subscription is made with env_info (the env's start-up barrier)."""
    from fear_ros.nodes.node_main import FearRosNode
    from fear_ros.qos import STEP_QOS

    ros()
    alone, _ = build(node_name, VECTOR_INFO)
    assert "/step_record" not in callbacks(alone)
    alone.destroy_node()
    monkeypatch.setattr(FearRosNode, "composed", True)
    rng = np.random.default_rng([SEED, len(node_name), 7])
    node, subscriber = build(node_name, VECTOR_INFO)
    log = watch_rejections(node)
    released: list[StepRecord] = []
    on_record = subscriber.on_record
    subscriber.on_record = lambda source, record: (released.append(record), on_record(source, record))
    overflow = 3
    records, published = record_stream(VECTOR_INFO, STEP_QOS.depth + overflow, rng, bad_fraction=0.0)
    for _, message, _ in published:
        callbacks(node)["/step_record"](message)
    assert released == [] and (node.learner if node_name == "fear_node" else node.agent) is None

    callbacks(node)["/env_info"](env_info_to_msg(VECTOR_INFO))
    assert [r.index for r in released] == [r.index for r in records[overflow:]], "the oldest are the ones dropped"
    assert all(
        np.array_equal(r.observation, sent.observation) for r, sent in zip(released, records[overflow:], strict=True)
    )
    assert dict(node.rejections.counts) == {("step_record", "before_env_info"): overflow}
    assert sum("before_env_info" in line for line in log.warnings) == 1
    node.destroy_node()


# Bad env_info that arrives first: the node must not build a learner from it (nor crash).
HOSTILE_FIRST_ENV_INFO = [
    ("[" * 100_000, "layout"),  # nesting beyond the JSON decoder's recursion limit
    ('{"env_id": "x", "observation_shape": [-1], "observation_dtype": "float32", "num_actions": 2}', "size"),
    ('{"env_id": "x", "observation_shape": [0], "observation_dtype": "float32", "num_actions": 2}', "size"),
    (
        '{"env_id": "x", "observation_shape": [1048576, 1048576], "observation_dtype": "float32", "num_actions": 2}',
        "size",
    ),
    ('{"env_id": "x", "observation_shape": [2, 3, 3], "observation_dtype": "uint8", "num_actions": 2}', "size"),
    ('{"env_id": "x", "observation_shape": [4.7], "observation_dtype": "float32", "num_actions": 2}', "layout"),
    ('{"env_id": "x", "observation_shape": [true], "observation_dtype": "float32", "num_actions": 2}', "layout"),
    ('{"env_id": "x", "observation_shape": [4], "observation_dtype": "foo", "num_actions": 2}', "dtype"),
    ('{"env_id": "x", "observation_shape": [4], "observation_dtype": "object", "num_actions": 2}', "dtype"),
    ('{"env_id": "x", "observation_shape": [4], "observation_dtype": "complex64", "num_actions": 2}', "dtype"),
    ('{"env_id": "x", "observation_shape": [4], "observation_dtype": "float32", "num_actions": 0}', "range"),
    ('{"env_id": "x", "observation_shape": [4], "observation_dtype": "float32", "num_actions": -3}', "range"),
    (
        '{"env_id": "x", "observation_shape": [4], "observation_dtype": "float32", "num_actions": 1' + "0" * 30 + "}",
        "range",
    ),
    ('{"env_id": "x", "observation_shape": [4], "observation_dtype": "float32", "num_actions": Infinity}', "layout"),
]


@pytest.mark.parametrize(
    "text,kind", HOSTILE_FIRST_ENV_INFO, ids=[f"{k}{i}" for i, (_, k) in enumerate(HOSTILE_FIRST_ENV_INFO)]
)
@pytest.mark.parametrize("node_name", ["fear_node", "agent_node"])
def test_hostile_first_env_info_builds_nothing(ros, node_name, text, kind):
    ros()
    node, subscriber = build(node_name, VECTOR_INFO)
    log = watch_rejections(node)
    callbacks(node)["/env_info"](String(data=text))
    assert subscriber.env_info is None and node.env_info is None
    assert (node.learner if node_name == "fear_node" else node.agent) is None
    assert_counted(node, Counter({("env_info", kind): 1}), log)
    callbacks(node)["/env_info"](env_info_to_msg(VECTOR_INFO))  # the real env node is still heard
    assert subscriber.env_info == VECTOR_INFO
    node.destroy_node()


# --- agent_node: fear_node's labelling acknowledgements ------------------------------------------


def test_labelled_record_acknowledgements_survive_fuzzing(ros, env_node_stand_in):
    """Any UInt64 is a valid acknowledgement; it only decides when a stopping agent stops waiting for fear_node."""
    from fear_ros.nodes.agent_node import AgentNode
    from fear_ros.qos import LATCHED_QOS

    node, rng, _ = fuzzed_node(ros, AgentNode, 6)
    env_node_stand_in(node)
    receive = callbacks(node)
    receive["/env_info"](env_info_to_msg(VECTOR_INFO))
    _, published = record_stream(VECTOR_INFO, 40, rng, bad_fraction=0.0)
    for _, message, _ in published:
        callbacks(node)["/step_record"](message)
    acted_on, steps = node.streams[""].ingested_index, node.step
    assert acted_on == 40
    node.create_publisher(UInt64, "labelled_record", LATCHED_QOS)  # a fear node is there to wait for
    deadline = time.monotonic() + 10
    while node.count_publishers("labelled_record") == 0:
        assert time.monotonic() < deadline, "the graph never showed the labelled_record publisher"
        time.sleep(0.01)
    node.stopping = True
    assert not node.drained(), "nothing acknowledged yet"
    for value in [0, 1, acted_on - 1, *rng.integers(0, acted_on, size=30).tolist()]:
        receive["/labelled_record"](UInt64(data=int(value)))
        assert not node.drained(), f"{value} < {acted_on} acknowledged"
    for value in [acted_on, acted_on + 1, 2**63, 2**64 - 1, *rng.integers(acted_on, 2**62, size=10).tolist()]:
        receive["/labelled_record"](UInt64(data=int(value)))
        assert node.drained(), f"{value} >= {acted_on} acknowledged"
    assert node.rejections.total == 0 and node.step == steps, "an acknowledgement changes nothing else"
    node.destroy_node()


# --- agent_node: fear-model snapshots -----------------------------------------------------------


def snapshot(values: np.ndarray, label: str, msg_type: type = Float32MultiArray, sizes=None) -> Any:
    msg = arrays.from_array(values.astype(np.float32), labels=[label], msg_type=msg_type)
    if sizes is not None:
        msg.layout.dim = [MultiArrayDimension(label=label, size=s, stride=0) for s in sizes]
    return msg


def test_fear_model_snapshots_survive_fuzzing(ros):
    from fear_ros.nodes.agent_node import AgentNode

    node, rng, log = fuzzed_node(ros, AgentNode, 2)
    expected = Counter()
    receive = callbacks(node)
    # a bad snapshot before the learner exists is checked (and counted) once the learner is built
    receive["/fear_model"](snapshot(np.full(8, np.nan), "fear_parameters step=0 fingerprint=ab"))
    receive["/env_info"](env_info_to_msg(VECTOR_INFO))
    expected[("fear_model", "fingerprint")] += 1  # checked before the size and the values
    replica = node.replica
    size, fingerprint = replica.num_parameters, replica.fingerprint
    other = "0" * len(fingerprint) if fingerprint != "0" * len(fingerprint) else "1" * len(fingerprint)
    newest, newest_step = replica.flat_parameters().copy(), 0
    huge = snapshot(np.ones(2**20), f"fear_parameters step=0 fingerprint={fingerprint}")
    step = 0
    for _ in range(150):
        vector = (rng.standard_normal(size) * rng.choice([1e-3, 1.0, 1e30])).astype(np.float32)
        step = max(0, step + int(rng.integers(-3, 10)))  # sometimes older than the last: kept, not loaded
        label = f"fear_parameters step={step} fingerprint={fingerprint}"
        poisoned = vector.copy()
        poisoned[rng.integers(size)] = rng.choice([np.nan, np.inf, -np.inf])
        options: list[Fuzzed] = [
            (arrays.flat_parameters_to_msg(vector, step, fingerprint), None),
            (snapshot(poisoned, label), "nan"),
            (snapshot(vector[:-1], label), "size"),
            (snapshot(np.r_[vector, vector], label), "size"),
            (huge, "size"),
            (snapshot(vector, f"fear_parameters step={step} fingerprint={other}"), "fingerprint"),
            (snapshot(vector, f"fear_parameters step=-{step + 1} fingerprint={fingerprint}"), "layout"),
            (snapshot(vector, "weights"), "layout"),
            (snapshot(vector, label, sizes=(size // 2, 2) if size % 2 == 0 else (size, 1)), "layout"),
            (snapshot(vector, label, sizes=(size + 1,)), "layout"),
            (snapshot(vector, label, msg_type=Float64MultiArray), "type"),
        ]
        message, kind = options[0] if rng.random() < 0.4 else options[rng.integers(len(options))]
        receive["/fear_model"](message)
        if kind is None and step >= newest_step:
            newest, newest_step = vector, step
        if kind is not None:
            expected[("fear_model", kind)] += 1
        assert node.replica_step == newest_step
        assert np.array_equal(replica.flat_parameters(), newest), "the replica holds the newest valid snapshot"
    assert_counted(node, expected, log)
    assert newest_step > 100
    node.destroy_node()


# --- env_node: actions --------------------------------------------------------------------------


def test_env_node_actions_survive_fuzzing(ros):
    from fear_ros.nodes.env_node import EnvNode

    node, rng, log = fuzzed_node(ros, EnvNode, 3)
    assert set(callbacks(node)) == {"/action"}
    receive = callbacks(node)["/action"]
    expected = Counter()
    num_actions = node.info.num_actions
    for _ in range(3):  # before the first record: nothing awaits an action
        receive(Int32(data=0))
    expected[("action", "unexpected")] = 3
    node._start_when_subscribed()
    assert node.started
    applied = 0
    for _ in range(1500):
        roll = rng.random()
        if roll < 0.1:
            message, kind = Int32(data=int(rng.choice([-1, num_actions, 2**31 - 1, -(2**31), 1000, -77]))), "range"
        elif roll < 0.13:
            message, kind = [Float32(data=1.0), Bool(data=True), String(data="1")][rng.integers(3)], "type"
        else:
            message, kind = Int32(data=int(rng.integers(num_actions))), None
        receive(message)
        if kind is None:
            applied += 1
        else:
            expected[("action", kind)] += 1
    assert_counted(node, expected, log)
    assert node.steps == applied > 1000
    assert node.records == 1 + node.steps + node.episodes  # one record per step plus one per reset
    node.destroy_node()


# --- agent_node in real-time mode: the robot's sensors (config/robot_sim.yaml) --------------------


def realtime_params(tmp_path: Path, extra_state_topics: list[dict] | None = None) -> Path:
    document = yaml.safe_load(CONFIG.read_text())
    section = document["/**/agent_node"]["ros__parameters"]
    section.update(
        reset_service="",
        output_dir=str(tmp_path),
        replay_capacity=5000,
        checkpoint_interval=0,
        stamp_source="receive",  # messages are fed straight to the callbacks, no clock runs: age by arrival
    )
    if extra_state_topics:
        section["state_topics"] = json.dumps([*json.loads(section["state_topics"]), *extra_state_topics])
    path = tmp_path / "params.yaml"
    path.write_text(yaml.safe_dump(document))
    return path


def scan(ranges: Any, range_min: float = 0.12, range_max: float = 3.5) -> LaserScan:
    msg = LaserScan(angle_min=-math.pi, angle_increment=2 * math.pi / max(len(ranges), 1))
    msg.range_min, msg.range_max = range_min, range_max
    msg.ranges = array.array("f", np.asarray(ranges, dtype=np.float32).tobytes())
    return msg


@cache
def huge_scan() -> LaserScan:
    return scan(np.random.default_rng(SEED).uniform(0.2, 3.0, 1_000_000))


def scan_messages(rng: np.random.Generator) -> list[Fuzzed]:
    ranges = rng.uniform(0.0, 5.0, 360).astype(np.float32)
    ranges[rng.random(360) < 0.05] = np.float32(rng.choice([np.inf, -np.inf, np.nan]))  # REP 117: all valid
    return [
        (laser.from_ranges(ranges, angle_min=-math.pi, angle_increment=0.0175, range_min=0.12, range_max=3.5), None),
        (scan(ranges, 0.0, 10.0), None),
        (huge_scan(), None),  # huge, but a scan: the sector minima of a million beams
        (scan(ranges[:0]), "size"),
        (scan(ranges[:10]), "size"),  # fewer beams than the 24 sectors
        (scan(ranges, 0.12, 0.0), "layout"),
        (scan(ranges, 3.0, 1.0), "layout"),
        (scan(ranges, 0.12, float(rng.choice([np.inf, np.nan]))), "layout"),
        (scan(ranges, -1.0, 3.5), "layout"),
        (Odometry(), "type"),
    ]


def odom_messages(rng: np.random.Generator) -> list[Fuzzed]:
    def odom(x=0.0, y=0.0, yaw=0.0, vx=0.0, vyaw=0.0, **elsewhere) -> Odometry:
        msg = Odometry()
        msg.pose.pose.position.x, msg.pose.pose.position.y = x, y
        msg.pose.pose.orientation = quaternion_from_yaw(yaw)
        msg.twist.twist.linear.x, msg.twist.twist.angular.z = vx, vyaw
        for name, value in elsewhere.items():
            setattr(msg.pose.pose.position if name == "z" else msg.twist.twist.linear, name[-1], value)
        return msg

    x, y, yaw, vx, vyaw = rng.uniform(-2, 2, 5)
    unnormalised = odom(x, y)
    unnormalised.pose.pose.orientation.z, unnormalised.pose.pose.orientation.w = 3.0, 4.0
    zero_quaternion = odom(x, y)
    zero_quaternion.pose.pose.orientation.w = 0.0
    nan_quaternion = odom(x, y)
    nan_quaternion.pose.pose.orientation.x = float("nan")
    bad = float(rng.choice([np.nan, np.inf, -np.inf]))
    return [
        (odom(x, y, yaw, vx, vyaw), None),
        (unnormalised, None),
        (odom(x, y, yaw, 1e38, vyaw), None),  # large, but it fits float32
        (odom(x, y, yaw, vx, vyaw, z=float("nan"), vy=float("inf")), None),  # fields not in the state are ignored
        (odom(bad, y, yaw, vx, vyaw), "nan"),
        (odom(x, y, yaw, vx, bad), "nan"),
        (nan_quaternion, "nan"),
        (zero_quaternion, "range"),
        (odom(1e300, y, yaw, vx, vyaw), "range"),  # finite, but infinite in the float32 state vector
        (odom(x, y, yaw, -1e39, vyaw), "range"),
        (LaserScan(), "type"),
    ]


class RobotInputs:
    """Fuzzed scan, odometry and bumper messages, and the valid readings among them as state parts.

    ``message(rng, topic)`` draws one of the topic's cases (the valid one half of the time), ``sent(topic,
    message, kind)`` keeps the books, and ``made_of_valid_readings(state)`` says whether a 30-value state
    (24 sector minima, 6 odometry fields) holds only readings of valid messages.
    """

    def __init__(self, state_topics: str, bumper_probability: float) -> None:
        fields = json.loads(state_topics)[1]["fields"]
        self.scan_reading, self.odom_reading = laser.LaserScanAdapter(24), OdometryAdapter(fields)
        self.bumper_probability = bumper_probability
        self.scans: set[bytes] = set()
        self.odoms: set[bytes] = set()
        self.expected: Counter = Counter()

    def cases(self, rng: np.random.Generator, topic: str) -> list[Fuzzed]:
        if topic == "scan":
            return scan_messages(rng)
        if topic == "odom":
            return odom_messages(rng)
        return [(Bool(data=bool(rng.random() < self.bumper_probability)), None), (Float32(data=1.0), "type")]

    @staticmethod
    def pick(rng: np.random.Generator, options: list[Fuzzed]) -> Fuzzed:
        return options[0] if rng.random() < 0.5 else options[rng.integers(len(options))]

    def sent(self, topic: str, message: Any, kind: str | None) -> None:
        if kind is not None:
            self.expected[(topic, kind)] += 1
        elif topic == "scan":
            self.scans.add(self.scan_reading.to_array(message).tobytes())
        elif topic == "odom":
            self.odoms.add(self.odom_reading.to_array(message).tobytes())

    def made_of_valid_readings(self, state: np.ndarray) -> bool:
        return state[:24].tobytes() in self.scans and state[24:].tobytes() in self.odoms


@pytest.mark.slow
def test_realtime_robot_sensors_survive_fuzzing(tmp_path):
    from fear_ros.nodes.agent_node import AgentNode

    with fuzzed_from_params(realtime_params(tmp_path), AgentNode, 4) as (node, rng, log, receive):
        driver = node.realtime
        assert set(receive) == {"/fear_model", "/ticks/labelled_record", "/scan", "/odom", "/bumper", "/reward"}
        section = yaml.safe_load(CONFIG.read_text())["/**/agent_node"]["ros__parameters"]
        inputs = RobotInputs(section["state_topics"], bumper_probability=0.1)
        reward_sum = 0.0  # what the reward rule holds since the last tick
        for _ in range(1500):
            topic = str(rng.choice(["scan", "odom", "bumper", "reward"], p=[0.3, 0.3, 0.15, 0.25]))
            if topic != "reward":
                options = inputs.cases(rng, topic)
            else:
                value = float(rng.choice([rng.normal(), 0.5, FLOAT32_MAX, -FLOAT32_MAX]))
                in_range = abs(reward_sum + value) <= FLOAT32_MAX
                options = [
                    (Float32(data=value), None if in_range else "range"),
                    (Float32(data=float(rng.choice([np.nan, np.inf, -np.inf]))), "nan"),
                    (Bool(data=True), "type"),
                ]
            message, kind = inputs.pick(rng, options)
            receive[f"/{topic}"](message)
            inputs.sent(topic, message, kind)
            if topic == "reward" and kind is None:
                reward_sum += message.data
            if rng.random() < 0.3:
                driver.tick()  # a reset is done at once (no reset service): readings cleared, fresh ones awaited
                reward_sum = 0.0
        assert_counted(node, inputs.expected, log)
        readings = driver.robot.state._readings
        for topic, reading in readings.items():
            assert finite_and_shaped(reading.values, (24,) if topic == "scan" else (6,))
        replay = node.agent.replay
        n = len(replay)
        assert n == node.step > 100 and driver.stepper.counters.catastrophes > 3
        for state in [*replay.observations[:n], *replay.next_observations[:n]]:
            assert finite_and_shaped(state, (30,)) and inputs.made_of_valid_readings(state)
        assert np.isfinite(replay.rewards[:n]).all()


OBSERVE_CONFIG = CONFIG.with_name("robot_sim_observe.yaml")


def twist(linear_x: float, angular_z: float) -> Twist:
    msg = Twist()
    msg.linear.x, msg.angular.z = linear_x, angular_z
    return msg


def command_messages(rng: np.random.Generator) -> list[Fuzzed]:
    """Executed commands on the robot's cmd_vel: limits 0.5 m/s and 2 rad/s, garbage over 10x them."""
    valid = twist(float(rng.uniform(-0.5, 0.5)), float(rng.uniform(-2.0, 2.0)))
    return [
        (valid, None),
        (twist(4.9, -19.0), None),  # over the limits but under 10x: clipped in F(s, u)'s encoding, like a fast base
        (twist(float(rng.choice([np.nan, np.inf, -np.inf])), 0.0), "nan"),
        (twist(0.1, float(rng.choice([np.nan, np.inf]))), "nan"),
        (twist(1e30, 0.0), "range"),
        (twist(0.0, -21.0), "range"),
        (Float32(data=0.25), "type"),
    ]


@pytest.mark.slow
def test_observe_mode_robot_inputs_survive_fuzzing(tmp_path):
    """fear_node learning from a robot something else drives: state parts, bumper, executed commands and the
    controller's requests (request_topic, a shield in between)."""
    from fear_ros.core.command_fear import split_inputs
    from fear_ros.nodes.fear_node import FearNode

    document = yaml.safe_load(OBSERVE_CONFIG.read_text())
    section = document["/**/fear_node"]["ros__parameters"]
    section.update(use_sim_time=False, stamp_source="receive", output_dir=str(tmp_path), fear_checkpoint_interval=0)
    section.update(fear_radius=5, holdout_fraction=0.0, request_topic="cmd_vel_in")
    params = tmp_path / "params.yaml"
    params.write_text(yaml.safe_dump(document))
    with fuzzed_from_params(params, FearNode, 7) as (node, rng, log, receive):
        assert {"/scan", "/odom", "/bumper", "/cmd_vel", "/cmd_vel_in"} <= set(receive)
        inputs = RobotInputs(section["state_topics"], bumper_probability=0.3)
        valid_commands = {(0.0, 0.0)}  # before the first command, the base stands
        for _ in range(3000):
            names = ["scan", "odom", "bumper", "cmd_vel", "cmd_vel_in"]
            topic = str(rng.choice(names, p=[0.3, 0.3, 0.1, 0.2, 0.1]))
            options = command_messages(rng) if topic.startswith("cmd_vel") else inputs.cases(rng, topic)
            message, kind = inputs.pick(rng, options)
            receive[f"/{topic}"](message)
            inputs.sent(topic, message, kind)
            if topic == "cmd_vel" and kind is None:
                valid_commands.add((message.linear.x, message.angular.z))
            if rng.random() < 0.3:
                node.observer.tick()
        assert_counted(node, inputs.expected, log)
        counters = node.observer.counts()
        assert node.observer.ticks > 500 and counters["catastrophes"] > 5, counters
        # Random requests are rarely what was executed: most ticks count as replaced, and their windows withheld.
        assert counters["replaced_ticks"] > counters["recorded_ticks"] / 2, counters
        assert node.command_learner.buffers.counts.withheld > 0
        buffers = node.learner.buffers.state_dict()
        states = np.concatenate([buffers[name]["states"].numpy() for name in ("danger", "safe")])
        assert len(states) > 100 and len(buffers["danger"]["states"]) > 0
        for state in states:  # F(s): every state is made of valid readings only
            assert finite_and_shaped(state, (30,)) and inputs.made_of_valid_readings(state)
        pairs = node.command_learner.buffers.state_dict()
        inputs = np.concatenate([pairs[name]["states"].numpy() for name in ("danger", "safe")])
        assert len(inputs) > 100
        pair_states, encoded = split_inputs(inputs, 30)
        assert all(state.tobytes() in {s.tobytes() for s in states} for state in pair_states[:200])
        # F(s, u): every command is one the robot was sent (encoded by the limits), never a rejected one.
        encodings = {tuple(np.clip(np.float32(c) / np.float32([0.5, 2.0]), -1, 1).tolist()) for c in valid_commands}
        assert {tuple(row.tolist()) for row in encoded} <= encodings


CAMERA = {"topic": "camera", "type": "sensor_msgs/msg/Image", "size": [6, 8], "channels": 3}


def raw_image(height: int, width: int, encoding: str, channels: int, step: int | None = None, length=None) -> Image:
    step = width * channels if step is None else step
    msg = Image(height=height, width=width, encoding=encoding, step=step)
    msg.data = array.array("B", bytes(step * height if length is None else length))
    return msg


def camera_messages(rng: np.random.Generator) -> list[Fuzzed]:
    """Valid 3-channel camera frames and bad ones of every kind, one fault each."""
    frame = rng.integers(0, 256, (12, 16, 3), dtype=np.uint8)
    poisoned = rng.random((12, 16, 3)).astype(np.float32)
    poisoned[rng.integers(12), rng.integers(16), rng.integers(3)] = np.float32(rng.choice([np.nan, np.inf]))
    wrong_encoding = image.from_array(frame, channels_first=False, encoding="rgb8")
    wrong_encoding.encoding = str(rng.choice(["bayer_rggb8", "yuv422", "jpeg", "", "8UC"]))
    return [
        (image.from_array(frame, channels_first=False, encoding="rgb8"), None),
        (image.from_array(frame, channels_first=False, encoding="bgr8"), None),
        (image.from_array(frame.astype(np.uint16) * 257, channels_first=False, encoding="rgb16"), None),
        (image.from_array(rng.integers(0, 256, (240, 320, 3), dtype=np.uint8), channels_first=False), None),
        (wrong_encoding, "encoding"),
        (image.from_array(frame[..., 0], channels_first=False, encoding="mono8"), "size"),  # 1 channel, not 3
        (raw_image(12, 16, "rgba8", 4), "size"),
        (raw_image(12, 16, "rgb8", 3, step=50), "size"),  # padded rows
        (raw_image(12, 16, "rgb8", 3, length=12 * 48 - 1), "size"),  # truncated
        (image.from_array(poisoned, channels_first=False), "nan"),
        (LaserScan(), "type"),
    ]


@pytest.mark.slow
def test_realtime_camera_survives_fuzzing(tmp_path):
    """A robot stack with a camera in its state (Image: encodings, sizes, NaN), the rest fed validly."""
    from fear_ros.nodes.agent_node import AgentNode

    params = realtime_params(tmp_path, [CAMERA])
    with fuzzed_from_params(params, AgentNode, 5) as (node, rng, log, receive):
        assert set(receive) == {
            "/fear_model",
            "/ticks/labelled_record",
            "/scan",
            "/odom",
            "/bumper",
            "/reward",
            "/camera",
        }
        camera_reading = StatePart.from_config(CAMERA).adapter
        valid_frames, expected = set(), Counter()
        for _ in range(400):
            receive["/scan"](scan_messages(rng)[0][0])
            receive["/odom"](odom_messages(rng)[0][0])
            receive["/bumper"](Bool(data=bool(rng.random() < 0.1)))
            options = camera_messages(rng)
            message, kind = options[0] if rng.random() < 0.4 else options[rng.integers(len(options))]
            receive["/camera"](message)
            if kind is None:
                valid_frames.add(camera_reading.to_array(message).tobytes())
            else:
                expected[("camera", kind)] += 1
            if rng.random() < 0.5:
                node.realtime.tick()
        assert_counted(node, expected, log)
        replay = node.agent.replay
        n = len(replay)
        assert n == node.step > 50
        for state in [*replay.observations[:n], *replay.next_observations[:n]]:
            assert finite_and_shaped(state, (24 + 6 + 144,))
            assert state[30:].tobytes() in valid_frames, "a frame of a rejected message reached the replay"


def test_a_tick_never_sums_rewards_beyond_float32():
    rng = np.random.default_rng([SEED, 5])
    section = yaml.safe_load(CONFIG.read_text())["/**/agent_node"]["ros__parameters"]
    robot = RobotInterface.from_json(
        section["state_topics"], section["catastrophe_rule"], section["reward_rule"], section["twist_table"]
    )
    rejected = 0
    for _ in range(200):
        try:
            robot.update("reward", Float32(data=float(rng.choice([FLOAT32_MAX, -FLOAT32_MAX, 1e38]))), 0)
        except MessageRejected as err:
            assert err.kind == "range"
            rejected += 1
        if rng.random() < 0.2:
            assert abs(robot.reward.take()) <= FLOAT32_MAX
    assert rejected > 10 and abs(robot.reward.take()) <= FLOAT32_MAX


@pytest.mark.parametrize("adapter", ["odometry", "imu"])
def test_finite_values_beyond_float32_are_rejected_not_made_infinite(adapter):
    from sensor_msgs.msg import Imu

    from msg_adapters.imu import ImuAdapter

    if adapter == "odometry":
        reader, msg = OdometryAdapter(["x", "vyaw"]), Odometry()
        msg.pose.pose.position.x = 1e300
        fits = Odometry()
        fits.pose.pose.position.x = 1e38
    else:
        reader, msg = ImuAdapter(["vyaw", "ax"]), Imu()
        msg.linear_acceleration.x = -1e39
        fits = Imu()
        fits.linear_acceleration.x = -1e38
    with pytest.raises(MessageRejected) as rejected:
        reader.to_array(msg)
    assert rejected.value.kind == "range"
    assert np.isfinite(reader.to_array(fits)).all()


# --- robot_sim_node: cmd_vel --------------------------------------------------------------------


def test_robot_sim_cmd_vel_survives_fuzzing(tmp_path):
    from fear_ros.nodes.robot_sim_node import RobotSimNode

    with fuzzed_from_params(CONFIG, RobotSimNode, 6) as (node, rng, log, callbacks_by_topic):
        assert set(callbacks_by_topic) == {"/cmd_vel"}
        receive = callbacks_by_topic["/cmd_vel"]
        expected = Counter()
        last_valid = (0.0, 0.0)
        for _ in range(1000):
            linear, angular = (float(v) for v in rng.choice([rng.normal(), 1e300, -1e300, 0.3], size=2))
            message = Twist()
            message.linear.x, message.angular.z = linear, angular
            message.linear.y = float(rng.choice([0.0, np.nan, np.inf]))  # a planar base ignores it
            kind = None
            if rng.random() < 0.2:
                bad = float(rng.choice([np.nan, np.inf, -np.inf]))
                if rng.random() < 0.5:
                    message.linear.x = bad
                else:
                    message.angular.z = bad
                kind = "nan"
            elif rng.random() < 0.05:
                message, kind = Float32(data=0.1), "type"
            receive(message)
            if kind is None:
                last_valid = (message.linear.x, message.angular.z)
                assert node.command.command == last_valid
            else:
                expected[("cmd_vel", kind)] += 1
                assert node.command.command == last_valid, "a bad command must not replace the held one"
            node._step()
            if node.world.collided:
                node._reset()
            pose = node.world.pose
            assert all(math.isfinite(v) for v in (pose.x, pose.y, pose.yaw, node.world.linear, node.world.angular))
        assert_counted(node, expected, log)


# --- bag_env_node: danger scores ----------------------------------------------------------------


def test_bag_env_node_danger_scores_survive_fuzzing(ros, tmp_path):
    from fear_ros.bag.synthetic import rollout, write_pipeline_bag
    from fear_ros.config import EnvConfig
    from fear_ros.nodes.bag_env_node import BagEnvNode

    bag = write_pipeline_bag(tmp_path / "bag", *rollout(EnvConfig(env_id="CartPole-v0"), 300, seed=3))
    ros("-p", f"bag_path:={bag}")
    rng = np.random.default_rng([SEED, 7])
    node = BagEnvNode()
    assert set(callbacks(node)) == {"/danger"}
    receive = callbacks(node)["/danger"]
    node.started_at = time.monotonic()  # what the start timer does once fear_node is matched
    node._publish_next()
    expected, valid = Counter(), 0
    while node.published < len(node.schedule):
        roll = rng.random()
        if roll < 0.1:
            message, kind = Float32(data=float(rng.choice([np.nan, np.inf, -np.inf]))), "nan"
        elif roll < 0.15:
            message, kind = Float32(data=float(rng.choice([-0.5, 1.5, -FLOAT32_MAX]))), "range"
        else:
            message, kind = Float32(data=float(rng.uniform(0, 1))), None
        receive(message)
        if kind is None:
            valid += 1
        else:
            expected[("danger", kind)] += 1
    assert all(math.isfinite(d) and 0.0 <= d <= 1.0 for d in node.dangers), "a bad danger score was kept"
    assert len(node.dangers) == valid
    assert dict(node.rejections.counts) == dict(expected)
    node.destroy_node()


# --- over DDS: the counts on the diagnostics topic ----------------------------------------------


def test_rejections_reach_the_diagnostics_topic_over_dds(ros):
    from fear_ros.nodes.env_node import EnvNode
    from fear_ros.qos import ACTION_QOS, DIAGNOSTICS_QOS

    ros()
    env = EnvNode()
    probe = rclpy.create_node("fuzz_probe")
    actions = probe.create_publisher(Int32, "action", ACTION_QOS)
    statuses: list[dict[str, str]] = []

    def keep(array: DiagnosticArray) -> None:
        statuses.extend(status_values(s) for s in array.status if s.name == "fear_ros/env_node")

    probe.create_subscription(DiagnosticArray, "diagnostics", keep, DIAGNOSTICS_QOS)
    executor = SingleThreadedExecutor()
    executor.add_node(env)
    executor.add_node(probe)

    def spin_until(done: Callable[[], bool], timeout_s: float, what: str) -> None:
        deadline = time.monotonic() + timeout_s
        while not done():
            assert time.monotonic() < deadline, f"timed out waiting for {what}"
            executor.spin_once(timeout_sec=0.05)

    try:
        action_subscription = next(s for s in env.subscriptions if s.topic_name == "/action")

        def ready() -> bool:
            matched = actions.get_subscription_count() > 0 and action_subscription.get_publisher_count() > 0
            return env.started and matched

        spin_until(ready, 10, "env_node to start and the action topic to match")
        bad = [-1, 2, 7, 2**31 - 1, -(2**31), 99, -5]
        for value in [0, *bad, 1, 1]:
            actions.publish(Int32(data=value))
        spin_until(lambda: env.steps == 3 and env.rejections.total == len(bad), 10, "the actions")
        expected = {("action", "range"): len(bad)}
        spin_until(lambda: statuses and rejection_counts(statuses[-1]) == expected, 5, "the counts on diagnostics")
        assert statuses[-1]["rejected/action/range"] == str(len(bad)) and statuses[-1]["steps"] == "3"
    finally:
        executor.shutdown(timeout_sec=1.0)
        probe.destroy_node()
        env.destroy_node()
