"""msg_adapters.image on real sensor_msgs/Image messages: layouts, encodings, byte order, sizes."""

from __future__ import annotations

import array
import sys

import numpy as np
import pytest
from sensor_msgs.msg import Image
from std_msgs.msg import Float32MultiArray, Header

from msg_adapters.image import from_array, to_array
from tests.messages import (
    assert_data_kept_by_checked_setter,
    assert_read_only_view_unless_copied,
    rejected_kind,
    through_rclpy,
)


def frame_stack() -> np.ndarray:
    return np.random.default_rng(0).integers(0, 256, size=(4, 84, 84), dtype=np.uint8)


def image(encoding: str, height: int, width: int, step: int, data: bytes, is_bigendian: int = 0) -> Image:
    msg = Image(height=height, width=width, encoding=encoding, step=step, is_bigendian=is_bigendian)
    msg.data = array.array("B", data)
    return msg


def test_atari_stack_is_8uc4_interleaved_and_round_trips() -> None:
    stack = frame_stack()
    msg = from_array(stack)
    assert (msg.encoding, msg.height, msg.width, msg.step, len(msg.data)) == ("8UC4", 84, 84, 336, 4 * 84 * 84)
    # Row-major, channel-interleaved: byte (row, col, channel) sits at row * step + col * 4 + channel.
    assert msg.data[5 * 336 + 7 * 4 + 2] == stack[2, 5, 7]
    result = to_array(msg)
    assert result.shape == (4, 84, 84)
    assert result.dtype == np.uint8
    np.testing.assert_array_equal(result, stack)


def test_data_is_array_array_that_the_checked_setter_keeps() -> None:
    msg = from_array(frame_stack())
    assert type(msg) is Image
    assert_data_kept_by_checked_setter(msg, "B")


def test_result_is_a_read_only_view_unless_copied() -> None:
    assert_read_only_view_unless_copied(from_array(frame_stack()), to_array, np.uint8)


def test_survives_rclpy_serialization_with_header() -> None:
    stack = frame_stack()
    header = Header(frame_id="camera")
    header.stamp.sec = 12
    received = through_rclpy(from_array(stack, header=header))
    assert (received.header.frame_id, received.header.stamp.sec) == ("camera", 12)
    np.testing.assert_array_equal(to_array(received), stack)


def test_grey_frame_is_mono8_and_channel_axis_returns_on_request() -> None:
    frame = np.arange(12, dtype=np.uint8).reshape(3, 4)
    msg = from_array(frame)
    assert (msg.encoding, msg.step) == ("mono8", 4)
    np.testing.assert_array_equal(to_array(msg), frame)
    single = from_array(frame[np.newaxis])
    assert single.encoding == "mono8"
    assert to_array(single).shape == (3, 4)
    assert to_array(single, expected_shape=(1, 3, 4)).shape == (1, 3, 4)
    assert to_array(single, channels_first=False, expected_shape=(3, 4, 1)).shape == (3, 4, 1)


def test_channels_last_arrays_and_named_encodings() -> None:
    rgb = np.arange(2 * 3 * 3, dtype=np.uint8).reshape(2, 3, 3)
    msg = from_array(rgb, channels_first=False, encoding="rgb8")
    assert msg.encoding == "rgb8"
    assert bytes(msg.data) == rgb.tobytes()
    np.testing.assert_array_equal(to_array(msg, channels_first=False), rgb)
    np.testing.assert_array_equal(to_array(msg), rgb.transpose(2, 0, 1))
    assert from_array(rgb, channels_first=False).encoding == "8UC3"


def test_bgr8_camera_image_keeps_its_channel_order() -> None:
    msg = image("bgr8", 1, 2, 6, bytes([10, 20, 30, 40, 50, 60]))
    np.testing.assert_array_equal(to_array(msg, channels_first=False), [[[10, 20, 30], [40, 50, 60]]])
    np.testing.assert_array_equal(to_array(msg)[:, 0, 1], [40, 50, 60])


@pytest.mark.parametrize("encoding", ["bayer_rggb8", "yuv422", "jpeg", "", "8UC0", "32UC1"])
def test_unsupported_encodings_are_refused(encoding: str) -> None:
    assert rejected_kind(to_array, image(encoding, 1, 2, 2, bytes(2))) == "encoding"


def test_encoding_that_contradicts_the_array_is_refused() -> None:
    assert rejected_kind(from_array, np.zeros((4, 2, 2), np.uint8), encoding="rgb8") == "encoding"
    assert rejected_kind(from_array, np.zeros((2, 2), np.uint16), encoding="mono8") == "encoding"


def test_step_and_data_length_must_add_up() -> None:
    assert rejected_kind(to_array, image("mono8", 2, 3, 4, bytes(8))) == "size"  # padded rows
    assert rejected_kind(to_array, image("rgb8", 2, 3, 9, bytes(17))) == "size"  # short data
    assert rejected_kind(to_array, image("mono16", 2, 3, 3, bytes(6))) == "size"  # step ignores 2 bytes
    assert rejected_kind(to_array, from_array(frame_stack()), expected_shape=(4, 84, 83)) == "size"


def test_big_endian_flag_is_honoured_for_multi_byte_data() -> None:
    data = bytes([0x01, 0x02, 0x00, 0xFF])
    big = to_array(image("mono16", 1, 2, 4, data, is_bigendian=1))
    little = to_array(image("mono16", 1, 2, 4, data, is_bigendian=0))
    np.testing.assert_array_equal(big, [[0x0102, 0x00FF]])
    np.testing.assert_array_equal(little, [[0x0201, 0xFF00]])
    assert big.dtype.isnative and little.dtype.isnative


def test_big_endian_flag_does_not_matter_for_bytes() -> None:
    np.testing.assert_array_equal(to_array(image("mono8", 1, 2, 2, bytes([1, 2]), is_bigendian=1)), [[1, 2]])


@pytest.mark.parametrize(("dtype", "encoding"), [(np.uint16, "16UC2"), (np.float32, "32FC2"), (np.int8, "8SC2")])
def test_multi_byte_and_signed_images_round_trip(dtype: type, encoding: str) -> None:
    values = np.arange(2 * 3 * 4).reshape(2, 3, 4).astype(dtype)
    msg = from_array(values)
    assert msg.encoding == encoding
    assert msg.step == 4 * 2 * np.dtype(dtype).itemsize
    np.testing.assert_array_equal(to_array(through_rclpy(msg)), values)


def test_bad_inputs_raise_only_message_rejected() -> None:
    assert rejected_kind(from_array, np.zeros(5, np.uint8)) == "size"
    assert rejected_kind(from_array, np.zeros((1, 2, 3, 4), np.uint8)) == "size"
    assert rejected_kind(from_array, np.zeros((0, 2, 2), np.uint8)) == "size"
    assert rejected_kind(from_array, np.zeros((2, 2), bool)) == "dtype"
    assert rejected_kind(from_array, np.zeros((2, 2), np.complex64)) == "dtype"
    assert rejected_kind(from_array, np.zeros((2, 2), np.uint8), header="frame") == "type"
    assert rejected_kind(to_array, Float32MultiArray()) == "type"


def test_non_native_arrays_are_written_in_native_order() -> None:
    values = np.array([[1, 258]], dtype=np.uint16)
    swapped = values.astype(values.dtype.newbyteorder("S"))
    msg = from_array(swapped)
    assert msg.is_bigendian == int(sys.byteorder == "big")
    np.testing.assert_array_equal(to_array(msg), values)
