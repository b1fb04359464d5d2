"""wander_node: a scripted controller that drives forward, turns at random and ignores obstacles.

The controller that knows nothing about fear (``fear_ros.robot_sim.wander.WanderPolicy``): it
publishes one ``geometry_msgs/Twist`` on ``cmd_vel`` per tick of ROS time (``use_sim_time``
honoured, so it keeps pace with robot_sim_node's ``/clock`` at any real-time factor). fear_node in
observe mode learns from its crashes; a shield can sit between it and the robot
(``command_topic: cmd_vel_in``).
"""

from __future__ import annotations

from geometry_msgs.msg import Twist

from fear_ros.config.node_options import WanderNodeOptions
from fear_ros.nodes.diagnostics import DiagnosticsPublisher
from fear_ros.nodes.node_main import FearRosNode, run_nodes
from fear_ros.nodes.parameters import declare_config
from fear_ros.qos import ACTION_QOS
from fear_ros.robot_sim.wander import WanderPolicy


class WanderNode(FearRosNode):
    """Publishes the wander policy's command at ``rate_hz``."""

    def __init__(self, **node_kwargs) -> None:
        super().__init__("wander_node", **node_kwargs)
        self.options = declare_config(self, WanderNodeOptions)
        self.policy = WanderPolicy(self.options)
        self.publisher = self.create_publisher(Twist, self.options.command_topic, ACTION_QOS)
        self.commands = 0
        self.turns = 0
        self.create_timer(1.0 / self.options.rate_hz, self._tick)
        self.diagnostics = DiagnosticsPublisher(self, "fear_ros/wander_node")
        self.create_timer(1.0, self._publish_diagnostics)
        turn_rates = self.options.turn_speeds or self.options.turn_speed
        self.get_logger().info(
            f"wandering at {self.options.forward_speed} m/s, turns at {turn_rates} rad/s, "
            f"{self.options.rate_hz} Hz on {self.resolve_topic_name(self.options.command_topic)} "
            f"(seed {self.options.seed})"
        )

    def _tick(self) -> None:
        was_turning = self.policy.turning
        linear, angular = self.policy.step()
        self.turns += self.policy.turning and not was_turning
        msg = Twist()
        msg.linear.x, msg.angular.z = linear, angular
        self.publisher.publish(msg)
        self.commands += 1

    def _publish_diagnostics(self) -> None:
        self.diagnostics.publish({"commands": self.commands, "turns": self.turns})


def main(args: list[str] | None = None) -> int:
    return run_nodes([WanderNode], args)


if __name__ == "__main__":
    raise SystemExit(main())
