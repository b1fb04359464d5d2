"""Injected duplicates, losses and a late join: agent and fear node see exactly the env's records."""

import random

import numpy as np
import pytest
import rclpy
from std_msgs.msg import String, UInt8MultiArray

from fear_ros.config import EnvConfig
from fear_ros.core.buffers import FearBuffers
from fear_ros.envs.factory import describe_env, make_env
from fear_ros.records import EnvInfo, StepEvent
from msg_adapters.env_info import env_info_to_msg
from msg_adapters.step_record import record_to_msg

FEAR_RADIUS = 5
LOST = (40, 77)  # records that never arrive
LATE_JOIN = 3  # the subscribers join after record 3 was published


def env_log(count: int = 150) -> tuple[EnvInfo, list[dict]]:
    """Records as env_node produces them (CartPole, random actions: short episodes, many catastrophes)."""
    env = make_env(EnvConfig(env_id="CartPole-v0"), seed=1)
    env_info = describe_env(env, "CartPole-v0")
    rng = np.random.default_rng(0)
    observation, _ = env.reset()
    log = [{"observation": observation, "reward": 0.0, "catastrophe": False, "event": StepEvent.RESET}]
    while len(log) < count:
        observation, reward, terminated, truncated, info = env.step(int(rng.integers(2)))
        event = StepEvent.TERMINATED if terminated else StepEvent.TRUNCATED if truncated else StepEvent.STEP
        log.append(
            {"observation": observation, "reward": float(reward), "catastrophe": info["catastrophe"], "event": event}
        )
        if event.ends_episode:
            observation, _ = env.reset()
            log.append({"observation": observation, "reward": 0.0, "catastrophe": False, "event": StepEvent.RESET})
    return env_info, log


def injected_stream(log: list[dict], seed: int = 0) -> list[UInt8MultiArray]:
    """Packed records as a subscriber receives them: duplicates, losses and a late join."""
    rng = random.Random(seed)
    stream = []
    for index, record in enumerate(log, start=1):
        if index <= LATE_JOIN or index in LOST:
            continue
        stream.append(
            record_to_msg(
                index, record["observation"], record["reward"], record["catastrophe"], record["event"], "float32"
            )
        )
        if rng.random() < 0.05:
            stream.append(stream[-1])  # a duplicated message
    return stream


def delivered_indices(log: list[dict]) -> list[int]:
    return [i for i in range(1, len(log) + 1) if i > LATE_JOIN and i not in LOST]


@pytest.fixture
def ros(tmp_path):
    args = [
        "test",
        "--ros-args",
        "-p",
        f"fear_radius:={FEAR_RADIUS}",
        "-p",
        "fear_factor:=0.0",
        "-p",
        "learning_starts:=1000000",
        "-p",
        "holdout_fraction:=0.0",
        "-p",
        f"output_dir:={tmp_path}",
    ]
    rclpy.init(args=args)
    yield
    rclpy.try_shutdown()


def feed(node, info: EnvInfo, messages) -> None:
    records = node.streams[""].records if hasattr(node, "streams") else node.sources[0]
    records.receive_env_info(env_info_to_msg(info))
    for message in messages:
        records.receive_record(message)


def test_agent_assembles_exactly_the_env_transitions(ros, env_node_stand_in):
    from fear_ros.nodes.agent_node import AgentNode

    info, log = env_log()
    node = AgentNode()
    env_node_stand_in(node)
    actions: dict[int, int] = {}
    stream = node.streams[""]
    publish = stream.action_publisher.publish

    def remember(msg):
        actions[stream.queue[0].index] = msg.data  # the record being handled
        publish(msg)

    stream.action_publisher.publish = remember
    feed(node, info, injected_stream(log))
    kept = delivered_indices(log)
    expected = [(i - 1, i) for i in kept if i - 1 in kept and not log[i - 2]["event"].ends_episode]
    replay = node.agent.replay
    assert len(replay) == len(expected) == node.step
    for slot, (before, after) in enumerate(expected):
        assert np.array_equal(replay.observations[slot], log[before - 1]["observation"])
        assert np.array_equal(replay.next_observations[slot], log[after - 1]["observation"])
        assert replay.rewards[slot] == log[after - 1]["reward"]
        assert replay.catastrophes[slot] == log[after - 1]["catastrophe"]
        assert replay.terminated[slot] == (log[after - 1]["event"] == StepEvent.TERMINATED)
        assert replay.truncated[slot] == (log[after - 1]["event"] == StepEvent.TRUNCATED)
        assert replay.actions[slot] == actions[before]
    stats = stream.records.assembler.stats
    assert stats.lost == len(LOST) and stats.duplicates > 0
    node.destroy_node()


def test_fear_node_labels_exactly_the_env_states(ros):
    from fear_ros.nodes.fear_node import FearNode

    info, log = env_log()
    node = FearNode()
    feed(node, info, injected_stream(log, seed=1))
    # Reference: the delivered records straight from the log, the open window dropped at each gap.
    reference = FearBuffers(FEAR_RADIUS, 100_000, 100_000, info.observation_shape, "float32", "fifo", seed=0)
    kept = delivered_indices(log)
    for position, index in enumerate(kept):
        if position > 0 and kept[position - 1] != index - 1:
            reference.interrupt()
        record = log[index - 1]
        reference.record(
            record["observation"],
            record["catastrophe"],
            record["event"] == StepEvent.TERMINATED,
            record["event"] == StepEvent.TRUNCATED,
        )
    buffers = node.learner.buffers
    assert reference.counts.catastrophes > 3 and len(reference.danger) > 10
    assert np.array_equal(buffers.danger.contents(), reference.danger.contents())
    assert np.array_equal(buffers.safe.contents(), reference.safe.contents())
    logged = {tuple(r["observation"].tolist()) for r in log}
    lost_states = {tuple(log[i - 1]["observation"].tolist()) for i in LOST}
    for state in np.concatenate([buffers.danger.contents(), buffers.safe.contents()]):
        assert tuple(state.tolist()) in logged and tuple(state.tolist()) not in lost_states
    node.destroy_node()


def test_malformed_messages_are_rejected_and_counted_not_crashing(ros):
    from std_msgs.msg import Float32MultiArray

    from fear_ros.nodes.fear_node import FearNode

    info, log = env_log(20)
    node = FearNode()
    records = node.sources[0]
    records.receive_env_info(env_info_to_msg(info))
    records.receive_record(Float32MultiArray(data=[1.0, 2.0]))  # not a packed record
    short = record_to_msg(1, np.zeros(2, np.float32), 0.0, False, StepEvent.RESET, "float32")  # CartPole has 4
    records.receive_record(short)
    records.receive_env_info(String(data="{not json"))
    assert node.rejections.counts == {("step_record", "type"): 1, ("step_record", "size"): 1, ("env_info", "layout"): 1}
    assert len(node.learner.buffers.safe) == 0 and len(node.learner.buffers.danger) == 0
    node.destroy_node()
