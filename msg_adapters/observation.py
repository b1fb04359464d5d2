"""Observations <-> messages: one entry point that picks Image or Float32MultiArray for an env.

Rule (:func:`observation_message_type`): uint8 observations of rank 2 or 3 (Atari stacks (C, H, W),
grey frames (H, W)) travel as ``sensor_msgs/Image`` (rank 3 is channels-first, as the networks take
it); everything else (CartPole and Adventure Seeker vectors, any other dtype or rank) travels as
``std_msgs/Float32MultiArray``. Float32 holds every float observation the networks can use and
every integer up to 2**24 exactly; larger integers are refused rather than rounded.

Aliasing (:func:`msg_to_observation`)
    When the message already holds the expected dtype, the result is a zero-copy, read-only view
    of ``msg.data`` (possibly a transposed, non-contiguous one for images); when a conversion was
    needed (e.g. float64 or integer observations) it is a fresh, writable array. In both cases
    writing through the result can never change the message; ``result.flags.writeable`` tells the
    two apart, and ``np.array(result)`` gives an owned copy when one is needed.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import numpy.typing as npt
from sensor_msgs.msg import Image
from std_msgs.msg import Float32MultiArray

from msg_adapters import arrays, image
from msg_adapters.arrays import cast_exactly, numeric_array, require_finite
from msg_adapters.errors import MessageRejected

ObservationMessage = Float32MultiArray | Image

_FLOAT32_EXACT_INTEGERS = 2**24


def observation_message_type(shape: Sequence[int], dtype: npt.DTypeLike) -> type[Float32MultiArray] | type[Image]:
    """The message class an observation of this shape and dtype travels in (rule in the module docstring)."""
    return Image if _dtype(dtype) == np.uint8 and len(shape) in (2, 3) else Float32MultiArray


def observation_to_msg(obs: np.ndarray) -> ObservationMessage:
    """Pack one observation; rejects NaN/inf (``"nan"``) and integers float32 cannot hold (``"range"``)."""
    values = numeric_array(obs)
    if observation_message_type(values.shape, values.dtype) is Image:
        return image.from_array(values, channels_first=True)
    require_finite(values, "observation")
    if values.dtype.kind in "iu" and values.size and np.abs(values.astype(np.float64)).max() > _FLOAT32_EXACT_INTEGERS:
        raise MessageRejected("range", f"integers beyond 2**24 would be rounded in float32: {values.dtype}")
    return arrays.from_array(values)


def msg_to_observation(
    msg: ObservationMessage, expected_shape: Sequence[int], expected_dtype: npt.DTypeLike
) -> np.ndarray:
    """Unpack an observation into ``expected_dtype`` and ``expected_shape``, copying only to convert.

    Rejects a message of the wrong class for this observation space (``"type"``), a shape mismatch
    (``"size"``), a broken layout (``"layout"``), NaN/inf (``"nan"``), an image whose encoding is not
    uint8 (``"encoding"``) and float values that do not fit an integer ``expected_dtype``
    (``"dtype"`` / ``"range"``).
    """
    shape = tuple(int(size) for size in expected_shape)
    dtype = _dtype(expected_dtype)
    expected_type = observation_message_type(shape, dtype)
    if type(msg) is not expected_type:
        raise MessageRejected(
            "type",
            f"observations of shape {shape} and dtype {dtype} travel as {expected_type.__name__}, "
            f"got {type(msg).__name__}",
        )
    if expected_type is Image:
        element, _ = image.encoding_layout(msg.encoding)
        if element != np.uint8:
            raise MessageRejected("encoding", f"a uint8 observation cannot come from a {msg.encoding!r} image")
        return image.to_array(msg, channels_first=True, expected_shape=shape)
    values = arrays.to_array(msg, expected_shape=shape)
    if dtype == values.dtype:
        return values
    if dtype.kind not in "biuf":
        raise MessageRejected("dtype", f"unsupported observation dtype {dtype}")
    if dtype.kind == "b":
        if values.size and not np.isin(values, (0.0, 1.0)).all():
            raise MessageRejected("dtype", "a bool observation holds only 0 and 1")
        return values.astype(bool)
    return cast_exactly(values, dtype)  # a different dtype always means a fresh array


def _dtype(dtype: npt.DTypeLike) -> np.dtype:
    try:
        return np.dtype(dtype)
    except TypeError as error:
        raise MessageRejected("dtype", f"not a numpy dtype: {dtype!r}") from error
