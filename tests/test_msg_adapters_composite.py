"""msg_adapters.composite: a state from several topics with staleness, latched catastrophes, tick rewards."""

from __future__ import annotations

import array
import json
import math

import numpy as np
import pytest
from builtin_interfaces.msg import Time
from sensor_msgs.msg import Image, JointState, LaserScan
from std_msgs.msg import Bool, Float32, Float32MultiArray, Header

from msg_adapters import MessageRejected
from msg_adapters.arrays import from_array
from msg_adapters.composite import (
    CatastropheRule,
    CompositeState,
    RobotInterface,
    message_type,
    reward_rule_from_config,
)
from msg_adapters.image import from_array as image_from_array
from msg_adapters.odometry import from_planar_pose

MS = 1_000_000
STATE = [
    {"topic": "scan", "type": "sensor_msgs/msg/LaserScan", "num_beams": 2},
    {"topic": "odom", "type": "nav_msgs/msg/Odometry", "fields": ["vx", "vyaw"]},
]


def scan(ranges: list[float], stamp_ns: int = 0) -> LaserScan:
    msg = LaserScan(range_min=0.1, range_max=4.0, header=Header(stamp=stamp(stamp_ns)))
    msg.ranges = array.array("f", ranges)
    return msg


def stamp(ns: int) -> Time:
    return Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)


def test_state_concatenates_parts_in_configured_order() -> None:
    state = CompositeState.from_config(json.dumps(STATE))
    assert state.size == 4 and list(state.topics) == ["scan", "odom"]
    assert state.update("scan", scan([4.0, 2.0, 1.0, 3.0]), 10 * MS)
    assert state.latest(10 * MS, 100 * MS) is None  # odom still missing
    assert state.stale_topics(10 * MS, 100 * MS) == ["odom"]
    state.update("odom", from_planar_pose(0, 0, 0, 0.2, -0.5), 20 * MS)
    values = state.latest(30 * MS, 100 * MS)
    assert values.dtype == np.float32
    np.testing.assert_allclose(values, [0.5, 0.25, 0.2, -0.5], rtol=1e-6)
    assert state.oldest_stamp_ns() == 10 * MS
    assert not state.update("bumper", Bool(data=True), 0)  # not a part: ignored


def test_a_part_older_than_the_limit_makes_the_state_unavailable() -> None:
    state = CompositeState.from_config(STATE)
    state.update("scan", scan([1.0, 1.0]), 0)
    state.update("odom", from_planar_pose(0, 0, 0), 50 * MS)
    assert state.latest(100 * MS, 100 * MS) is not None  # exactly at the limit is still fresh
    assert state.latest(100 * MS + 1, 100 * MS) is None
    assert state.stale_topics(100 * MS + 1, 100 * MS) == ["scan"]
    state.update("scan", scan([1.0, 1.0]), 101 * MS)
    assert state.latest(101 * MS, 100 * MS) is not None
    state.clear()
    assert state.latest(101 * MS, 100 * MS) is None


def test_a_rejected_message_keeps_the_older_reading_which_then_ages() -> None:
    state = CompositeState.from_config(STATE[:1])
    state.update("scan", scan([1.0, 1.0]), 0)
    with pytest.raises(MessageRejected) as caught:
        state.update("scan", scan([]), 90 * MS)
    assert caught.value.kind == "size"
    assert state.latest(90 * MS, 100 * MS) is not None and state.latest(101 * MS, 100 * MS) is None
    with pytest.raises(MessageRejected) as caught:
        state.update("scan", Bool(), 0)
    assert caught.value.kind == "type"


def test_header_stamps_when_asked_for() -> None:
    state = CompositeState.from_config(STATE[:1], stamp_source="header")
    state.update("scan", scan([1.0, 1.0], stamp_ns=5 * MS), 500 * MS)  # arrived late: its age counts from 5 ms
    assert state.latest(104 * MS, 100 * MS) is not None and state.latest(106 * MS, 100 * MS) is None
    with pytest.raises(MessageRejected, match="zero header stamp") as caught:
        state.update("scan", scan([1.0, 1.0], stamp_ns=0), 500 * MS)
    assert caught.value.kind == "range"
    # Headerless types use the receive time.
    arrays = CompositeState.from_config([{"topic": "v", "type": "std_msgs/Float32MultiArray", "size": 3}], "header")
    arrays.update("v", from_array(np.array([1.0, 2.0, 3.0])), 7 * MS)
    assert arrays.oldest_stamp_ns() == 7 * MS


def test_every_part_type_from_config() -> None:
    state = CompositeState.from_config(
        [
            {"topic": "joints", "type": "sensor_msgs/msg/JointState", "names": ["b", "a"], "fields": ["position"]},
            {"topic": "imu", "type": "sensor_msgs/msg/Imu", "fields": ["vyaw"]},
            {"topic": "camera", "type": "sensor_msgs/msg/Image", "size": [2, 2], "grayscale": True},
            {"topic": "features", "type": "std_msgs/msg/Float32MultiArray", "size": 2},
        ]
    )
    assert state.size == 2 + 1 + 4 + 2
    joints = JointState(name=["a", "b"])
    joints.position = array.array("d", [1.0, 2.0])
    state.update("joints", joints, 0)
    imu = message_type("sensor_msgs/msg/Imu")()
    imu.angular_velocity.z = 0.5
    state.update("imu", imu, 0)
    rgb = np.zeros((3, 4, 4), dtype=np.uint8)
    rgb[1] = 255  # pure green: grey 150 of 255 (BT.601 weight 0.587)
    state.update("camera", image_from_array(rgb, encoding="rgb8"), 0)
    state.update("features", from_array(np.array([[7.0], [8.0]])), 0)
    values = state.latest(0, 0)
    np.testing.assert_allclose(values, [2.0, 1.0, 0.5, *[150 / 255] * 4, 7.0, 8.0], rtol=1e-6)
    with pytest.raises(MessageRejected) as caught:
        state.update("features", from_array(np.zeros(3)), 0)
    assert caught.value.kind == "size"
    assert isinstance(Image(), message_type("sensor_msgs/Image"))


@pytest.mark.parametrize(
    ("config", "match"),
    [
        ([], "at least one part"),
        ([{"topic": "scan", "type": "sensor_msgs/msg/LaserScan"}], r"missing key\(s\) \['num_beams'\]"),
        ([{"topic": "scan", "type": "sensor_msgs/msg/LaserScan", "num_beam": 2}], r"unknown key\(s\) \['num_beam'\]"),
        ([{"topic": "scan", "type": "sensor_msgs/msg/PointCloud2", "num_beams": 2}], "unsupported message type"),
        ([{"topic": "b", "type": "std_msgs/msg/Bool"}], "cannot be a state part"),
        ([{"type": "nav_msgs/msg/Odometry", "fields": ["x"]}], "non-empty 'topic'"),
        ([{"topic": "odom", "type": "nav_msgs/msg/Odometry", "fields": ["speed"]}], "unknown Odometry field"),
        (STATE + STATE[:1], "repeat a topic"),
        ("[{", "not valid JSON"),
        ({"topic": "scan"}, "must be a list"),
    ],
)
def test_configuration_mistakes_fail_at_construction(config: object, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        CompositeState.from_config(config)


def test_catastrophes_are_latched_between_ticks() -> None:
    rule = CatastropheRule.from_config(
        [{"kind": "bool_topic", "topic": "bumper"}, {"kind": "min_range_below", "topic": "scan", "radius": 0.25}]
    )
    assert rule.topics == {"bumper": Bool, "scan": LaserScan}
    assert not rule.update("bumper", Bool(data=False), 1)
    assert rule.update("bumper", Bool(data=True), 2)
    rule.update("bumper", Bool(data=False), 3)  # the bump is over before the agent ticks
    assert rule.latched_stamp_ns == 2 and "bumper" in rule.latched_reason
    assert rule.take() and not rule.take()
    assert not rule.update("scan", scan([1.0, 0.3, math.inf]), 4)
    assert rule.update("scan", scan([1.0, 0.2, math.nan]), 5)
    assert rule.take()
    assert rule.update("bumper", Bool(data=True), 6)  # take() does not disarm: a bump right after a tick counts


def test_after_a_reset_messages_still_in_flight_cannot_end_the_new_episode() -> None:
    rule = CatastropheRule.from_config([{"kind": "bool_topic", "topic": "bumper"}])
    rule.update("bumper", Bool(data=True), 1)
    rule.clear()  # the reset service answered
    assert not rule.take()
    assert not rule.update("bumper", Bool(data=True), 2)  # published before the reset, delivered after it
    assert not rule.take()
    assert not rule.update("bumper", Bool(data=False), 3)  # the new episode's first bumper message re-arms
    assert rule.update("bumper", Bool(data=True), 4) and rule.take()
    with pytest.raises(MessageRejected) as caught:
        rule.update("bumper", Float32(), 6)
    assert caught.value.kind == "type"


@pytest.mark.parametrize(
    ("config", "match"),
    [
        ({"kind": "min_range_below", "topic": "scan"}, r"missing key\(s\) \['radius'\]"),
        ({"kind": "min_range_below", "topic": "scan", "radius": -1}, "positive"),
        ({"kind": "bool_topic", "topic": "bumper", "radius": 1}, "unknown key"),
        ({"kind": "sonar", "topic": "bumper"}, "unknown catastrophe kind"),
        ([{"kind": "bool_topic", "topic": "x"}, {"kind": "min_range_below", "topic": "x", "radius": 1}], "both"),
        ([], "at least one"),
    ],
)
def test_bad_catastrophe_rules(config: object, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        CatastropheRule.from_config(config)


def test_float_topic_reward_sums_the_steps_since_the_last_tick() -> None:
    reward = reward_rule_from_config('{"kind": "float_topic", "topic": "reward"}')
    for value in (0.5, 0.25, -0.125):
        assert reward.update("reward", Float32(data=value), 0)
    assert reward.take() == pytest.approx(0.625) and reward.take() == 0.0
    with pytest.raises(MessageRejected) as caught:
        reward.update("reward", Float32(data=math.nan), 0)
    assert caught.value.kind == "nan"


def test_forward_speed_reward_is_the_scaled_mean_speed() -> None:
    reward = reward_rule_from_config({"kind": "forward_speed", "topic": "odom", "scale": 2.0})
    assert reward.take() == 0.0
    reward.update("odom", from_planar_pose(0, 0, 0, 0.1), 0)
    reward.update("odom", from_planar_pose(0, 0, 0, 0.3), 0)
    assert reward.take() == pytest.approx(0.4)


def test_angular_progress_reward_counts_counter_clockwise_laps() -> None:
    reward = reward_rule_from_config(
        {"kind": "angular_progress", "topic": "odom", "center": [1.0, 0.0], "reward_per_lap": 4.0}
    )
    # A quarter lap counter-clockwise around (1, 0), passing through the ±π seam on the way.
    for angle in np.linspace(math.pi * 3 / 4, math.pi * 5 / 4, 5):
        reward.update("odom", from_planar_pose(1 + math.cos(angle), math.sin(angle), 0.0), 0)
    assert reward.take() == pytest.approx(1.0)
    reward.update("odom", from_planar_pose(1.0, -1.0, 0.0), 0)  # from 5π/4 back to -π/2 (3π/2): +π/4
    reward.update("odom", from_planar_pose(2.0, 0.0, 0.0), 0)  # to 0: +π/2, so 3/8 lap in all
    assert reward.take() == pytest.approx(1.5)
    reward.clear()
    reward.update("odom", from_planar_pose(1.0, 1.0, 0.0), 0)  # first message after a clear: nothing swept
    assert reward.take() == 0.0


@pytest.mark.parametrize(
    "config",
    [
        {"kind": "speed", "topic": "odom"},
        {"kind": "forward_speed", "topic": "odom", "scale": "fast"},
        {"kind": "angular_progress", "topic": "odom", "center": [0]},
        {"kind": "float_topic"},
        [{"kind": "float_topic", "topic": "reward"}],
    ],
)
def test_bad_reward_rules(config: object) -> None:
    with pytest.raises(ValueError):
        reward_rule_from_config(config)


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


def test_unused_message_types_stay_unsupported() -> None:
    with pytest.raises(ValueError, match="unsupported"):
        message_type("std_msgs/msg/String")
    assert message_type("std_msgs/Float32MultiArray") is Float32MultiArray
