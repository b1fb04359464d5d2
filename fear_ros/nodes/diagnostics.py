"""Diagnostics messages and the counting of rejected input, shared by every node."""

from __future__ import annotations

from collections import Counter
from typing import Any

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rclpy.node import Node

from fear_ros import topics
from fear_ros.qos import DIAGNOSTICS_QOS

#: Diagnostics keys of rejection counts: ``rejected/<topic>/<kind>`` (the topic as the node names it).
REJECTED_PREFIX = "rejected/"


class RejectionCounter:
    """Counts rejected messages per (topic, kind), never crashing.

    Only the first message of each (topic, kind) is logged, so a publisher flooding a topic with bad
    input cannot flood the log; the counts go out on the diagnostics topic (:meth:`as_values`).
    """

    def __init__(self, node: Node) -> None:
        self.logger = node.get_logger()
        self.counts: Counter[tuple[str, str]] = Counter()

    def reject(self, topic: str, kind: str, reason: str) -> None:
        key = (topic, kind)
        if not self.counts[key]:
            self.logger.warning(f"rejected a message on '{topic}' ({kind}): {reason}; further ones are only counted")
        self.counts[key] += 1

    @property
    def total(self) -> int:
        return sum(self.counts.values())

    def as_values(self) -> dict[str, int]:
        """The counts as diagnostics key/values, ``{"rejected/<topic>/<kind>": n}``, sorted by key."""
        return {f"{REJECTED_PREFIX}{topic}/{kind}": n for (topic, kind), n in sorted(self.counts.items())}


class DiagnosticsPublisher:
    """Publishes one DiagnosticStatus named after the node, with key/value pairs."""

    def __init__(self, node: Node, name: str) -> None:
        self.node = node
        self.name = name
        self.publisher = node.create_publisher(DiagnosticArray, topics.DIAGNOSTICS, DIAGNOSTICS_QOS)

    def publish(self, values: dict[str, Any], message: str = "ok", level: bytes = DiagnosticStatus.OK) -> None:
        status = DiagnosticStatus(
            level=level,
            name=self.name,
            message=message,
            hardware_id=self.node.get_fully_qualified_name(),
            values=[KeyValue(key=k, value="" if v is None else str(v)) for k, v in values.items()],
        )
        array = DiagnosticArray(status=[status])
        array.header.stamp = self.node.get_clock().now().to_msg()
        self.publisher.publish(array)


def status_values(status: DiagnosticStatus) -> dict[str, str]:
    """The key/value pairs of a status as a dict (for subscribers such as the launcher)."""
    return {kv.key: kv.value for kv in status.values}


def rejection_counts(values: dict[str, str]) -> dict[tuple[str, str], int]:
    """The ``(topic, kind) -> count`` pairs in a status's values (:func:`status_values`); inverse of ``as_values``.

    A topic may contain ``/`` (``robot2/reward``); a kind never does, so the key splits at its last ``/``.
    """
    counts = {}
    for key, value in values.items():
        if key.startswith(REJECTED_PREFIX):
            topic, _, kind = key.removeprefix(REJECTED_PREFIX).rpartition("/")
            counts[(topic, kind)] = int(value)
    return counts
