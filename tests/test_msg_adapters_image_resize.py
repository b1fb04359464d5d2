"""msg_adapters.image.resize: camera images to observation size, grey conversion by named channel order."""

from __future__ import annotations

import numpy as np
import pytest
from sensor_msgs.msg import Image

from msg_adapters import MessageRejected
from msg_adapters.image import from_array, resize


def rejected_kind(msg: Image, size: object, **kwargs: object) -> str:
    with pytest.raises(MessageRejected) as caught:
        resize(msg, size, **kwargs)
    return caught.value.kind


def test_shrinking_averages_blocks_and_keeps_dtype() -> None:
    # A 4x4 mono8 image of 2x2 blocks -> 2x2 block means (area interpolation).
    values = np.array([[0, 0, 100, 100], [0, 0, 100, 100], [10, 30, 200, 200], [50, 70, 200, 200]], dtype=np.uint8)
    out = resize(from_array(values), (2, 2))
    assert out.dtype == np.uint8 and out.flags.writeable
    np.testing.assert_array_equal(out, [[0, 100], [40, 200]])


def test_colour_to_grey_uses_the_named_channel_order() -> None:
    red = np.zeros((3, 8, 8), dtype=np.uint8)
    red[0] = 255  # channels-first R, G, B
    as_rgb = resize(from_array(red, encoding="rgb8"), (4, 4), grayscale=True)
    as_bgr = resize(from_array(red, encoding="bgr8"), (4, 4), grayscale=True)
    assert as_rgb.shape == (4, 4)
    assert int(as_rgb[0, 0]) == 76 and int(as_bgr[0, 0]) == 29  # BT.601: 0.299 R vs 0.114 B
    colour = resize(from_array(red, encoding="rgb8"), (2, 4))
    assert colour.shape == (3, 2, 4) and (colour[0] == 255).all() and (colour[1:] == 0).all()
    assert resize(from_array(red, encoding="rgb8"), (2, 4), channels_first=False).shape == (2, 4, 3)


def test_enlarging_16_bit_and_float_images() -> None:
    depth = np.full((2, 2), 1000, dtype=np.uint16)
    assert resize(from_array(depth), (4, 6)).tolist() == [[1000] * 6] * 4
    floats = np.arange(4, dtype=np.float32).reshape(1, 2, 2)
    out = resize(from_array(floats), (1, 1))
    assert out.dtype == np.float32 and out.shape == (1, 1) and out[0, 0] == pytest.approx(1.5)
    signed = resize(from_array(np.full((2, 2), -5, dtype=np.int8)), (1, 1))
    assert signed.dtype == np.int8 and signed[0, 0] == -5


def test_unsupported_requests_are_rejected() -> None:
    unnamed = from_array(np.zeros((3, 4, 4), dtype=np.uint8))  # 8UC3: channel order unknown
    assert unnamed.encoding == "8UC3"
    assert rejected_kind(unnamed, (2, 2), grayscale=True) == "encoding"
    bayer = from_array(np.zeros((4, 4), dtype=np.uint8))
    bayer.encoding = "bayer_rggb8"
    assert rejected_kind(bayer, (2, 2)) == "encoding"
    assert rejected_kind(from_array(np.zeros((4, 4), dtype=np.uint8)), (0, 2)) == "size"
    assert rejected_kind(from_array(np.zeros((4, 4), dtype=np.uint8)), (2,)) == "size"
    assert rejected_kind(from_array(np.zeros((0, 4), dtype=np.uint8)), (2, 2)) == "size"
