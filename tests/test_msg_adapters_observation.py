"""msg_adapters.observation: the message type follows the observation space; dtype and shape come back."""

from __future__ import annotations

import array

import numpy as np
import pytest
from sensor_msgs.msg import Image
from std_msgs.msg import Float32MultiArray

from msg_adapters.image import from_array as image_from_array
from msg_adapters.observation import msg_to_observation, observation_message_type, observation_to_msg
from tests.messages import rejected_kind, through_rclpy


@pytest.mark.parametrize(
    ("shape", "dtype", "expected"),
    [
        ((4, 84, 84), np.uint8, Image),
        ((84, 84), "uint8", Image),
        ((4, 84, 84), np.float32, Float32MultiArray),
        ((4,), np.float32, Float32MultiArray),
        ((4,), np.uint8, Float32MultiArray),
        ((2, 2, 2, 2), np.uint8, Float32MultiArray),
        ((3,), np.float64, Float32MultiArray),
    ],
)
def test_message_type_follows_shape_and_dtype(shape: tuple[int, ...], dtype, expected: type) -> None:
    assert observation_message_type(shape, dtype) is expected


def test_atari_stack_round_trips_as_a_read_only_view() -> None:
    stack = np.random.default_rng(0).integers(0, 256, size=(4, 84, 84), dtype=np.uint8)
    msg = through_rclpy(observation_to_msg(stack))
    assert isinstance(msg, Image)
    result = msg_to_observation(msg, (4, 84, 84), np.uint8)
    assert result.dtype == np.uint8
    np.testing.assert_array_equal(result, stack)
    assert np.shares_memory(result, np.frombuffer(msg.data, dtype=np.uint8))
    with pytest.raises(ValueError):
        result[0, 0, 0] = 1


def test_vector_observation_round_trips_without_a_copy() -> None:
    observation = np.array([0.1, -0.2, 0.03, 4.0], dtype=np.float32)
    msg = through_rclpy(observation_to_msg(observation))
    assert isinstance(msg, Float32MultiArray)
    result = msg_to_observation(msg, (4,), "float32")
    np.testing.assert_array_equal(result, observation)
    assert not result.flags.writeable
    assert np.shares_memory(result, np.frombuffer(msg.data, dtype=np.float32))


def test_converted_dtypes_come_back_as_fresh_writable_arrays() -> None:
    doubles = np.array([0.5, -1.25, 3.0])
    result = msg_to_observation(observation_to_msg(doubles), (3,), np.float64)
    assert result.dtype == np.float64 and result.flags.writeable
    np.testing.assert_array_equal(result, doubles)
    grid = np.array([[3, 0], [7, 2]], dtype=np.int64)
    np.testing.assert_array_equal(msg_to_observation(observation_to_msg(grid), (2, 2), np.int64), grid)
    small = np.array([0, 255, 7], dtype=np.uint8)
    assert msg_to_observation(observation_to_msg(small), (3,), np.uint8).tolist() == [0, 255, 7]
    flags = np.array([True, False])
    assert msg_to_observation(observation_to_msg(flags), (2,), bool).tolist() == [True, False]


def test_grey_frame_and_single_channel_stack() -> None:
    frame = np.arange(6, dtype=np.uint8).reshape(2, 3)
    np.testing.assert_array_equal(msg_to_observation(observation_to_msg(frame), (2, 3), np.uint8), frame)
    stack = frame[np.newaxis]
    np.testing.assert_array_equal(msg_to_observation(observation_to_msg(stack), (1, 2, 3), np.uint8), stack)


def test_message_of_the_wrong_family_is_refused() -> None:
    image_msg = observation_to_msg(np.zeros((4, 8, 8), np.uint8))
    vector_msg = observation_to_msg(np.zeros(4, np.float32))
    assert rejected_kind(msg_to_observation, image_msg, (4,), np.float32) == "type"
    assert rejected_kind(msg_to_observation, vector_msg, (4, 8, 8), np.uint8) == "type"


def test_wrong_shapes_are_refused() -> None:
    assert rejected_kind(msg_to_observation, observation_to_msg(np.zeros(4, np.float32)), (5,), np.float32) == "size"
    image_msg = observation_to_msg(np.zeros((4, 8, 8), np.uint8))
    assert rejected_kind(msg_to_observation, image_msg, (4, 8, 9), np.uint8) == "size"


def test_non_uint8_image_is_refused_for_a_uint8_observation() -> None:
    depth = image_from_array(np.zeros((8, 8), np.uint16))
    assert rejected_kind(msg_to_observation, depth, (8, 8), np.uint8) == "encoding"


def test_non_finite_observations_are_refused_both_ways() -> None:
    assert rejected_kind(observation_to_msg, np.array([0.0, np.nan])) == "nan"
    msg = Float32MultiArray()
    msg.data = array.array("f", [0.0, float("inf")])
    assert rejected_kind(msg_to_observation, msg, (2,), np.float32) == "nan"


def test_values_that_do_not_fit_the_expected_dtype_are_refused() -> None:
    assert rejected_kind(observation_to_msg, np.array([2**25], dtype=np.int64)) == "range"
    halves = observation_to_msg(np.array([1.5, 2.0], dtype=np.float32))
    assert rejected_kind(msg_to_observation, halves, (2,), np.int64) == "dtype"
    big = observation_to_msg(np.array([300.0], dtype=np.float32))
    assert rejected_kind(msg_to_observation, big, (1,), np.uint8) == "range"
    twos = observation_to_msg(np.array([2.0], dtype=np.float32))
    assert rejected_kind(msg_to_observation, twos, (1,), bool) == "dtype"
    assert rejected_kind(observation_to_msg, np.array(["a"])) == "dtype"
    assert rejected_kind(observation_message_type, (4,), "not a dtype") == "dtype"
