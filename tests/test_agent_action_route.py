"""agent_node acts only once its action can reach the env node, at start and after an env node restart.

Actions are volatile: one published before the agent's publisher has matched env_node's subscription is
lost, and lockstep then waits for it forever (env_node for the action, the agent for the next record). env_node
starts an episode when it has matched the agent's *record* subscription, which says nothing about the other
direction, so under load the first action could go nowhere: a rare start-up hang of `fear-ros launch`.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
import rclpy
from rclpy.executors import SingleThreadedExecutor
from std_msgs.msg import Int32, String

from fear_ros import topics
from fear_ros.nodes.graph import Endpoint, unsubscribed_env_nodes
from fear_ros.qos import ACTION_QOS, LATCHED_QOS
from fear_ros.records import EnvInfo, StepEvent
from fear_ros.ros_domain import claim_private_domain_id
from msg_adapters.env_info import env_info_to_msg
from msg_adapters.step_record import record_to_msg
from tests.configs import ros_arguments

INFO = EnvInfo("test/Vector-v0", (4,), "float32", 2)


def endpoint(node: str, gid: int) -> Endpoint:
    return Endpoint(node, "/", (gid,))


def test_an_env_node_counts_as_subscribed_with_one_subscription_per_incarnation():
    env, restarted, recorder = endpoint("env_node", 1), endpoint("env_node", 2), endpoint("recorder_node", 3)
    assert unsubscribed_env_nodes([], [env]) == ["env_node"], "no env node in the graph yet"
    assert unsubscribed_env_nodes([env], [recorder]) == ["/env_node"], "the recorder's subscription is not env_node's"
    assert unsubscribed_env_nodes([env], [recorder, env]) == []
    assert unsubscribed_env_nodes([env, restarted], [env]) == ["/env_node"], "the restarted one has none yet"
    assert unsubscribed_env_nodes([env, restarted], [env, restarted]) == []


@pytest.fixture(scope="module")
def quiet_domain() -> int:
    """A domain of these tests' own: an env node SIGKILLed by an earlier test stays in the session domain's graph
    until its lease runs out (20 s), and the agent would take its subscription for a live one."""
    return claim_private_domain_id()


@pytest.fixture
def agent(tmp_path: Path, quiet_domain: int):
    params = {"total_steps": 100, "checkpoint_interval": 0, "output_dir": str(tmp_path)}
    rclpy.init(args=ros_arguments("route", params), domain_id=quiet_domain)
    from fear_ros.nodes.agent_node import AgentNode

    node = AgentNode()
    yield node
    node.destroy_node()
    rclpy.try_shutdown()


def callbacks(node) -> dict[str, Callable]:
    return {s.topic_name: s.callback for s in node.subscriptions}


def reset_record():
    return record_to_msg(1, np.zeros(4, np.float32), 0.0, False, StepEvent.RESET, "float32")


def spin_until(nodes: list, condition: Callable[[], bool], message: str) -> None:
    executor = SingleThreadedExecutor(context=nodes[0].context)
    for node in nodes:
        executor.add_node(node)
    deadline = time.monotonic() + 20
    while not condition():  # the agent's 0.1 s timer retries the held record
        assert time.monotonic() < deadline, message
        executor.spin_once(timeout_sec=0.05)
    executor.shutdown()


def test_the_first_action_waits_for_env_nodes_subscription_then_reaches_it(agent, env_node_stand_in):
    callbacks(agent)["/env_info"](env_info_to_msg(INFO))
    callbacks(agent)["/step_record"](reset_record())
    assert agent.streams[""].routed_env_publishers is None, "no env node in the graph: the first action is held"

    env_node, heard = env_node_stand_in(agent)  # discovered only now, after the record
    spin_until([agent, env_node], lambda: bool(heard), "the first action never reached the late subscriber")
    assert len(heard) == 1 and 0 <= heard[0] < INFO.num_actions


def test_after_an_env_node_restart_the_agent_waits_for_the_new_ones_subscription(agent, env_node_stand_in, request):
    old_env, old_heard = env_node_stand_in(agent)
    callbacks(agent)["/env_info"](env_info_to_msg(INFO))
    callbacks(agent)["/step_record"](reset_record())
    spin_until([agent, old_env], lambda: bool(old_heard), "the first env node never got its action")

    # The restarted env node, under the same name, beside its predecessor: env_info first, its action
    # subscription a moment later (as discovery may show them).
    new_env = rclpy.create_node("env_node", context=agent.context)
    request.addfinalizer(new_env.destroy_node)
    new_env.create_publisher(String, topics.ENV_INFO, LATCHED_QOS)
    spin_until([agent], lambda: agent.count_publishers(topics.ENV_INFO) == 2, "the new env_info never showed")
    callbacks(agent)["/env_info"](env_info_to_msg(INFO))  # from a new publisher: the env node restarted
    callbacks(agent)["/step_record"](reset_record())  # its records are numbered from 1 again
    assert agent.streams[""].routed_env_publishers is None, "the new env node has no subscription: action held"

    new_heard: list[int] = []
    new_env.create_subscription(Int32, topics.ACTION, lambda msg: new_heard.append(msg.data), ACTION_QOS)
    spin_until([agent, old_env, new_env], lambda: bool(new_heard), "the restarted env node never got its action")
    assert len(new_heard) == 1


def test_a_graph_that_never_settles_delays_the_first_action_by_the_grace_period_only(agent, request, monkeypatch):
    import fear_ros.nodes.agent_node as agent_node

    monkeypatch.setattr(agent_node, "ROUTE_GRACE_S", 0.5)
    # An env whose env_info and action endpoints live in two nodes: the graph never shows "env_node" subscribed.
    env_info_node = rclpy.create_node("env_node", context=agent.context)
    action_node = rclpy.create_node("env_action_shim", context=agent.context)
    for node in (env_info_node, action_node):
        request.addfinalizer(node.destroy_node)
    env_info_node.create_publisher(String, topics.ENV_INFO, LATCHED_QOS)
    heard: list[int] = []
    action_node.create_subscription(Int32, topics.ACTION, lambda msg: heard.append(msg.data), ACTION_QOS)
    spin_until([agent], lambda: agent.streams[""].action_publisher.get_subscription_count() == 1, "never matched")
    callbacks(agent)["/env_info"](env_info_to_msg(INFO))
    started = time.monotonic()
    callbacks(agent)["/step_record"](reset_record())
    assert agent.streams[""].routed_env_publishers is None, "held: no subscription of env_node in the graph"
    spin_until([agent, action_node], lambda: bool(heard), "the grace period never let the action out")
    assert time.monotonic() - started >= 0.5 and len(heard) == 1
