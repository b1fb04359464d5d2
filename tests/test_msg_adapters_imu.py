"""msg_adapters.imu: orientation, angular velocity, acceleration by name; REP 145 "no estimate" rejected."""

from __future__ import annotations

import math

import numpy as np
import pytest
from rclpy.serialization import deserialize_message, serialize_message
from sensor_msgs.msg import Imu

from msg_adapters import MessageRejected
from msg_adapters.imu import ImuAdapter


def imu(yaw: float = 0.0, orientation_provided: bool = True) -> Imu:
    msg = Imu()
    msg.orientation.z, msg.orientation.w = math.sin(yaw / 2), math.cos(yaw / 2)
    msg.angular_velocity.z = 0.5
    msg.linear_acceleration.x, msg.linear_acceleration.z = 0.2, 9.81
    if not orientation_provided:
        msg.orientation_covariance[0] = -1.0
    return deserialize_message(serialize_message(msg), Imu)


def test_named_fields_in_configured_order() -> None:
    adapter = ImuAdapter(["yaw", "vyaw", "ax", "az", "roll"])
    values = adapter.to_array(imu(yaw=-2.0))
    assert values.dtype == np.float32 and adapter.size == 5
    np.testing.assert_allclose(values, [-2.0, 0.5, 0.2, 9.81, 0.0], atol=1e-6)
    np.testing.assert_allclose(ImuAdapter(["qz", "qw"]).to_array(imu(yaw=math.pi)), [1.0, 0.0], atol=1e-6)


def test_missing_orientation_is_rejected_only_when_asked_for() -> None:
    msg = imu(orientation_provided=False)
    with pytest.raises(MessageRejected, match="no orientation") as caught:
        ImuAdapter(["yaw", "vyaw"]).to_array(msg)
    assert caught.value.kind == "layout"
    np.testing.assert_allclose(ImuAdapter(["vyaw", "az"]).to_array(msg), [0.5, 9.81], rtol=1e-6)
    msg.angular_velocity_covariance[0] = -1.0
    with pytest.raises(MessageRejected, match="no angular_velocity"):
        ImuAdapter(["vyaw"]).to_array(msg)


def test_nan_and_unknown_fields() -> None:
    msg = imu()
    msg.linear_acceleration.y = math.nan
    with pytest.raises(MessageRejected, match=r"\['ay'\]") as caught:
        ImuAdapter(["ax", "ay"]).to_array(msg)
    assert caught.value.kind == "nan"
    with pytest.raises(ValueError, match=r"unknown Imu field\(s\) \['x'\]"):
        ImuAdapter(["x"])  # a position is not something an IMU measures
