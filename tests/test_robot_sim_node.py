"""robot_sim_node in-process, on config/robot_sim.yaml: topics, sim clock, cmd_vel, collision, reset service.

The agent's robot interface from the same file's ``/**/agent_node`` section is fed the live messages,
so the file is checked to wire an agent to this simulator.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest
import rclpy
import yaml
from geometry_msgs.msg import Twist
from nav_msgs.msg import Odometry
from rclpy.executors import SingleThreadedExecutor
from rclpy.parameter import Parameter
from rclpy.qos import QoSProfile, ReliabilityPolicy, qos_profile_sensor_data
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import LaserScan
from std_msgs.msg import Bool, Float32
from std_srvs.srv import Empty

from fear_ros.rules.robot import RobotInterface
from msg_adapters.odometry import OdometryAdapter

CONFIG = Path(__file__).resolve().parents[1] / "config" / "robot_sim.yaml"
BEST_EFFORT = QoSProfile(depth=10, reliability=ReliabilityPolicy.BEST_EFFORT)


@pytest.fixture
def context() -> Iterator[rclpy.Context]:
    context = rclpy.Context()
    rclpy.init(context=context, args=["robot_sim_test", "--ros-args", "--params-file", str(CONFIG)])
    yield context
    rclpy.try_shutdown(context=context)


def spin_until(executor: SingleThreadedExecutor, done: Callable[[], bool], timeout_s: float, what: str) -> None:
    deadline = time.monotonic() + timeout_s
    while not done():
        assert time.monotonic() < deadline, f"timed out waiting for {what}"
        executor.spin_once(timeout_sec=0.05)


def agent_interface() -> RobotInterface:
    section = yaml.safe_load(CONFIG.read_text())["/**/agent_node"]["ros__parameters"]
    return RobotInterface.from_json(
        section["state_topics"],
        section["catastrophe_rule"],
        section["reward_rule"],
        section["twist_table"],
    )


def test_sim_drives_collides_stops_and_resets(context: rclpy.Context) -> None:
    from fear_ros.nodes.robot_sim_node import RobotSimNode

    # 20 simulated seconds per wall second, so a collision comes within about a second.
    fast = [Parameter("real_time_factor", value=20.0), Parameter("cmd_timeout_s", value=5.0)]
    sim = RobotSimNode(context=context, parameter_overrides=fast)
    assert sim.options.rate_hz == 10.0 and sim.world_config.scan_noise_std == 0.01  # from the file
    probe = rclpy.create_node("robot_sim_probe", context=context)
    robot = agent_interface()
    received: dict[str, list] = {"scan": [], "odom": [], "bumper": [], "reward": [], "clock": []}

    def keep(topic: str) -> Callable[[object], None]:
        def callback(msg: object) -> None:
            received[topic].append(msg)
            if topic in robot.topics:
                robot.update(topic, msg, 0)

        return callback

    probe.create_subscription(LaserScan, "scan", keep("scan"), qos_profile_sensor_data)
    probe.create_subscription(Odometry, "odom", keep("odom"), BEST_EFFORT)
    probe.create_subscription(Bool, "bumper", keep("bumper"), 10)
    probe.create_subscription(Float32, "reward", keep("reward"), 10)
    probe.create_subscription(Clock, "/clock", keep("clock"), BEST_EFFORT)  # as rclpy's TimeSource subscribes
    cmd_vel = probe.create_publisher(Twist, "cmd_vel", 10)
    forward = robot.actions.to_msg(2)  # the table's straight-ahead action
    driving = probe.create_timer(0.02, lambda: cmd_vel.publish(forward))
    reset = probe.create_client(Empty, "reset")
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(sim)
    executor.add_node(probe)
    try:
        spin_until(executor, lambda: any(msg.data for msg in received["bumper"]), 20.0, "a collision")
        assert sim.collisions == 1 and sim.world.collided
        # The robot drove forward along its heading before the bump.
        poses = [OdometryAdapter(["x", "y", "cos_yaw", "sin_yaw", "vx"]).to_array(m) for m in received["odom"]]
        moving = [p for p in poses if p[4] > 0]
        assert moving, "odom never showed the robot moving"
        first, last = moving[0], moving[-1]
        assert (last[0] - first[0]) * first[2] + (last[1] - first[1]) * first[3] > 0.1
        # Sim time: the clock advances 0.1 s per step and stamps the messages.
        clocks = [m.clock.sec * 10**9 + m.clock.nanosec for m in received["clock"]]
        steps = [b - a for a, b in zip(clocks, clocks[1:], strict=False)]
        assert len(steps) > 10 and min(steps) == 100_000_000 and all(s % 100_000_000 == 0 for s in steps)
        odom_stamp = received["odom"][len(received["odom"]) // 2].header.stamp  # one whose clock has arrived too
        assert odom_stamp.sec * 10**9 + odom_stamp.nanosec in clocks
        scan = received["scan"][-1]
        assert len(scan.ranges) == 360 and scan.header.frame_id == "base_scan"
        assert sum(m.data for m in received["reward"]) != 0.0
        # The agent's interface builds its 30-value state and sees the catastrophe.
        assert robot.state.size == 30 and robot.state.latest(0, 0).shape == (30,)
        assert robot.catastrophe.take()

        # Stopped after the collision, although cmd_vel keeps coming.
        seen = len(received["odom"])
        spin_until(executor, lambda: len(received["odom"]) >= seen + 5, 5.0, "odometry after the collision")
        stopped = [
            (m.pose.pose.position.x, m.pose.pose.position.y, m.twist.twist.linear.x) for m in received["odom"][-4:]
        ]
        assert len(set(stopped)) == 1 and stopped[0][2] == 0.0
        assert received["bumper"][-1].data

        driving.cancel()
        assert reset.wait_for_service(timeout_sec=5.0)
        future = reset.call_async(Empty.Request())
        spin_until(executor, future.done, 5.0, "the reset service")
        assert sim.resets == 1 and not sim.world.collided
        seen = len(received["bumper"])
        spin_until(executor, lambda: len(received["bumper"]) > seen + 2, 5.0, "messages after the reset")
        assert not received["bumper"][-1].data
    finally:
        executor.shutdown()
        probe.destroy_node()
        sim.destroy_node()


def test_sim_runs_as_fast_as_possible_with_real_time_factor_zero(context: rclpy.Context) -> None:
    from fear_ros.nodes.robot_sim_node import RobotSimNode

    sim = RobotSimNode(context=context, parameter_overrides=[Parameter("real_time_factor", value=0.0)])
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(sim)
    try:
        start = time.monotonic()
        spin_until(executor, lambda: sim.steps >= 200, 20.0, "200 steps")
        # 200 steps are 20 simulated seconds; unlimited stepping takes far less wall time.
        assert sim.sim_time_ns == 200 * 100_000_000 and time.monotonic() - start < 10.0
    finally:
        executor.shutdown()
        sim.destroy_node()
