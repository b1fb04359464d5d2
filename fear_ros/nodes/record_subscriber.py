"""Subscribes to the env node's packed ``step_record`` topic and hands complete, ordered records to a node.

Used by fear_node and agent_node alike. Ordering, duplicates, lost records and publisher restarts
are the pure :class:`fear_ros.core.stepping.StepAssembler`'s business, keyed by the record index
each packed record carries (:mod:`msg_adapters.step_record`).
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from rclpy.node import Node
from std_msgs.msg import String, UInt8MultiArray

from fear_ros import topics
from fear_ros.core.spaces import is_image_observation
from fear_ros.core.stepping import StepAssembler, StepEvent, StepRecord
from fear_ros.nodes import graph
from fear_ros.nodes.diagnostics import RejectionCounter
from fear_ros.qos import LATCHED_QOS, STEP_QOS
from msg_adapters import MessageRejected
from msg_adapters.step_record import msg_to_record

ENV_INFO_KEYS_ORDER = ("env_id", "observation_shape", "observation_dtype", "num_actions")
ENV_INFO_KEYS = frozenset(ENV_INFO_KEYS_ORDER)
#: The observation dtypes an env_info may name (numeric dtypes the buffers and networks take).
OBSERVATION_DTYPES = frozenset(
    {"bool", "uint8", "int8", "uint16", "int16", "uint32", "int32", "int64", "float32", "float64"}
)
#: At most this many elements per observation (37 Atari stacks of 4x84x84): a bigger one is refused, not allocated.
MAX_OBSERVATION_ELEMENTS = 2**20
#: The Nature CNN's three convolutions need images of at least 36x36.
MIN_IMAGE_SIDE = 36
MAX_ACTIONS = 2**16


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
        """Parse and check an env description; anything a learner could not be built from is rejected."""
        try:
            data = json.loads(text)
        except (ValueError, RecursionError) as err:  # RecursionError: nesting deeper than the decoder's stack
            raise MessageRejected("layout", f"env_info is not JSON: {err}") from None
        if not isinstance(data, dict) or not ENV_INFO_KEYS <= data.keys():
            raise MessageRejected("layout", f"env_info must be an object with {sorted(ENV_INFO_KEYS)}")
        env_id, shape, dtype, num_actions = (data[key] for key in ENV_INFO_KEYS_ORDER)
        if not isinstance(env_id, str) or not isinstance(dtype, str):
            raise MessageRejected("layout", "env_info's env_id and observation_dtype must be strings")
        if not isinstance(shape, list) or not shape or not all(type(size) is int for size in shape):
            raise MessageRejected("layout", f"observation_shape must be a non-empty list of integers, got {shape!r}")
        if type(num_actions) is not int:
            raise MessageRejected("layout", f"num_actions must be an integer, got {num_actions!r}")
        if min(shape) < 1 or math.prod(shape) > MAX_OBSERVATION_ELEMENTS:
            raise MessageRejected("size", f"observation_shape {shape} is not 1 to {MAX_OBSERVATION_ELEMENTS} elements")
        if dtype not in OBSERVATION_DTYPES:
            raise MessageRejected("dtype", f"observation_dtype {dtype!r} is not one of {sorted(OBSERVATION_DTYPES)}")
        if is_image_observation(shape, dtype) and min(shape[1:]) < MIN_IMAGE_SIDE:
            raise MessageRejected("size", f"image observations need at least {MIN_IMAGE_SIDE}x{MIN_IMAGE_SIDE} pixels")
        if not 1 <= num_actions <= MAX_ACTIONS:
            raise MessageRejected("range", f"num_actions {num_actions} outside [1, {MAX_ACTIONS}]")
        return cls(env_id, tuple(shape), dtype, num_actions)


class RecordSubscriber:
    """Waits for ``env_info``, then takes the packed records of one source.

    ``on_record(source, record)`` receives them in publication order; ``source`` is the topic prefix
    (a robot's namespace, ``''`` for a single env node in this namespace). ``admit(topic)``, if given
    (the node's :class:`~fear_ros.nodes.publisher_guard.PublisherGuard`), may refuse a message before
    it is decoded, counting the refusal itself.
    """

    def __init__(
        self,
        node: Node,
        rejections: RejectionCounter,
        on_env_info: Callable[[EnvInfo], None],
        on_record: Callable[[str, StepRecord], None],
        source: str = "",
        admit: Callable[[str], bool] | None = None,
    ) -> None:
        self.node = node
        self.source = source
        self.admit = admit or (lambda topic: True)
        self.rejections = rejections
        self.on_env_info = on_env_info
        self.on_record = on_record
        self.assembler = StepAssembler()
        self.env_info: EnvInfo | None = None
        self.known_env_publishers: set[graph.Gid] = set()
        self.record_topic = topics.in_source(source, topics.STEP_RECORD)
        self._record_subscription: Any = None
        node.create_subscription(String, topics.in_source(source, topics.ENV_INFO), self.receive_env_info, LATCHED_QOS)

    def receive_env_info(self, msg: String) -> None:
        """Handle the env description; the record subscription is made once it is known."""
        if not self.admit(topics.in_source(self.source, topics.ENV_INFO)):
            return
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
            # env_info is latched and published once per env node: the same one from a new publisher is a
            # restarted env node, whose records are numbered from 1 again. From a known publisher: a repeat.
            publishers = graph.publisher_gids(self.node, topics.in_source(self.source, topics.ENV_INFO))
            if publishers - self.known_env_publishers:
                self.known_env_publishers |= publishers
                self.node.get_logger().warning(f"env node '{self.source or '/'}' restarted: its records start anew")
                for record in self.assembler.restart():
                    self.on_record(self.source, record)
            return
        self.known_env_publishers = graph.publisher_gids(self.node, topics.in_source(self.source, topics.ENV_INFO))
        self.env_info = info
        self.on_env_info(info)
        self._record_subscription = self.node.create_subscription(
            UInt8MultiArray, self.record_topic, self.receive_record, STEP_QOS
        )

    def receive_record(self, msg: UInt8MultiArray) -> None:
        """Decode one packed record (rejecting bad ones, counted) and hand on whatever it completes."""
        if not self.admit(self.record_topic):
            return
        assert self.env_info is not None  # subscribed only once env_info is known
        try:
            step = msg_to_record(msg, self.env_info.observation_shape, self.env_info.observation_dtype)
        except MessageRejected as err:
            self.rejections.reject(self.record_topic, err.kind, str(err))
            return
        parts = {
            "observation": step.observation,
            "reward": step.reward,
            "catastrophe": step.catastrophe,
            "event": StepEvent(int(step.event)),
        }
        # The assembler keeps the books (duplicates, lost records, restarts) as for separate parts.
        for record in self.assembler.add_record(step.index, parts):
            self.on_record(self.source, record)
