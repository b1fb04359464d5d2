"""Publishes records (observation, reward, catastrophe, episode event) and the latched env_info.

The counterpart of :mod:`fear_ros.nodes.record_subscriber`. Each record goes out twice: packed into
one ``step_record`` message (what fear_node and agent_node take: one executor wake-up per record
instead of four) and as one message on each of the four plain topics, for ``ros2 topic echo``,
bags and any other consumer; those are published exactly once per record, so their publication
sequence numbers pair them in a bag as the packed record's index does live. env_node publishes the
records of a gymnasium env; in real-time mode agent_node publishes the records of its control
ticks, so an unchanged fear_node labels robot data too.
"""

from __future__ import annotations

import numpy as np
from rclpy.node import Node
from std_msgs.msg import Bool, Float32, String, UInt8, UInt8MultiArray

from fear_ros import topics
from fear_ros.qos import LATCHED_QOS, STEP_QOS
from fear_ros.records import EnvInfo, ExecutedCommand, StepEvent
from msg_adapters.env_info import env_info_to_msg
from msg_adapters.observation import observation_message_type, observation_to_msg
from msg_adapters.scalars import event_to_msg, flag_to_msg, reward_to_msg
from msg_adapters.step_record import record_to_msg


class RecordPublisher:
    """The publishing side of the record topics for one source."""

    def __init__(self, node: Node, info: EnvInfo, source: str = "") -> None:
        obs_type = observation_message_type(info.observation_shape, info.observation_dtype)
        self.observation_dtype = info.observation_dtype
        self.step_record_publisher = node.create_publisher(
            UInt8MultiArray, topics.in_source(source, topics.STEP_RECORD), STEP_QOS
        )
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
        self.info_publisher.publish(env_info_to_msg(info))
        self.count = 0

    def publish(
        self,
        observation: np.ndarray,
        reward: float,
        catastrophe: bool,
        event: StepEvent,
        command: ExecutedCommand | None = None,
        stamp_ns: int = 0,
    ) -> int:
        """Publish one record; returns its index (the publication sequence number its parts carry).

        ``command`` (executed from the previous record's observation to this one) and ``stamp_ns`` (when
        the observation was taken) travel in the packed record only (step_record version 2).
        """
        packed = record_to_msg(
            self.count + 1, observation, reward, catastrophe, event, self.observation_dtype, command, stamp_ns
        )
        messages = (
            observation_to_msg(observation),
            reward_to_msg(reward),
            flag_to_msg(catastrophe),
            event_to_msg(int(event)),
        )
        self.step_record_publisher.publish(packed)
        for publisher, message in zip(self.publishers, messages, strict=True):
            publisher.publish(message)
        self.count += 1
        return self.count

    def subscriber_count(self) -> int:
        """How many subscribers take whole records: those of ``step_record`` (fear_node, agent_node) plus
        those subscribed to all four plain topics (a recorder)."""
        plain = min(publisher.get_subscription_count() for publisher in self.publishers)
        return self.step_record_publisher.get_subscription_count() + plain
