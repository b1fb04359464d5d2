"""msg_adapters.odometry: named pose/twist fields, yaw from the quaternion, NaN and config errors."""

from __future__ import annotations

import math

import numpy as np
import pytest
from nav_msgs.msg import Odometry
from rclpy.serialization import deserialize_message, serialize_message
from std_msgs.msg import Header

from msg_adapters import MessageRejected
from msg_adapters.odometry import FIELDS, OdometryAdapter, euler_from_quaternion, from_planar_pose


def through_rclpy(msg: Odometry) -> Odometry:
    return deserialize_message(serialize_message(msg), Odometry)


def test_planar_odometry_round_trips_through_named_fields() -> None:
    msg = through_rclpy(from_planar_pose(1.5, -2.0, 2.5, 0.3, -0.7, header=Header(frame_id="odom")))
    assert msg.header.frame_id == "odom" and msg.child_frame_id == "base_link"
    adapter = OdometryAdapter(["x", "y", "yaw", "vx", "vyaw"])
    values = adapter.to_array(msg)
    assert values.dtype == np.float32 and adapter.size == 5
    np.testing.assert_allclose(values, [1.5, -2.0, 2.5, 0.3, -0.7], rtol=1e-6)


def test_order_is_the_configured_one_and_yaw_has_a_jump_free_form() -> None:
    msg = from_planar_pose(0.0, 0.0, math.pi / 2, 1.0, 0.0)
    values = OdometryAdapter(["vx", "sin_yaw", "cos_yaw", "qz", "qw", "z"]).to_array(msg)
    half = math.sqrt(0.5)
    np.testing.assert_allclose(values, [1.0, 1.0, 0.0, half, half, 0.0], atol=1e-6)


def test_euler_angles_match_a_hand_built_rotation() -> None:
    # Roll 0.3 about x, then pitch 0.2 about y, then yaw -1.0 about z (ZYX), as tf2's getRPY returns them.
    r, p, y = 0.3, 0.2, -1.0
    cr, sr, cp, sp, cy, sy = (f(a / 2) for a in (r, p, y) for f in (math.cos, math.sin))
    q = (
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
        cr * cp * cy + sr * sp * sy,
    )
    np.testing.assert_allclose(euler_from_quaternion(*q), (r, p, y), atol=1e-12)
    # Not normalised: same angles.
    np.testing.assert_allclose(euler_from_quaternion(*(2 * c for c in q)), (r, p, y), atol=1e-12)


def test_unknown_repeated_or_no_fields_fail_at_construction() -> None:
    with pytest.raises(ValueError, match=r"unknown Odometry field\(s\) \['speed'\]"):
        OdometryAdapter(["x", "speed"])
    with pytest.raises(ValueError, match="repeat"):
        OdometryAdapter(["x", "x"])
    with pytest.raises(ValueError, match="non-empty"):
        OdometryAdapter([])
    with pytest.raises(ValueError, match="non-empty"):
        OdometryAdapter("x")
    assert len(FIELDS) == len(set(FIELDS))


def test_nan_and_zero_quaternions_are_rejected() -> None:
    msg = from_planar_pose(0.0, 0.0, 0.0)
    msg.twist.twist.linear.x = math.nan
    with pytest.raises(MessageRejected, match=r"\['vx'\]") as caught:
        OdometryAdapter(["x", "vx"]).to_array(msg)
    assert caught.value.kind == "nan"
    OdometryAdapter(["x"]).to_array(msg)  # fields not asked for are not checked
    msg = Odometry()
    msg.pose.pose.orientation.w = 0.0
    with pytest.raises(MessageRejected) as caught:
        OdometryAdapter(["yaw"]).to_array(msg)
    assert caught.value.kind == "range"
    msg.pose.pose.orientation.w = math.inf
    with pytest.raises(MessageRejected) as caught:
        OdometryAdapter(["qw"]).to_array(msg)
    assert caught.value.kind == "nan"
    with pytest.raises(MessageRejected) as caught:
        OdometryAdapter(["x"]).to_array(Header())
    assert caught.value.kind == "type"
    with pytest.raises(MessageRejected) as caught:
        from_planar_pose(math.nan, 0.0, 0.0)
    assert caught.value.kind == "nan"


def test_values_beyond_float32_are_rejected_and_the_largest_float32_is_kept() -> None:
    largest = float(np.finfo(np.float32).max)
    msg = from_planar_pose(0.0, 0.0, 0.0)
    msg.twist.twist.linear.x = largest
    assert OdometryAdapter(["vx"]).to_array(msg)[0] == np.float32(largest)
    msg.twist.twist.angular.z = -1e39
    with pytest.raises(MessageRejected, match=r"\['vyaw'\]") as caught:
        OdometryAdapter(["vx", "vyaw"]).to_array(msg)
    assert caught.value.kind == "range"
