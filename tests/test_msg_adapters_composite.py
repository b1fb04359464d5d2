"""msg_adapters.composite: a state from several topics, in configured order, with staleness."""

from __future__ import annotations

import array
import json

import numpy as np
import pytest
from sensor_msgs.msg import Image, JointState
from std_msgs.msg import Bool, Float32, Float32MultiArray

from msg_adapters import MessageRejected
from msg_adapters.arrays import from_array
from msg_adapters.composite import CompositeState, merged_topics, message_type
from msg_adapters.image import from_array as image_from_array
from msg_adapters.odometry import from_planar_pose
from tests.messages import scan

MS = 1_000_000
STATE = [
    {"topic": "scan", "type": "sensor_msgs/msg/LaserScan", "num_beams": 2},
    {"topic": "odom", "type": "nav_msgs/msg/Odometry", "fields": ["vx", "vyaw"]},
]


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


def test_unused_message_types_stay_unsupported() -> None:
    with pytest.raises(ValueError, match="unsupported"):
        message_type("std_msgs/msg/String")
    assert message_type("std_msgs/Float32MultiArray") is Float32MultiArray


def test_merged_topics_refuse_one_topic_read_as_two_types() -> None:
    assert merged_topics([{"a": Bool}, {"a": Bool, "b": Float32}]) == {"a": Bool, "b": Float32}
    with pytest.raises(ValueError, match="'a' is configured as both std_msgs/msg/Bool and std_msgs/msg/Float32"):
        merged_topics([{"a": Bool}, {"a": Float32}])
