"""msg_adapters.serialized: a state part read from its CDR bytes gives what it gives from rclpy's message.

The shield's state subscriptions are raw (the bytes off the wire, decoded by rosbags), every other
reader of a state part gets rclpy's message: for the same message the two must agree, value for value,
rejection kind for rejection kind. Random messages of every part type, valid and broken, go both ways.
"""

from __future__ import annotations

import array
import math

import numpy as np
import pytest
from geometry_msgs.msg import Twist
from nav_msgs.msg import Odometry
from rclpy.serialization import serialize_message
from sensor_msgs.msg import Image, Imu, JointState, LaserScan
from std_msgs.msg import Float32MultiArray, Header, MultiArrayDimension

from msg_adapters import MessageRejected
from msg_adapters.composite import CompositeState
from msg_adapters.errors import ros_type_name
from msg_adapters.odometry import from_planar_pose
from msg_adapters.serialized import decode, jazzy_typestore
from tests.messages import stamp, through_rclpy

PARTS = [
    {"topic": "scan", "type": "sensor_msgs/msg/LaserScan", "num_beams": 8},
    {"topic": "odom", "type": "nav_msgs/msg/Odometry", "fields": ["x", "cos_yaw", "sin_yaw", "vx", "vyaw"]},
    {"topic": "imu", "type": "sensor_msgs/msg/Imu", "fields": ["roll", "pitch", "vyaw", "ax"]},
    {"topic": "joints", "type": "sensor_msgs/msg/JointState", "names": ["knee", "hip"]},
    {"topic": "camera", "type": "sensor_msgs/msg/Image", "size": [3, 4], "grayscale": True},
    {"topic": "features", "type": "std_msgs/msg/Float32MultiArray", "size": 6},
]
#: Values that break adapters: NaN, infinities, beyond float32, zero.
SPECIAL = (math.nan, math.inf, -math.inf, 1e39, 0.0)


def header(rng: np.random.Generator) -> Header:
    """A header stamped at random, zero one time in four (a stamp_source="header" rejection)."""
    ns = 0 if rng.random() < 0.25 else int(rng.integers(1, 2**40))
    return Header(stamp=stamp(ns), frame_id=str(rng.choice(["", "base_link", "laser"])))


def some(rng: np.random.Generator, n: int, special: float = 0.1) -> list[float]:
    """``n`` floats, each one of SPECIAL with probability ``special``."""
    values = rng.normal(0.0, 2.0, n)
    for i in np.flatnonzero(rng.random(n) < special):
        values[i] = rng.choice(SPECIAL)
    return [float(v) for v in values]


def random_scan(rng: np.random.Generator) -> LaserScan:
    msg = LaserScan(header=header(rng), range_min=0.1, range_max=float(rng.choice([3.5, 3.5, 3.5, -1.0, math.nan])))
    with np.errstate(over="ignore"):  # 1e39 becomes inf in float32, as a driver's overflow would
        msg.ranges = array.array("f", np.abs(some(rng, int(rng.choice([0, 5, 8, 360])), 0.2)).astype(np.float32))
    return msg


def random_odometry(rng: np.random.Generator) -> Odometry:
    msg = Odometry(header=header(rng), child_frame_id="base_link")
    pose, twist = msg.pose.pose, msg.twist.twist
    pose.position.x, pose.position.y = some(rng, 2)
    pose.orientation.z, pose.orientation.w = (0.0, 0.0) if rng.random() < 0.1 else some(rng, 2, 0.05)
    twist.linear.x, twist.angular.z = some(rng, 2)
    return msg


def random_imu(rng: np.random.Generator) -> Imu:
    msg = Imu(header=header(rng))
    msg.orientation.x, msg.orientation.w = some(rng, 2, 0.05)
    msg.angular_velocity.z, msg.linear_acceleration.x = some(rng, 2)
    if rng.random() < 0.1:
        msg.orientation_covariance[0] = -1.0  # REP 145: no orientation
    return msg


def random_joints(rng: np.random.Generator) -> JointState:
    names = list(rng.permutation(["hip", "knee", "ankle"])[: rng.integers(1, 4)])
    msg = JointState(header=header(rng), name=names)
    msg.position = array.array("d", some(rng, len(names)))
    msg.velocity = array.array("d", some(rng, len(names) if rng.random() < 0.8 else 0))
    return msg


def random_image(rng: np.random.Generator) -> Image:
    encoding = str(rng.choice(["mono8", "rgb8", "mono16", "32FC1", "yuv422"]))
    height, width = int(rng.integers(1, 7)), int(rng.integers(1, 7))
    channels, itemsize = {"rgb8": (3, 1), "mono16": (1, 2), "32FC1": (1, 4)}.get(encoding, (1, 1))
    step = width * channels * itemsize + int(rng.random() < 0.1)  # padded rows one time in ten
    msg = Image(header=header(rng), height=height, width=width, encoding=encoding, step=step)
    msg.is_bigendian = int(rng.random() < 0.2)
    msg.data = array.array("B", rng.integers(0, 256, step * height, dtype=np.uint8).tobytes())
    return msg


def random_array(rng: np.random.Generator) -> Float32MultiArray:
    msg = Float32MultiArray()
    values = some(rng, int(rng.choice([6, 6, 5])))
    with np.errstate(over="ignore"):
        msg.data = array.array("f", np.array(values, dtype=np.float32))
    if rng.random() < 0.5:
        msg.layout.dim = [MultiArrayDimension(label="x", size=int(rng.choice([6, 2])), stride=6)]
    return msg


MAKERS = {
    "scan": random_scan,
    "odom": random_odometry,
    "imu": random_imu,
    "joints": random_joints,
    "camera": random_image,
    "features": random_array,
}


def outcome(update, topic: str, msg) -> tuple:
    """What ``update`` makes of ``msg``: ("ok", values, stamp) or ("rejected", kind)."""
    state = CompositeState.from_config(PARTS, stamp_source="header")
    try:
        update(state, topic, msg)
    except MessageRejected as err:
        return ("rejected", err.kind)
    reading = state._readings[topic]
    return ("ok", reading.values.tobytes(), reading.stamp_ns)


@pytest.mark.parametrize("topic", sorted(MAKERS))
def test_a_part_decoded_from_bytes_equals_the_part_from_rclpys_message(topic):
    rng = np.random.default_rng(20261217 + sorted(MAKERS).index(topic))
    outcomes = set()
    for _ in range(300):
        msg = MAKERS[topic](rng)
        typed = outcome(lambda state, t, m: state.update(t, through_rclpy(m), 5), topic, msg)
        raw = outcome(lambda state, t, m: state.update_serialized(t, serialize_message(m), 5), topic, msg)
        assert raw == typed, msg
        outcomes.add(typed[0] if typed[0] == "ok" else typed[1])
    assert "ok" in outcomes and len(outcomes) >= 3, f"the random messages must reach values and rejections: {outcomes}"


def test_bytes_that_do_not_decode_are_layout_rejections_and_leave_the_reading():
    state = CompositeState.from_config(PARTS[:1])
    good = serialize_message(random_scan_of(360))
    assert state.update_serialized("scan", good, 1)
    before = state._readings["scan"]
    for bad in (good[:-9], good[:3], b"\x00\x01\x00\x00" + b"\xff" * 64, b"\x09\x00" + good[2:], b""):
        with pytest.raises(MessageRejected) as caught:
            state.update_serialized("scan", bad, 2)
        assert caught.value.kind == "layout"
    with pytest.raises(MessageRejected) as caught:
        state.update_serialized("scan", random_scan_of(360), 2)  # a message object, not its bytes
    assert caught.value.kind == "type"
    assert state._readings["scan"] is before
    assert not state.update_serialized("not_a_part", good, 3)


def test_decode_gives_the_fields_rclpy_gives_and_number_arrays_as_read_only_views():
    msg = random_scan_of(7)
    decoded = decode(serialize_message(msg), LaserScan)
    assert decoded.range_max == pytest.approx(msg.range_max) and decoded.header.frame_id == "laser"
    assert decoded.ranges.dtype == np.float32 and not decoded.ranges.flags.writeable
    assert np.array_equal(decoded.ranges, np.frombuffer(msg.ranges, np.float32))
    twist = decode(serialize_message(Twist()), Twist)
    assert type(twist).__msgtype__ == "geometry_msgs/msg/Twist"


def random_scan_of(beams: int) -> LaserScan:
    msg = LaserScan(header=Header(frame_id="laser"), range_min=0.1, range_max=3.5)
    msg.ranges = array.array("f", np.linspace(0.2, 3.0, beams, dtype=np.float32))
    return msg


def test_received_bytes_are_read_when_asked_the_newest_per_topic_and_a_bad_one_leaves_the_reading():
    """receive_serialized keeps bytes (the shield's subscriptions), read_received decodes them (its commands)."""
    state = CompositeState.from_config(PARTS[:2])
    older, newer = random_scan_of(360), random_scan_of(24)
    odom = from_planar_pose(0.5, -1.0, 0.3, 0.2, -0.4)
    assert state.receive_serialized("scan", serialize_message(older), 1)
    assert state.receive_serialized("scan", serialize_message(newer), 2)  # replaces the unread one
    assert state.receive_serialized("odom", serialize_message(odom), 3)
    assert state.unread_replaced == 1
    assert state.stale_topics(3, 10) == ["scan", "odom"], "nothing is decoded before it is read"
    assert state.read_received() == []
    typed = CompositeState.from_config(PARTS[:2])
    typed.update("scan", through_rclpy(newer), 2)
    typed.update("odom", through_rclpy(odom), 3)
    assert np.array_equal(state.latest(3, 10), typed.latest(3, 10)) and state.oldest_stamp_ns() == 2

    state.receive_serialized("scan", serialize_message(older)[:-9], 50)
    assert [(topic, err.kind) for topic, err in state.read_received()] == [("scan", "layout")]
    assert state._readings["scan"].stamp_ns == 2, "the last good reading stays, and ages"
    assert state.stale_topics(103, 100) == ["scan"] and state.latest(103, 100) is None
    with pytest.raises(MessageRejected) as caught:
        state.receive_serialized("scan", newer, 60)  # a message object, not bytes: refused on receipt
    assert caught.value.kind == "type"
    assert not state.receive_serialized("not_a_part", serialize_message(newer), 70)

    state.receive_serialized("scan", serialize_message(newer), 80)
    state.clear()  # a reset drops unread bytes too
    assert state.read_received() == [] and state.latest(80, 10**9) is None


def test_prepare_builds_every_parts_decoder_before_the_first_message():
    """The shield prepares at configure: the typestore and generated deserializers are not built in a reply."""
    state = CompositeState.from_config(PARTS)
    names = {ros_type_name(part.msg_type) for part in state.parts.values()}
    jazzy_typestore.cache_clear()  # a fresh typestore: earlier tests' decodes must not count
    assert not names & set(jazzy_typestore().cache)
    state.prepare_serialized()
    assert names <= set(jazzy_typestore().cache)
