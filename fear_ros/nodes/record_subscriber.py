"""Subscribes to the env node's per-step topics and hands complete, ordered records to a node.

Used by fear_node and agent_node alike; the pairing itself is the pure
:class:`fear_ros.core.stepping.StepAssembler`, keyed by DDS publication sequence numbers.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from rclpy.node import Node
from std_msgs.msg import Bool, Float32, String, UInt8

from fear_ros.core.stepping import StepAssembler, StepEvent, StepRecord
from fear_ros.nodes import topics
from fear_ros.nodes.diagnostics import RejectionCounter
from fear_ros.nodes.qos import LATCHED_QOS, STEP_QOS
from msg_adapters import MessageRejected
from msg_adapters.observation import msg_to_observation, observation_message_type
from msg_adapters.scalars import event_from_msg, flag_from_msg, reward_from_msg


@dataclass(frozen=True)
class EnvInfo:
    """What the env node tells consumers about its spaces (the ``env_info`` topic)."""

    env_id: str
    observation_shape: tuple[int, ...]
    observation_dtype: str
    num_actions: int

    def to_json(self) -> str:
        return json.dumps(
            {
                "env_id": self.env_id,
                "observation_shape": list(self.observation_shape),
                "observation_dtype": self.observation_dtype,
                "num_actions": self.num_actions,
            }
        )

    @classmethod
    def from_json(cls, text: str) -> EnvInfo:
        try:
            data = json.loads(text)
            return cls(
                str(data["env_id"]),
                tuple(int(s) for s in data["observation_shape"]),
                str(data["observation_dtype"]),
                int(data["num_actions"]),
            )
        except (ValueError, KeyError, TypeError) as err:
            raise MessageRejected("layout", f"env_info is not the expected JSON object: {err}") from None


class RecordSubscriber:
    """Waits for ``env_info``, then assembles records from the four per-step topics of one source.

    ``on_record(source, record)`` receives them in publication order; ``source`` is the topic prefix
    (a robot's namespace, ``''`` for a single env node in this namespace).
    """

    def __init__(
        self,
        node: Node,
        rejections: RejectionCounter,
        on_env_info: Callable[[EnvInfo], None],
        on_record: Callable[[str, StepRecord], None],
        source: str = "",
    ) -> None:
        self.node = node
        self.source = source
        self.rejections = rejections
        self.on_env_info = on_env_info
        self.on_record = on_record
        self.assembler = StepAssembler()
        self.env_info: EnvInfo | None = None
        self._subscriptions: list[Any] = []
        self.decoders: dict[str, tuple[str, type, Callable[[Any], Any]]] = {}
        node.create_subscription(String, topics.in_source(source, topics.ENV_INFO), self.receive_env_info, LATCHED_QOS)

    def receive_env_info(self, msg: String) -> None:
        """Handle the env description; the per-step subscriptions are made once it is known."""
        try:
            info = EnvInfo.from_json(msg.data)
        except MessageRejected as err:
            self.rejections.reject(topics.in_source(self.source, topics.ENV_INFO), err.kind, str(err))
            return
        if self.env_info is not None:
            if info != self.env_info:
                self.rejections.reject(
                    topics.in_source(self.source, topics.ENV_INFO), "changed", f"{info} differs from {self.env_info}"
                )
            return
        self.env_info = info
        self.on_env_info(info)
        obs_type = observation_message_type(info.observation_shape, info.observation_dtype)

        def decode_observation(msg: Any) -> Any:
            return msg_to_observation(msg, info.observation_shape, info.observation_dtype)

        def decode_event(msg: UInt8) -> StepEvent:
            return StepEvent(int(event_from_msg(msg)))

        self.decoders = {
            "observation": (topics.in_source(self.source, topics.OBSERVATION), obs_type, decode_observation),
            "reward": (topics.in_source(self.source, topics.REWARD), Float32, reward_from_msg),
            "catastrophe": (topics.in_source(self.source, topics.CATASTROPHE), Bool, flag_from_msg),
            "event": (topics.in_source(self.source, topics.EPISODE_EVENT), UInt8, decode_event),
        }
        for part, (topic, msg_type, _) in self.decoders.items():
            self._subscriptions.append(
                self.node.create_subscription(msg_type, topic, self._part_callback(part), STEP_QOS)
            )

    def _part_callback(self, part: str) -> Callable[[Any, dict], None]:
        def callback(msg: Any, info: dict) -> None:
            self.receive(part, msg, info["publication_sequence_number"])

        return callback

    def receive(self, part: str, msg: Any, sequence_number: int) -> None:
        """Decode one message (rejecting bad ones, counted) and hand on whatever records it completes."""
        topic, _, decode = self.decoders[part]
        try:
            value = decode(msg)
        except MessageRejected as err:
            self.rejections.reject(topic, err.kind, str(err))
            return
        for record in self.assembler.add(part, sequence_number, value):
            self.on_record(self.source, record)
