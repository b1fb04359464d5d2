"""sensor_msgs/Image <-> numpy arrays: Atari frame stacks (C, H, W) and camera images (H, W[, C]).

Encodings
    Written: ``mono8`` / ``mono16`` for one uint8 / uint16 channel, otherwise the OpenCV-style
    ``<bits><U|S|F>C<channels>`` (``8UC4`` for an Atari stack of 4 frames); ``rgb8``, ``bgr8``,
    ``rgba8``, ``bgra8`` on request. Read: all of those plus ``rgb16``/``bgr16``/``rgba16``/``bgra16``
    and any ``8U``, ``8S``, ``16U``, ``16S``, ``32S``, ``32F``, ``64F`` ``C<n>``; channels come back in
    the order the encoding names (``bgr8`` stays B, G, R). Bayer, YUV and compressed encodings are
    refused (``"encoding"``).

Layout
    A ROS image is row-major and channel-interleaved (H, W, C). With ``channels_first`` (the
    default, what the Q-network and fear model take) arrays are (C, H, W): :func:`from_array`
    transposes into the message and :func:`to_array` returns a transposed view. A single-channel
    image reads as (H, W) unless ``expected_shape`` asks for a channel axis.
    Rows must be unpadded (``step == width * channels * bytes per element``). Multi-byte data honours
    ``is_bigendian``: it is byte-swapped to native order (one copy) when it differs from this machine.

Speed and aliasing
    ``data`` is assigned as ``array.array('B', bytes)``, which the generated setter keeps or
    memcpy-copies (bytes or lists would be checked element by element when field checks are on).
    :func:`to_array` returns a read-only view of ``msg.data`` (no copy) unless ``copy=True`` or a
    byte swap was needed.
"""

from __future__ import annotations

import array
import re
import sys
from collections.abc import Sequence

import numpy as np
import numpy.typing as npt
from sensor_msgs.msg import Image
from std_msgs.msg import Header

from msg_adapters.arrays import number_view, numeric_array
from msg_adapters.errors import MessageRejected, is_message_of

# Named encodings from sensor_msgs/image_encodings.hpp: element dtype and channel count.
_NAMED_ENCODINGS: dict[str, tuple[np.dtype, int]] = {
    "mono8": (np.dtype(np.uint8), 1),
    "mono16": (np.dtype(np.uint16), 1),
    "rgb8": (np.dtype(np.uint8), 3),
    "bgr8": (np.dtype(np.uint8), 3),
    "rgba8": (np.dtype(np.uint8), 4),
    "bgra8": (np.dtype(np.uint8), 4),
    "rgb16": (np.dtype(np.uint16), 3),
    "bgr16": (np.dtype(np.uint16), 3),
    "rgba16": (np.dtype(np.uint16), 4),
    "bgra16": (np.dtype(np.uint16), 4),
}
# The element types image_encodings defines for "<bits><U|S|F>C<n>".
_TYPED_ELEMENTS: dict[str, np.dtype] = {
    "8U": np.dtype(np.uint8),
    "8S": np.dtype(np.int8),
    "16U": np.dtype(np.uint16),
    "16S": np.dtype(np.int16),
    "32S": np.dtype(np.int32),
    "32F": np.dtype(np.float32),
    "64F": np.dtype(np.float64),
}
_TYPED_ENCODING = re.compile(r"(?P<element>8U|8S|16U|16S|32S|32F|64F)C(?P<channels>[1-9][0-9]*)")
_UINT32_MAX = 2**32 - 1


def encoding_layout(encoding: str) -> tuple[np.dtype, int]:
    """The element dtype and channel count of a supported ``encoding`` (else ``"encoding"``)."""
    if encoding in _NAMED_ENCODINGS:
        return _NAMED_ENCODINGS[encoding]
    match = _TYPED_ENCODING.fullmatch(encoding) if isinstance(encoding, str) else None
    if match is None:
        raise MessageRejected("encoding", f"unsupported image encoding {encoding!r}")
    return _TYPED_ELEMENTS[match["element"]], int(match["channels"])


def from_array(
    arr: npt.ArrayLike,
    channels_first: bool = True,
    header: Header | None = None,
    *,
    encoding: str | None = None,
) -> Image:
    """Pack a (C, H, W) (or (H, W, C) when not ``channels_first``) or (H, W) array into an Image.

    The encoding is chosen from dtype and channel count (``mono8``, ``8UC4``, ...) unless
    ``encoding`` names one that agrees with them (e.g. ``rgb8``). ``header`` is used as given
    (default: an empty ``Header``). Rejects unsupported dtypes (``"dtype"``), ranks other than 2 and
    3 (``"size"``) and a contradicting ``encoding`` (``"encoding"``).
    """
    if header is not None and not isinstance(header, Header):
        raise MessageRejected("type", f"header must be a std_msgs/Header, got {type(header).__name__}")
    values = numeric_array(arr)
    if values.ndim == 2:
        interleaved = values[:, :, np.newaxis]
    elif values.ndim == 3:
        interleaved = values.transpose(1, 2, 0) if channels_first else values
    else:
        raise MessageRejected("size", f"an image is 2-D or 3-D, got shape {values.shape}")
    height, width, channels = interleaved.shape
    if max(height, width) > _UINT32_MAX or channels == 0:
        raise MessageRejected("size", f"cannot encode an image of shape {values.shape}")
    chosen = _default_encoding(values.dtype, channels) if encoding is None else encoding
    if encoding_layout(chosen) != (values.dtype.newbyteorder("="), channels):
        raise MessageRejected("encoding", f"{chosen!r} does not describe {channels} channels of {values.dtype}")
    msg = Image(
        header=Header() if header is None else header,
        height=int(height),
        width=int(width),
        encoding=chosen,
        is_bigendian=int(sys.byteorder == "big"),
        step=int(width * channels * values.dtype.itemsize),
    )
    msg.data = array.array("B", _interleaved_bytes(interleaved))
    return msg


def to_array(
    msg: Image,
    channels_first: bool = True,
    expected_shape: Sequence[int] | None = None,
    *,
    copy: bool = False,
) -> np.ndarray:
    """Read an Image as (C, H, W) (or (H, W, C) when not ``channels_first``); one channel as (H, W).

    A 3-D ``expected_shape`` keeps a channel axis for single-channel images, so (1, H, W)
    round-trips. Rejects unsupported encodings (``"encoding"``) and a ``step``, data length or shape
    that does not add up (``"size"``).
    """
    if not is_message_of(msg, Image):
        raise MessageRejected("type", f"expected sensor_msgs/Image, got {type(msg).__name__}")
    dtype, channels = encoding_layout(msg.encoding)
    height, width, step = msg.height, msg.width, msg.step
    if not all(isinstance(value, int) and value >= 0 for value in (height, width, step)):
        raise MessageRejected("size", f"height, width, step must be non-negative integers: {height} {width} {step}")
    data = number_view(msg.data, "B", "Image.data")
    row_bytes = width * channels * dtype.itemsize
    if step != row_bytes:
        raise MessageRejected(
            "size", f"step {step} != width {width} * channels {channels} * {dtype.itemsize} bytes (padded rows?)"
        )
    if len(data) != step * height:
        raise MessageRejected("size", f"data holds {len(data)} bytes, step * height = {step * height}")
    if dtype.itemsize > 1:
        dtype = dtype.newbyteorder(">" if msg.is_bigendian else "<")
    values = np.frombuffer(data, dtype=dtype).reshape(height, width, channels)
    aliases_message = dtype.isnative
    if not aliases_message:
        values = values.astype(dtype.newbyteorder("="))
    if channels == 1 and (expected_shape is None or len(expected_shape) != 3):
        values = values[:, :, 0]
    elif channels_first:
        values = values.transpose(2, 0, 1)
    if expected_shape is not None and values.shape != tuple(int(size) for size in expected_shape):
        raise MessageRejected("size", f"expected shape {tuple(expected_shape)}, got {values.shape}")
    if not aliases_message:
        return values  # the byte swap already made an owned copy
    if copy:
        return values.copy()
    values.flags.writeable = False
    return values


def _interleaved_bytes(interleaved: np.ndarray) -> bytes:
    """The (H, W, C) array as native-order, C-contiguous bytes."""
    native = interleaved.dtype.newbyteorder("=")
    if interleaved.flags.c_contiguous and interleaved.dtype == native:
        return interleaved.tobytes()
    # Copying channel planes one by one is about 3x faster than numpy's generic transposing copy
    # (10 us instead of 30 us for a (4, 84, 84) stack).
    out = np.empty(interleaved.shape, dtype=native)
    for channel in range(interleaved.shape[2]):
        out[:, :, channel] = interleaved[:, :, channel]
    return out.tobytes()


def _default_encoding(dtype: np.dtype, channels: int) -> str:
    native = dtype.newbyteorder("=")
    if channels == 1 and native == np.uint8:
        return "mono8"
    if channels == 1 and native == np.uint16:
        return "mono16"
    for element, element_dtype in _TYPED_ELEMENTS.items():
        if element_dtype == native:
            return f"{element}C{channels}"
    raise MessageRejected("dtype", f"no image encoding for dtype {dtype}")


# Colour conversions to grey by encoding: only encodings that name their channel order qualify
# (an "8UC3" image may be BGR or anything else, so it is refused rather than guessed).
_TO_GRAY_CODES = {
    "rgb": "COLOR_RGB2GRAY",
    "bgr": "COLOR_BGR2GRAY",
    "rgba": "COLOR_RGBA2GRAY",
    "bgra": "COLOR_BGRA2GRAY",
}


def resize(
    msg: Image,
    size: Sequence[int],
    *,
    grayscale: bool = False,
    channels_first: bool = True,
) -> np.ndarray:
    """The image of ``msg`` resized to ``size = (height, width)``, optionally converted to grey first.

    Area interpolation when shrinking (it averages, so thin features are not aliased away), bilinear
    when enlarging; the element dtype is kept (int8/int32 images are resized in float64 and
    rounded). ``grayscale`` uses the ITU-R BT.601 weights of OpenCV and needs an encoding that names
    its channel order (``rgb8``, ``bgra16``, …; one-channel images pass unchanged). The result is an
    owned array, (H, W) for one channel, else (C, H, W) or, without ``channels_first``, (H, W, C).

    Rejects unsupported encodings and grey conversion of an unnamed channel order (``"encoding"``),
    a ``size`` that is not two positive integers and an empty image (``"size"``), plus everything
    :func:`to_array` rejects.
    """
    # cv2 is imported here, not at the top: it costs about 0.25 s, and most users of this module
    # (every node through msg_adapters.observation) never resize.
    import cv2

    if len(size) != 2 or not all(isinstance(s, (int, np.integer)) and not isinstance(s, bool) and s > 0 for s in size):
        raise MessageRejected("size", f"size must be two positive integers (height, width), got {size!r}")
    height, width = int(size[0]), int(size[1])
    values = to_array(msg, channels_first=False)
    if values.size == 0:
        raise MessageRejected("size", f"cannot resize an empty {msg.height}x{msg.width} image")
    if grayscale and values.ndim == 3:
        order = msg.encoding.rstrip("0123456789")
        if order not in _TO_GRAY_CODES:
            raise MessageRejected("encoding", f"grey conversion needs a named channel order, not {msg.encoding!r}")
        values = cv2.cvtColor(np.ascontiguousarray(values), getattr(cv2, _TO_GRAY_CODES[order]))
    dtype = values.dtype
    source = values if dtype in (np.uint8, np.uint16, np.int16, np.float32, np.float64) else values.astype(np.float64)
    shrinking = height * width <= values.shape[0] * values.shape[1]
    interpolation = cv2.INTER_AREA if shrinking else cv2.INTER_LINEAR
    resized = cv2.resize(np.ascontiguousarray(source), (width, height), interpolation=interpolation)
    if resized.dtype != dtype:
        resized = np.rint(resized).astype(dtype)
    if resized.ndim == 3 and resized.shape[2] == 1:
        resized = resized[:, :, 0]
    if resized.ndim == 3 and channels_first:
        resized = np.ascontiguousarray(resized.transpose(2, 0, 1))
    return resized
