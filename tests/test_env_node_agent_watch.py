"""env_node starts a restarted agent a fresh episode, however the graph's count of action publishers moved.

The watch lists the action publishers only when their count changed, or every few ticks: one agent gone and
another come between two ticks keeps the count, and only the periodic listing finds the new one.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest
import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from std_msgs.msg import Int32, UInt8MultiArray

from fear_ros import topics
from fear_ros.qos import ACTION_QOS, STEP_QOS
from fear_ros.ros_domain import claim_private_domain_id
from tests.configs import ros_arguments


@pytest.fixture
def env(tmp_path: Path) -> Iterator:
    # A domain of its own: a lingering action publisher of another test would look like a restarted agent here.
    params = {"env_id": "CartPole-v0", "wait_for_subscribers": 0, "output_dir": str(tmp_path)}
    rclpy.init(args=ros_arguments("watch", params), domain_id=claim_private_domain_id())
    from fear_ros.nodes.env_node import EnvNode

    node = EnvNode()
    yield node
    node.destroy_node()
    rclpy.try_shutdown()


def stand_in_agent() -> Node:
    """What the watch looks for in an agent: an ``agent_node`` publishing actions and taking records."""
    node = rclpy.create_node("agent_node")
    node.create_publisher(Int32, topics.ACTION, ACTION_QOS)
    node.create_subscription(UInt8MultiArray, topics.STEP_RECORD, lambda msg: None, STEP_QOS)
    return node


def knows_one_agent(env) -> bool:
    """The env has started, knows one agent's publisher and has counted it (its next tick needs no listing)."""
    return env.started and len(env.agent_publishers) == 1 and env.watched_action_publishers == 1


class Graph:
    """env_node and stand-in agents on one executor; the first agent is known to env_node when a test starts."""

    def __init__(self, env) -> None:
        self.env = env
        self.executor = SingleThreadedExecutor()
        self.executor.add_node(env)
        self.agents: list[Node] = []
        self.first = self.add_agent()
        self.spin_until(lambda: knows_one_agent(env), 10, "env_node to know the agent")

    def add_agent(self) -> Node:
        self.agents.append(stand_in_agent())
        self.executor.add_node(self.agents[-1])
        return self.agents[-1]

    def remove_agent(self, agent: Node) -> None:
        self.executor.remove_node(agent)
        self.agents.remove(agent)
        agent.destroy_node()

    def spin_until(self, done: Callable[[], bool], timeout_s: float, what: str) -> None:
        deadline = time.monotonic() + timeout_s
        while not done():
            assert time.monotonic() < deadline, f"timed out waiting for {what}"
            self.executor.spin_once(timeout_sec=0.05)

    def close(self) -> None:
        self.executor.shutdown(timeout_sec=1.0)
        for agent in self.agents:
            agent.destroy_node()


@pytest.fixture
def watched(env) -> Iterator[Graph]:
    graph = Graph(env)
    yield graph
    graph.close()


def test_an_agent_swapped_between_two_ticks_is_found_by_the_periodic_listing(watched):
    env = watched.env
    env.count_publishers = lambda topic: 1  # the swap below never shows in the count
    watched.remove_agent(watched.first)
    watched.add_agent()
    records = env.record_publisher.count
    watched.spin_until(lambda: env.agent_restarts == 1, 15, "the restart to be found")
    assert len(env.agent_publishers) == 2, "the new agent's publisher is known now"
    assert env.record_publisher.count == records + 2, "the episode truncated, and a fresh one's reset record"


def test_an_agent_added_beside_the_first_is_found_as_soon_as_the_count_changes(watched):
    env = watched.env
    listings = []
    publishers = env.get_publishers_info_by_topic

    def counted(topic: str):
        listings.append(topic)
        return publishers(topic)

    env.get_publishers_info_by_topic = counted
    ticks = env.watch_ticks
    watched.spin_until(lambda: env.watch_ticks >= ticks + 3, 5, "three ticks of the watch")
    quiet = len(listings)
    watched.add_agent()
    watched.spin_until(lambda: env.agent_restarts == 1, 10, "the restart to be found")
    # A SIGKILLed agent's endpoint stays until its lease ends: the new one is a second publisher.
    assert quiet <= 1, "an unchanged count lists the graph only on the periodic tick"
    assert len(env.agent_publishers) == 2
