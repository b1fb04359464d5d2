"""Subscribes to the env node's packed ``step_record`` topic and hands complete, ordered records to a node.

Used by fear_node and agent_node alike. Ordering, duplicates, lost records and publisher restarts
are the pure :class:`fear_ros.core.stepping.StepAssembler`'s business, keyed by the record index
each packed record carries (:mod:`msg_adapters.step_record`).
"""

from __future__ import annotations

from collections import deque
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
    """Takes the packed records of one source, decoded once its ``env_info`` is known.

    ``on_record(source, record)`` receives them in publication order; ``source`` is the topic prefix
    (a robot's namespace, ``''`` for a single env node in this namespace). ``admit(topic)``, if given
    (the node's :class:`~fear_ros.nodes.publisher_guard.PublisherGuard`), may refuse a message before
    it is decoded, counting the refusal itself.

    In a composed process (``FearRosNode.composed``) the record subscription is made when the node
    starts: there Fast DDS handed a record to its subscriptions in the order they were made (traced;
    the middleware's order, not an rclpy promise), so nodes built in the run plan's order (fear_node,
    shield_node, agent_node) see each record in that order. Made in the env_info callbacks, the order
    was whichever env_info was delivered first: in half the composed runs the agent acted and trained
    before fear_node scored the record, and the danger came ~1.3 ms later (BENCHMARKS.md §2). Records
    that arrive before env_info are held, at most a record queue's depth, and decoded once it comes;
    one executor runs every node there, so the env cannot outrun a node still handling env_info.
    In a process of its own the subscription is made once env_info is handled, as the env node's
    start-up barrier needs: it waits for its record subscribers, and a subscriber that exists is
    then ready (an agent in another process would otherwise run ahead of a fear node still building
    its learner, past what the queue holds).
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
        self._before_env_info: deque[UInt8MultiArray] = deque()
        self._env_info_subscription = node.create_subscription(
            String, topics.in_source(source, topics.ENV_INFO), self.receive_env_info, LATCHED_QOS
        )
        self._record_subscription: Any = None
        if getattr(node, "composed", False):
            self._subscribe_records()

    def _subscribe_records(self) -> None:
        self._record_subscription = self.node.create_subscription(
            UInt8MultiArray, self.record_topic, self.receive_record, STEP_QOS
        )

    def receive_env_info(self, msg: String) -> None:
        """Handle the env description; the records held until it came (composed) are decoded now."""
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
        if self._record_subscription is None:
            self._subscribe_records()
        while self._before_env_info:
            self._decode(self._before_env_info.popleft())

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
        """Decode one packed record (held while env_info is unknown) and hand on whatever it completes."""
        if not self.admit(self.record_topic):
            return
        if self.env_info is None:
            if len(self._before_env_info) == STEP_QOS.depth:
                self._before_env_info.popleft()
                self.rejections.reject(self.record_topic, "before_env_info", "more records than the queue holds")
            self._before_env_info.append(msg)
            return
        if self._before_env_info:
            # The held records are still being handed on (a training turn took this one meanwhile): after them,
            # or the assembler would see the newer first and drop the held ones as duplicates.
            self._before_env_info.append(msg)
            return
        self._decode(msg)

    def _decode(self, msg: UInt8MultiArray) -> None:
        """Rejects a bad record, counted; the assembler releases the complete ones in order."""
        assert self.env_info is not None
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
