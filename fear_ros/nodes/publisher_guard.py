"""Who may speak: publishers beyond the expected ones on the topics where a rogue would do harm.

A fake ``catastrophe`` labels safe states dangerous, a fake ``danger`` score misleads whoever acts
on it, a fake ``fear_model`` snapshot replaces the agent's fear replica. Each guarded topic expects
publishers of a few node names, one endpoint per name; the pure :func:`unexpected_publishers` tells
the others apart, and :class:`PublisherGuard` watches the ROS graph, warns and counts.

This is graph introspection, not authentication: a node name is whatever its owner says it is, so a
rogue under an expected name shows only by the count (a second endpoint under that name). rclpy's
message info carries no publisher GID, so strict mode cannot drop a rogue's messages alone; it
quarantines the topic instead (every message on it is dropped while an unexpected publisher is
there, the expected publishers' too). A quarantine costs data: the records it cuts short are lost, and
a latched env_info or snapshot that arrives during it is not sent again; a killed node stays in the
graph until its DDS lease runs out, so its restarted successor is a second endpoint until then.
Real per-message authentication is SROS2's job (DDS security: signed participants, access control
per topic).
"""

from __future__ import annotations

import itertools
import time
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field

from rclpy.node import Node

from fear_ros import topics
from fear_ros.config import PublisherTrustOptions
from fear_ros.nodes.diagnostics import RejectionCounter
from fear_ros.nodes.graph import Endpoint, Gid

#: Every how many periods a topic's publishers are listed even when their count has not changed.
LIST_EVERY = 8
#: Rejection kind of a message dropped because its topic is quarantined (strict mode).
UNTRUSTED = "untrusted"
#: Diagnostics key of the unexpected publishers, in total and per topic (``unexpected_publishers/<topic>``).
UNEXPECTED_KEY = "unexpected_publishers"
#: The record topics of one source: what the env node (or a real-time agent) publishes.
RECORD_TOPICS = (
    topics.STEP_RECORD,
    topics.OBSERVATION,
    topics.REWARD,
    topics.CATASTROPHE,
    topics.EPISODE_EVENT,
    topics.ENV_INFO,
)


def trusted_entry(endpoint: Endpoint, trusted: Iterable[str]) -> str | None:
    """The entry of ``trusted`` naming the endpoint's node: one with a ``/`` is a fully qualified name,
    one without matches that node name in any namespace."""
    for entry in trusted:
        if entry == (endpoint.node if "/" in entry else endpoint.node_name):
            return entry
    return None


def unexpected_publishers(
    endpoints: Sequence[Endpoint], trusted: Sequence[str], incumbents: Mapping[str, Gid] | None = None
) -> tuple[list[Endpoint], dict[str, Gid]]:
    """The unexpected endpoints among one topic's publishers, and the endpoint that holds each trusted name.

    Each trusted name may hold one endpoint: the one that held it at the previous check
    (``incumbents``, as this function returned them) while it is still in the graph, else the first
    in graph order. Unexpected are the rest: nodes of no trusted name (or not yet known by name), and
    a second endpoint under a trusted name (a rogue using the name, or a restarted node whose killed
    incarnation stays in the graph until its DDS lease runs out).
    """
    present = {endpoint.gid for endpoint in endpoints}
    held = {name: gid for name, gid in (incumbents or {}).items() if name in trusted and gid in present}
    unexpected = []
    for endpoint in endpoints:
        name = trusted_entry(endpoint, trusted)
        if name is not None and held.setdefault(name, endpoint.gid) == endpoint.gid:
            continue
        unexpected.append(endpoint)
    return unexpected, held


def pipeline_topics(
    sources: Iterable[str], record_publishers: Sequence[str], fear_publishers: Sequence[str], records: bool = True
) -> dict[str, tuple[str, ...]]:
    """The topics fear_node and agent_node guard, each with its trusted node names: every source's
    record topics (unless ``records`` is false: observe mode takes none, and a robot's own ``reward``
    topic is nobody's rogue), its danger scores, and both fear models."""
    guarded = {}
    for source in sources:
        if records:
            for name in RECORD_TOPICS:
                guarded[topics.in_source(source, name)] = tuple(record_publishers)
        for name in (topics.DANGER, topics.DANGER_STAMPED):
            guarded[topics.in_source(source, name)] = tuple(fear_publishers)
    guarded[topics.FEAR_MODEL] = guarded[topics.COMMAND_FEAR_MODEL] = tuple(fear_publishers)
    return guarded


@dataclass
class TopicWatch:
    """What the guard knows of one topic's publishers."""

    resolved: str
    trusted: tuple[str, ...]
    publisher_count: int = -1  #: at the last check (-1: not checked yet)
    unexpected: list[Endpoint] = field(default_factory=list)
    incumbents: dict[str, Gid] = field(default_factory=dict)
    reported: int = 0  #: unexpected endpoints at the last check that have been warned about
    ever_reported: bool = False


class PublisherGuard:
    """Looks at each guarded topic's publishers every ``period_s``, one topic at a time; warns once per unexpected
    (topic, node). A publisher that replaced another between two looks is found within ``LIST_EVERY`` periods.

    With ``strict``, :meth:`admit` drops (and counts as ``untrusted``) every message on a topic while
    that topic has an unexpected publisher.
    """

    def __init__(
        self,
        node: Node,
        trusted_by_topic: Mapping[str, Sequence[str]],
        rejections: RejectionCounter,
        strict: bool = False,
        period_s: float = 1.0,
    ) -> None:
        self.node = node
        self.logger = node.get_logger()
        self.rejections = rejections
        self.strict = strict
        self.period_s = period_s
        self.watches = {
            topic: TopicWatch(node.resolve_topic_name(topic), tuple(trusted))
            for topic, trusted in trusted_by_topic.items()
        }
        self.warned: set[tuple[str, str]] = set()
        self.unidentified_since: dict[Gid, float] = {}
        self.visits = 0  # turns taken by the timer, over all topics
        if self.watches:
            # One topic per tick, each still looked at every period_s: all ten graph queries in one callback
            # (~0.7 ms) held up the records queued behind it (a composed pipeline's slowest 1 % of dangers).
            self._turns = itertools.cycle(list(self.watches))
            node.create_timer(period_s / len(self.watches), self._check_next)

    @classmethod
    def for_pipeline(
        cls,
        node: Node,
        sources: Iterable[str],
        options: PublisherTrustOptions,
        rejections: RejectionCounter,
        records: bool = True,
    ) -> PublisherGuard:
        """The guard of fear_node or agent_node, from their ``trusted_*_publishers`` and ``strict_publishers``."""
        trusted = pipeline_topics(sources, options.trusted_record_publishers, options.trusted_fear_publishers, records)
        return cls(node, trusted, rejections, options.strict_publishers)

    def check(self) -> None:
        """Look at every guarded topic's publishers now."""
        for topic in self.watches:
            self._check(topic)

    def _check_next(self) -> None:
        """The next topic's turn: its publishers are listed (~0.2 ms) only when their count (~12 µs) changed, while
        any is unexpected (a name may still be coming), and in every :data:`LIST_EVERY`-th round over the topics
        (one publisher gone and another come between two turns keep the count)."""
        topic = next(self._turns)
        watch = self.watches[topic]
        listing_round = (self.visits // len(self.watches)) % LIST_EVERY == 0
        self.visits += 1
        if listing_round or watch.unexpected or self.node.count_publishers(watch.resolved) != watch.publisher_count:
            self._check(topic)

    def _check(self, topic: str) -> None:
        watch = self.watches[topic]
        endpoints = [Endpoint.from_info(info) for info in self.node.get_publishers_info_by_topic(watch.resolved)]
        watch.unexpected, watch.incumbents = unexpected_publishers(endpoints, watch.trusted, watch.incumbents)
        watch.publisher_count = len(endpoints)
        watch.reported = sum(self._report(topic, watch, endpoint) for endpoint in watch.unexpected)
        watch.ever_reported |= watch.reported > 0

    def _report(self, topic: str, watch: TopicWatch, endpoint: Endpoint) -> bool:
        """Warn of an unexpected endpoint (once per topic and node); False while it may still be getting its name."""
        if (topic, endpoint.node) in self.warned:
            return True
        if not endpoint.identified:
            # rmw learns an endpoint's node name from its participant a moment after the endpoint itself.
            first_seen = self.unidentified_since.setdefault(endpoint.gid, time.monotonic())
            if time.monotonic() - first_seen < self.period_s:
                return False
            who = "a publisher of no known ROS node"
        elif trusted_entry(endpoint, watch.trusted) is None:
            who = f"node '{endpoint.node}', not one of {list(watch.trusted)}"
        else:
            who = (
                f"a second publisher of node '{endpoint.node}' (a rogue using the name, or a restarted node "
                "whose old endpoint is still in the graph)"
            )
        effect = "its messages are ignored while it stays" if self.strict else "not enforced (strict_publishers off)"
        self.logger.warning(f"unexpected publisher on '{topic}': {who}; {effect}")
        self.warned.add((topic, endpoint.node))
        return True

    def allows(self, topic: str) -> bool:
        """Whether a message on ``topic`` may be used: always without strict mode, else only while every
        publisher of the topic is expected."""
        if not self.strict:
            return True
        watch = self.watches[topic]
        # A publisher that joined since the last check changes the count: look again before trusting the topic.
        if self.node.count_publishers(watch.resolved) != watch.publisher_count:
            self._check(topic)
        return not watch.unexpected

    def admit(self, topic: str) -> bool:
        """:meth:`allows`, counting a refused message as an ``untrusted`` rejection."""
        if self.allows(topic):
            return True
        self.rejections.reject(topic, UNTRUSTED, "the topic has an unexpected publisher (strict_publishers)")
        return False

    def as_values(self) -> dict[str, int]:
        """Diagnostics: unexpected publishers now, in total and per topic that has ever had one."""
        values = {UNEXPECTED_KEY: sum(watch.reported for watch in self.watches.values())}
        for topic, watch in self.watches.items():
            if watch.ever_reported:
                values[f"{UNEXPECTED_KEY}/{topic}"] = watch.reported
        return values
