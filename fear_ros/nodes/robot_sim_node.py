"""robot_sim_node: a simulated mobile robot with the interface of a real robot stack.

It is not a gymnasium wrapper and does not step in lockstep: it runs :class:`fear_ros.robot_sim.world.World`
at ``rate_hz`` simulated steps per simulated second and publishes, after every step,

* ``/clock`` (rosgraph_msgs/Clock): the simulation time, for nodes with ``use_sim_time``;
* ``scan`` (sensor_msgs/LaserScan, sensor-data QoS: best effort, as robot drivers publish it);
* ``odom`` (nav_msgs/Odometry: planar pose in ``odom``, body twist in ``base_link``);
* ``bumper`` (std_msgs/Bool): true from the colliding step until a reset;
* ``reward`` (std_msgs/Float32): the task reward of the step (progress around the room).

It consumes ``cmd_vel`` (geometry_msgs/Twist: ``linear.x``, ``angular.z``); the latest command is
held and replaced by zero after ``cmd_timeout_s`` of simulated time, as robot bases do. After a
collision the robot stays stopped until the ``reset`` service (std_srvs/Empty, as Gazebo's
``reset_world``) puts it at a new random collision-free pose, or ``auto_reset_after_s`` passes.

The step timer runs on the steady wall clock, never on ``/clock`` (which this node itself
publishes), with period ``1 / (rate_hz * real_time_factor)``; ``real_time_factor`` 0 steps as fast
as the executor allows.
"""

from __future__ import annotations

from builtin_interfaces.msg import Time
from geometry_msgs.msg import Twist
from nav_msgs.msg import Odometry
from rclpy.clock import Clock, ClockType
from rclpy.qos import QoSProfile, qos_profile_sensor_data
from rosgraph_msgs.msg import Clock as ClockMsg
from sensor_msgs.msg import LaserScan
from std_msgs.msg import Bool, Float32, Header
from std_srvs.srv import Empty

from fear_ros.config import RobotSimNodeOptions, WorldConfig
from fear_ros.nodes.diagnostics import DiagnosticsPublisher, RejectionCounter
from fear_ros.nodes.node_main import FearRosNode, run_nodes
from fear_ros.nodes.parameters import declare_config
from fear_ros.robot_sim.command import CommandHold
from fear_ros.robot_sim.world import World
from msg_adapters import MessageRejected, laser, odometry, twist
from msg_adapters.scalars import flag_to_msg, reward_to_msg

SCAN, ODOM, BUMPER, REWARD, CMD_VEL, RESET, CLOCK = "scan", "odom", "bumper", "reward", "cmd_vel", "reset", "/clock"

#: odom, bumper and reward: reliable, as robot stacks publish state (a best-effort subscriber matches too).
STATE_QOS = QoSProfile(depth=10)


class RobotSimNode(FearRosNode):
    """Steps the 2-D world on a timer and speaks the topics of a mobile robot."""

    def __init__(self, **node_kwargs) -> None:
        super().__init__("robot_sim_node", **node_kwargs)
        self.options = declare_config(self, RobotSimNodeOptions)
        self.world_config = declare_config(self, WorldConfig)
        if self.get_parameter("use_sim_time").value:
            self.get_logger().warning("use_sim_time is ignored: robot_sim_node is the source of /clock")
        self.world = World(self.world_config, seed=self.options.seed)
        self.step_ns = round(1e9 / self.options.rate_hz)
        self.sim_time_ns = 0
        self.command = CommandHold(round(self.options.cmd_timeout_s * 1e9))
        self.collision_time_ns: int | None = None
        self.steps = self.collisions = self.resets = 0

        self.clock_publisher = self.create_publisher(ClockMsg, CLOCK, STATE_QOS) if self.options.publish_clock else None
        self.scan_publisher = self.create_publisher(LaserScan, SCAN, qos_profile_sensor_data)
        self.odom_publisher = self.create_publisher(Odometry, ODOM, STATE_QOS)
        self.bumper_publisher = self.create_publisher(Bool, BUMPER, STATE_QOS)
        self.reward_publisher = self.create_publisher(Float32, REWARD, STATE_QOS)
        # Best effort matches both reliable and best-effort cmd_vel publishers; only the latest counts.
        self.create_subscription(Twist, CMD_VEL, self._on_cmd_vel, qos_profile_sensor_data)
        self.create_service(Empty, RESET, self._on_reset)
        self.rejections = RejectionCounter(self)
        self.diagnostics = DiagnosticsPublisher(self, "fear_ros/robot_sim_node")

        factor = self.options.real_time_factor
        period = 0.0 if factor == 0 else 1.0 / (self.options.rate_hz * factor)
        steady = Clock(clock_type=ClockType.STEADY_TIME)
        self.create_timer(period, self._step, clock=steady)
        self.create_timer(1.0, self._publish_diagnostics, clock=steady)
        self._publish_state(0.0)
        pose = self.world.pose
        self.get_logger().info(
            f"robot at ({pose.x:.2f}, {pose.y:.2f}, yaw {pose.yaw:.2f}); {self.options.rate_hz} Hz sim time, "
            f"real-time factor {factor or 'unlimited'}"
        )

    def _on_cmd_vel(self, msg: Twist) -> None:
        try:
            linear, angular = twist.from_msg(msg)
        except MessageRejected as err:
            self.rejections.reject(CMD_VEL, err.kind, str(err))
            return
        self.command.set(linear, angular, self.sim_time_ns)

    def _on_reset(self, request: Empty.Request, response: Empty.Response) -> Empty.Response:
        self._reset()
        return response

    def _reset(self) -> None:
        self.world.reset()
        self.command.clear()
        self.collision_time_ns = None
        self.resets += 1
        self._publish_state(0.0)  # the new episode's first state, before the caller hears back

    def _step(self) -> None:
        linear, angular = self.command.get(self.sim_time_ns)
        was_collided = self.world.collided
        reward = self.world.step(linear, angular, self.step_ns * 1e-9)
        self.sim_time_ns += self.step_ns
        self.steps += 1
        if self.world.collided and not was_collided:
            self.collisions += 1
            self.collision_time_ns = self.sim_time_ns
        self._publish_state(reward)
        auto_reset_ns = self.options.auto_reset_after_s * 1e9
        if self.collision_time_ns is not None and auto_reset_ns > 0:
            if self.sim_time_ns - self.collision_time_ns >= auto_reset_ns:
                self._reset()

    def _publish_state(self, reward: float) -> None:
        stamp = Time(sec=self.sim_time_ns // 1_000_000_000, nanosec=self.sim_time_ns % 1_000_000_000)
        if self.clock_publisher is not None:
            self.clock_publisher.publish(ClockMsg(clock=stamp))
        world, pose = self.world, self.world.pose
        self.scan_publisher.publish(
            laser.from_ranges(
                world.scan(),
                angle_min=world.angle_min,
                angle_increment=world.angle_increment,
                range_min=world.config.range_min,
                range_max=world.config.range_max,
                header=Header(stamp=stamp, frame_id=self.options.scan_frame_id),
                scan_time=self.step_ns * 1e-9,
            )
        )
        self.odom_publisher.publish(
            odometry.from_planar_pose(
                pose.x,
                pose.y,
                pose.yaw,
                world.linear,
                world.angular,
                header=Header(stamp=stamp, frame_id=self.options.odom_frame_id),
                child_frame_id=self.options.base_frame_id,
            )
        )
        self.bumper_publisher.publish(flag_to_msg(world.collided))
        self.reward_publisher.publish(reward_to_msg(reward))

    def _publish_diagnostics(self) -> None:
        pose = self.world.pose
        self.diagnostics.publish(
            {
                "sim_time_s": f"{self.sim_time_ns * 1e-9:.3f}",
                "steps": self.steps,
                "collisions": self.collisions,
                "resets": self.resets,
                "collided": self.world.collided,
                "pose": f"{pose.x:.3f} {pose.y:.3f} {pose.yaw:.3f}",
                "rejected": self.rejections.total,
                **self.rejections.as_values(),
            }
        )


def main(args: list[str] | None = None) -> int:
    return run_nodes([RobotSimNode], args)


if __name__ == "__main__":
    raise SystemExit(main())
