"""msg_adapters.joint_state: joints by name in any order, missing joints and ragged arrays rejected."""

from __future__ import annotations

import array
import math

import numpy as np
import pytest
from rclpy.serialization import deserialize_message, serialize_message
from sensor_msgs.msg import JointState

from msg_adapters import MessageRejected
from msg_adapters.joint_state import JointStateAdapter


def joints(names: list[str], position: list[float], velocity: list[float] = (), effort: list[float] = ()) -> JointState:
    msg = JointState(name=names)
    msg.position = array.array("d", position)
    msg.velocity = array.array("d", velocity)
    msg.effort = array.array("d", effort)
    return deserialize_message(serialize_message(msg), JointState)


def rejection(adapter: JointStateAdapter, msg: JointState) -> MessageRejected:
    with pytest.raises(MessageRejected) as caught:
        adapter.to_array(msg)
    return caught.value


def test_joints_are_picked_by_name_field_by_field() -> None:
    adapter = JointStateAdapter(["left", "right"])
    msg = joints(["right", "caster", "left"], [1.0, 9.0, 2.0], [-1.0, 9.0, -2.0])
    values = adapter.to_array(msg)
    assert values.dtype == np.float32 and adapter.size == 4
    np.testing.assert_array_equal(values, [2.0, 1.0, -2.0, -1.0])
    # Another order in the next message (the cached index must not be reused).
    np.testing.assert_array_equal(adapter.to_array(joints(["left", "right"], [5.0, 6.0], [7.0, 8.0])), [5, 6, 7, 8])


def test_from_array_is_the_inverse() -> None:
    adapter = JointStateAdapter(["a", "b", "c"], fields=["effort"])
    msg = deserialize_message(serialize_message(adapter.from_array([0.5, -1.5, 2.0])), JointState)
    assert list(msg.name) == ["a", "b", "c"] and len(msg.position) == 0
    np.testing.assert_array_equal(adapter.to_array(msg), [0.5, -1.5, 2.0])
    with pytest.raises(MessageRejected) as caught:
        adapter.from_array([1.0, 2.0])
    assert caught.value.kind == "size"


def test_missing_joints_are_named() -> None:
    error = rejection(JointStateAdapter(["left", "right", "arm"]), joints(["left"], [1.0], [0.0]))
    assert error.kind == "layout" and "['right', 'arm']" in str(error)
    error = rejection(JointStateAdapter(["left"]), joints(["left", "left"], [1.0, 2.0], [0.0, 0.0]))
    assert error.kind == "layout" and "more than once" in str(error)


def test_mismatched_or_missing_arrays_are_rejected() -> None:
    adapter = JointStateAdapter(["left", "right"])
    assert rejection(adapter, joints(["left", "right"], [1.0], [0.0, 0.0])).kind == "size"
    error = rejection(adapter, joints(["left", "right"], [1.0, 2.0]))  # no velocity published
    assert error.kind == "size" and "velocity is empty" in str(error)
    # Position only: an empty velocity array is fine when velocity is not asked for.
    np.testing.assert_array_equal(
        JointStateAdapter(["right"], ["position"]).to_array(joints(["left", "right"], [1, 2])), [2]
    )


def test_non_finite_values_and_bad_configuration() -> None:
    assert rejection(JointStateAdapter(["a"]), joints(["a"], [math.nan], [0.0])).kind == "nan"
    with pytest.raises(ValueError, match="repeat"):
        JointStateAdapter(["a", "a"])
    with pytest.raises(ValueError, match="non-empty"):
        JointStateAdapter([])
    with pytest.raises(ValueError, match=r"unknown JointState field\(s\) \['torque'\]"):
        JointStateAdapter(["a"], ["torque"])
