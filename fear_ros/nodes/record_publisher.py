"""Publishes records (observation, reward, catastrophe, episode event) and the latched env_info.

The counterpart of :mod:`fear_ros.nodes.record_subscriber`: exactly one message per topic per record,
always all four, so publication sequence numbers pair them. env_node publishes the records of a
gymnasium env; in real-time mode agent_node publishes the records of its control ticks, so an
unchanged fear_node labels robot data too.
"""

from __future__ import annotations

import numpy as np
from rclpy.node import Node
from std_msgs.msg import Bool, Float32, String, UInt8

from fear_ros.core.stepping import StepEvent
from fear_ros.nodes import topics
from fear_ros.nodes.qos import LATCHED_QOS, STEP_QOS
from fear_ros.nodes.record_subscriber import EnvInfo
from msg_adapters.observation import observation_message_type, observation_to_msg
from msg_adapters.scalars import event_to_msg, flag_to_msg, reward_to_msg


class RecordPublisher:
    """The publishing side of the record topics for one source."""

    def __init__(self, node: Node, info: EnvInfo, source: str = "") -> None:
        obs_type = observation_message_type(info.observation_shape, info.observation_dtype)
        self.publishers = [
            node.create_publisher(msg_type, topics.in_source(source, name), STEP_QOS)
            for msg_type, name in (
                (obs_type, topics.OBSERVATION),
                (Float32, topics.REWARD),
                (Bool, topics.CATASTROPHE),
                (UInt8, topics.EPISODE_EVENT),
            )
        ]
        self.info_publisher = node.create_publisher(String, topics.in_source(source, topics.ENV_INFO), LATCHED_QOS)
        self.info_publisher.publish(String(data=info.to_json()))
        self.count = 0

    def publish(self, observation: np.ndarray, reward: float, catastrophe: bool, event: StepEvent) -> int:
        """Publish one record; returns its index (the publication sequence number its parts carry)."""
        messages = (
            observation_to_msg(observation),
            reward_to_msg(reward),
            flag_to_msg(catastrophe),
            event_to_msg(int(event)),
        )
        for publisher, message in zip(self.publishers, messages, strict=True):
            publisher.publish(message)
        self.count += 1
        return self.count

    def min_subscribers(self) -> int:
        """The fewest subscribers any of the record topics has."""
        return min(p.get_subscription_count() for p in self.publishers)
