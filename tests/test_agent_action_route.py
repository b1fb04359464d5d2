"""agent_node acts only once its action can reach env_node.

Actions are volatile: one published before the agent's publisher has matched env_node's subscription is
lost, and lockstep then waits for it forever (env_node for the action, the agent for the next record). env_node
starts an episode when it has matched the agent's *record* subscription, which says nothing about the other
direction, so under load the first action could go nowhere: a rare start-up hang of `fear-ros launch`.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import rclpy
from rclpy.executors import SingleThreadedExecutor
from std_msgs.msg import Int32

from fear_ros import topics
from fear_ros.qos import ACTION_QOS
from fear_ros.records import EnvInfo, StepEvent
from msg_adapters.env_info import env_info_to_msg
from msg_adapters.step_record import record_to_msg
from tests.configs import ros_arguments

INFO = EnvInfo("test/Vector-v0", (4,), "float32", 2)


def test_the_first_action_waits_for_env_nodes_subscription_then_reaches_it(tmp_path: Path):
    rclpy.init(args=ros_arguments("route", {"total_steps": 100, "checkpoint_interval": 0, "output_dir": str(tmp_path)}))
    try:
        from fear_ros.nodes.agent_node import AgentNode

        agent = AgentNode()
        receive = {s.topic_name: s.callback for s in agent.subscriptions}
        receive["/env_info"](env_info_to_msg(INFO))
        receive = {s.topic_name: s.callback for s in agent.subscriptions}
        receive["/step_record"](record_to_msg(1, np.zeros(4, np.float32), 0.0, False, StepEvent.RESET, "float32"))
        assert agent.routed_sources == set(), "no subscriber on 'action' yet: the agent holds its first action"

        # env_node's subscription is discovered only now, after the record.
        env_stand_in = rclpy.create_node("env_node", context=agent.context)
        heard: list[int] = []
        env_stand_in.create_subscription(Int32, topics.ACTION, lambda msg: heard.append(msg.data), ACTION_QOS)
        executor = SingleThreadedExecutor(context=agent.context)
        executor.add_node(agent)
        executor.add_node(env_stand_in)
        deadline = time.monotonic() + 20
        while not heard:  # the agent's 0.1 s timer retries the held record
            assert time.monotonic() < deadline, "the first action never reached the late subscriber"
            executor.spin_once(timeout_sec=0.05)
        assert len(heard) == 1 and 0 <= heard[0] < INFO.num_actions
        assert agent.routed_sources == {""}
        executor.shutdown()
        env_stand_in.destroy_node()
        agent.destroy_node()
    finally:
        rclpy.try_shutdown()
