"""fear_ros.rules.robot: state, catastrophe, reward and twist table of one robot from the four JSON parameters."""

from __future__ import annotations

import json

import numpy as np
import pytest
from sensor_msgs.msg import LaserScan

from fear_ros.rules.robot import RobotInterface
from msg_adapters.odometry import from_planar_pose
from tests.messages import scan

MS = 1_000_000


STATE = [
    {"topic": "scan", "type": "sensor_msgs/msg/LaserScan", "num_beams": 2},
    {"topic": "odom", "type": "nav_msgs/msg/Odometry", "fields": ["vx", "vyaw"]},
]


def test_robot_interface_feeds_every_consumer_of_a_topic() -> None:
    robot = RobotInterface.from_json(
        state_topics=json.dumps(STATE),
        catastrophe_rule='{"kind": "min_range_below", "topic": "scan", "radius": 0.25}',
        reward_rule='{"kind": "forward_speed", "topic": "odom"}',
        twist_table="[[0.2, 0.0], [0.0, 1.0]]",
    )
    assert robot.topics == {"scan": LaserScan, "odom": type(from_planar_pose(0, 0, 0))}
    assert robot.actions.num_actions == 2
    robot.update("scan", scan([0.2, 1.0]), 0)
    robot.update("odom", from_planar_pose(0, 0, 0, 0.5), 0)
    np.testing.assert_allclose(robot.state.latest(0, 0), [0.05, 0.25, 0.5, 0.0], rtol=1e-6)
    assert robot.catastrophe.take() and robot.reward.take() == pytest.approx(0.5)
    robot.update("scan", scan([0.1, 1.0]), 1)
    robot.clear()
    assert robot.state.latest(1, 10) is None and not robot.catastrophe.take()
    robot.update("scan", scan([0.1, 1.0]), 2)  # disarmed until a scan shows no obstacle within the radius
    assert not robot.catastrophe.take()
    with pytest.raises(ValueError, match="both"):
        RobotInterface.from_json(
            json.dumps(STATE),
            '{"kind": "bool_topic", "topic": "odom"}',
            '{"kind": "float_topic", "topic": "r"}',
            "[[0, 0]]",
        )
    with pytest.raises(ValueError, match="twist table"):
        RobotInterface.from_json(
            json.dumps(STATE), '{"kind": "bool_topic", "topic": "b"}', '{"kind": "float_topic", "topic": "r"}', "[]"
        )
