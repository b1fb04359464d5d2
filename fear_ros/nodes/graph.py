"""The ROS graph as fear_ros reads it: endpoints of a topic, told apart by GID.

Restarts and rogues are recognised by endpoint GID, never by counting: a SIGKILLed participant
stays in the DDS graph until its lease expires, so a restarted node is a *new* GID next to a stale
one, not a count that drops and comes back.
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass
from typing import Any

from rclpy.node import Node

Gid = tuple[int, ...]

#: The node name rmw gives an endpoint until its participant's ROS node information is discovered
#: (for good, on a DDS participant that is no ROS node at all).
UNKNOWN_NODE_NAME = "_NODE_NAME_UNKNOWN_"


@dataclass(frozen=True)
class Endpoint:
    """One publisher or subscription of a topic, as the ROS graph shows it."""

    node_name: str
    node_namespace: str
    gid: Gid

    @classmethod
    def from_info(cls, info: Any) -> Endpoint:
        """From rclpy's ``TopicEndpointInfo``."""
        return cls(info.node_name, info.node_namespace, tuple(info.endpoint_gid))

    @property
    def node(self) -> str:
        """The fully qualified node name (``/robot1/env_node``)."""
        return f"{self.node_namespace.rstrip('/')}/{self.node_name}"

    @property
    def identified(self) -> bool:
        return self.node_name != UNKNOWN_NODE_NAME


def publishers(node: Node, topic: str) -> list[Endpoint]:
    """The publishers of ``topic`` (relative names resolved in ``node``'s namespace)."""
    return [Endpoint.from_info(info) for info in node.get_publishers_info_by_topic(node.resolve_topic_name(topic))]


def subscriptions(node: Node, topic: str) -> list[Endpoint]:
    """The subscriptions of ``topic`` (relative names resolved in ``node``'s namespace)."""
    infos = node.get_subscriptions_info_by_topic(node.resolve_topic_name(topic))
    return [Endpoint.from_info(info) for info in infos]


def publisher_gids(node: Node, topic: str) -> set[Gid]:
    """GIDs of the publishers of ``topic``: one per incarnation of each publishing node."""
    return {endpoint.gid for endpoint in publishers(node, topic)}


def unsubscribed_env_nodes(env_publishers: list[Endpoint], action_subscriptions: list[Endpoint]) -> list[str]:
    """The env nodes (publishers of a source's ``env_info``) the graph does not yet show subscribed to ``action``.

    Counted per node name, one subscription per incarnation: a restarted env node stands beside its killed
    predecessor, under the same name, until the old lease runs out, and each has its own subscription. No env
    node in the graph yet is one missing (``"env_node"``): an action now would find no env to hear it.
    """
    if not env_publishers:
        return ["env_node"]
    publishing = Counter(endpoint.node for endpoint in env_publishers)
    subscribed = Counter(endpoint.node for endpoint in action_subscriptions)
    return sorted(name for name, incarnations in publishing.items() if subscribed[name] < incarnations)
