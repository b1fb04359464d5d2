"""Recordings without a ROS graph: an env under a scripted policy, written as the recorder would write it.

:func:`write_pipeline_bag` publishes nothing: it encodes each record with the message adapters
env_node uses (``observation_to_msg``, ``reward_to_msg``, ...), serializes it to CDR and writes the
four per-step topics plus the latched ``env_info`` with the sequence numbers a single env_node
would have given them. It makes test and benchmark recordings in seconds instead of a pipeline run.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from fear_ros import topics
from fear_ros.bag.adapters import serialize
from fear_ros.bag.storage import BagWriter, qos_to_rosbags
from fear_ros.config import EnvConfig
from fear_ros.envs.factory import describe_env, make_env
from fear_ros.qos import LATCHED_QOS, STEP_QOS
from fear_ros.records import EnvInfo, StepEvent
from msg_adapters.env_info import env_info_to_msg
from msg_adapters.observation import observation_message_type, observation_to_msg
from msg_adapters.scalars import event_to_msg, flag_to_msg, reward_to_msg

#: A policy: (rng, observation, episode number) -> action index.
Policy = Callable[[np.random.Generator, np.ndarray, int], int]


def drifting_policy(num_actions: int = 2, biases: Sequence[float] = (0.2, 0.35, 0.5, 0.65, 0.8)) -> Policy:
    """Random actions whose P(last action) is redrawn from ``biases`` each episode (drifts both ways)."""
    chosen: dict[int, float] = {}

    def act(rng: np.random.Generator, observation: np.ndarray, episode: int) -> int:
        if episode not in chosen:
            chosen.clear()
            chosen[episode] = float(rng.choice(biases))
        if num_actions == 2:
            return int(rng.random() < chosen[episode])
        return int(rng.integers(num_actions))

    return act


def rollout(
    env_config: EnvConfig, steps: int, seed: int, policy: Policy | None = None
) -> tuple[EnvInfo, list[dict[str, Any]]]:
    """``steps`` env steps as env_node's records (reset records included), like its step log."""
    env = make_env(env_config, seed=seed)
    info = describe_env(env, env_config.env_id)
    policy = policy or drifting_policy(info.num_actions)
    rng = np.random.default_rng(seed)
    observation, _ = env.reset()
    records = [{"observation": observation, "reward": 0.0, "catastrophe": False, "event": StepEvent.RESET}]
    episode = 0
    for _ in range(steps):
        action = policy(rng, observation, episode)
        observation, reward, terminated, truncated, step_info = env.step(action)
        event = StepEvent.TERMINATED if terminated else StepEvent.TRUNCATED if truncated else StepEvent.STEP
        records.append(
            {
                "observation": observation,
                "reward": float(reward),
                "catastrophe": bool(step_info["catastrophe"]),
                "event": event,
            }
        )
        if event.ends_episode:
            episode += 1
            observation, _ = env.reset()
            records.append({"observation": observation, "reward": 0.0, "catastrophe": False, "event": StepEvent.RESET})
    env.close()
    return info, records


def write_pipeline_bag(
    path: str | Path,
    env_info: EnvInfo,
    records: Sequence[dict[str, Any]],
    storage: str = "mcap",
    start_ns: int = 1_700_000_000_000_000_000,
    period_ns: int = 2_000_000,
    namespace: str = "",
) -> Path:
    """Write ``records`` on the pipeline topics as fear_ros' recorder would; returns the bag path."""
    prefix = topics.join_namespace(namespace)
    obs_type = observation_message_type(env_info.observation_shape, env_info.observation_dtype)
    obs_msgtype = "sensor_msgs/msg/Image" if obs_type.__name__ == "Image" else "std_msgs/msg/Float32MultiArray"
    step_topics = {
        "observation": (f"{prefix}/{topics.OBSERVATION}", obs_msgtype),
        "reward": (f"{prefix}/{topics.REWARD}", "std_msgs/msg/Float32"),
        "catastrophe": (f"{prefix}/{topics.CATASTROPHE}", "std_msgs/msg/Bool"),
        "event": (f"{prefix}/{topics.EPISODE_EVENT}", "std_msgs/msg/UInt8"),
    }
    with BagWriter(path, storage=storage) as bag:
        info_topic = f"{prefix}/{topics.ENV_INFO}"
        bag.add_topic(info_topic, "std_msgs/msg/String", [qos_to_rosbags(LATCHED_QOS)])
        for topic, msgtype in step_topics.values():
            bag.add_topic(topic, msgtype, [qos_to_rosbags(STEP_QOS)])
        bag.write(info_topic, start_ns, serialize(env_info_to_msg(env_info)), 1)
        for index, record in enumerate(records, start=1):
            stamp = start_ns + index * period_ns
            messages = {
                "observation": observation_to_msg(np.asarray(record["observation"])),
                "reward": reward_to_msg(record["reward"]),
                "catastrophe": flag_to_msg(bool(record["catastrophe"])),
                "event": event_to_msg(int(record["event"])),
            }
            for part, (topic, _) in step_topics.items():
                bag.write(topic, stamp, serialize(messages[part]), index)
    return Path(path)
