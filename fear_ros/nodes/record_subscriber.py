"""Subscribes to the env node's packed ``step_record`` topic and hands complete, ordered records to a node.

Used by fear_node and agent_node alike. Ordering, duplicates, lost records and publisher restarts
are the pure :class:`fear_ros.core.stepping.StepAssembler`'s business, keyed by the record index
each packed record carries (:mod:`msg_adapters.step_record`).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from rclpy.node import Node
from std_msgs.msg import String, UInt8MultiArray

from fear_ros import topics
from fear_ros.core.stepping import StepAssembler
from fear_ros.nodes import graph
from fear_ros.nodes.diagnostics import RejectionCounter
from fear_ros.qos import LATCHED_QOS, STEP_QOS
from fear_ros.records import EnvInfo, StepRecord
from msg_adapters import MessageRejected
from msg_adapters.env_info import msg_to_env_info
from msg_adapters.step_record import msg_to_record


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
        self._env_info_subscription = node.create_subscription(
            String, topics.in_source(source, topics.ENV_INFO), self.receive_env_info, LATCHED_QOS
        )

    def receive_env_info(self, msg: String) -> None:
        """Handle the env description; the record subscription is made once it is known."""
        if not self.admit(topics.in_source(self.source, topics.ENV_INFO)):
            return
        try:
            info = msg_to_env_info(msg)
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

    def close(self) -> None:
        """Destroy its subscriptions (a managed node's cleanup)."""
        for subscription in (self._env_info_subscription, self._record_subscription):
            if subscription is not None:
                self.node.destroy_subscription(subscription)
        self._env_info_subscription = self._record_subscription = None

    def take_queued(self) -> None:
        """Take every record already waiting in the subscription's queue and hand each on, in order.

        For a node that must not fall behind a burst (fear_node, pipelined): the executor's own events
        for the records taken here find nothing left and run no callback.
        """
        subscription = self._record_subscription
        while subscription is not None:
            with subscription.handle:
                taken = subscription.handle.take_message(subscription.msg_type, subscription.raw)
            if taken is None:
                return
            self.receive_record(taken[0])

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
            "event": step.event,
        }
        if step.command is not None:
            parts["command"] = step.command
        if step.stamp_ns:
            parts["stamp_ns"] = step.stamp_ns
        # The assembler keeps the books (duplicates, lost records, restarts) as for separate parts.
        for record in self.assembler.add_record(step.index, parts):
            self.on_record(self.source, record)
