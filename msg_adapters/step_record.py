"""One env step packed into one ``std_msgs/UInt8MultiArray``: the ``step_record`` topic.

The env node also publishes each step on four plain topics (``observation``, ``reward``,
``catastrophe``, ``episode_event``) for people and bags; fear_node and agent_node take this packed
copy instead: the parts of a step cannot be mis-paired, a step costs one executor wake-up per
subscriber instead of four, and no MessageInfo is needed (BENCHMARKS.md §2).

Format (version 1)
    ``layout.dim`` is exactly one dimension whose ``label`` is ``"fear_ros/step_record/1"`` and whose
    ``size`` and ``stride`` equal ``len(data)``; ``data_offset`` is 0. ``data`` is a 16-byte
    little-endian header followed by the observation's bytes, C order, in the dtype and shape the
    source's ``env_info`` declares (so nothing is rounded on the way):

    ======  =======  ===================================================
    offset  type     field
    ======  =======  ===================================================
    0       uint64   record index (1, 2, ... per publisher, no gaps)
    8       float32  reward
    12      uint8    catastrophe flag (0 or 1)
    13      uint8    episode event (``StepEvent``: 0 step, 1 reset, 2 terminated, 3 truncated)
    14      2 bytes  zero padding (keeps float64 observations aligned)
    ======  =======  ===================================================

Aliasing
    The observation :func:`msg_to_record` returns is a zero-copy, read-only view of ``msg.data``.
"""

from __future__ import annotations

import array
import math
import struct
from collections.abc import Sequence

import numpy as np
import numpy.typing as npt
from std_msgs.msg import MultiArrayDimension, MultiArrayLayout, UInt8MultiArray

from fear_ros.records import StepEvent, StepRecord
from msg_adapters.arrays import cast_exactly, numeric_array, require_finite
from msg_adapters.errors import MessageRejected, require_type
from msg_adapters.scalars import finite_reward, step_event

LABEL = "fear_ros/step_record/1"
#: The header of the table above (struct, not a numpy dtype: ~100x faster to pack and unpack).
HEADER = struct.Struct("<QfBB2x")
HEADER_BYTES = HEADER.size
_EVENTS = frozenset(int(event) for event in StepEvent)
_UINT32_MAX = 2**32 - 1


def record_to_msg(
    index: int,
    observation: npt.ArrayLike,
    reward: float,
    catastrophe: bool,
    event: StepEvent | int,
    observation_dtype: npt.DTypeLike,
) -> UInt8MultiArray:
    """Pack one step; the observation is cast exactly to ``observation_dtype`` (a lossy cast is refused)."""
    values = cast_exactly(numeric_array(observation), np.dtype(observation_dtype))
    require_finite(values, "observation")
    header = HEADER.pack(_index(index), finite_reward(reward), bool(catastrophe), int(step_event(event)))
    payload = header + np.ascontiguousarray(values).tobytes()
    if len(payload) > _UINT32_MAX:
        raise MessageRejected("size", f"a {len(payload)}-byte record exceeds the uint32 sizes of MultiArrayLayout")
    layout = MultiArrayLayout(dim=[MultiArrayDimension(label=LABEL, size=len(payload), stride=len(payload))])
    return UInt8MultiArray(layout=layout, data=array.array("B", payload))


def msg_to_record(msg: UInt8MultiArray, expected_shape: Sequence[int], expected_dtype: npt.DTypeLike) -> StepRecord:
    """Unpack one step, validating everything a buffer could be poisoned with.

    Rejects another message class (``"type"``), a foreign or inconsistent layout (``"layout"``), a
    length that does not match the declared observation (``"size"``), a non-finite reward or
    observation (``"nan"``), an index of 0, a flag other than 0/1 or an unknown event (``"range"``),
    and a bool observation holding bytes other than 0/1 (``"dtype"``).
    """
    require_type(msg, UInt8MultiArray)
    shape = tuple(int(size) for size in expected_shape)
    dtype = np.dtype(expected_dtype)
    data = memoryview(msg.data).cast("B")
    expected_bytes = HEADER_BYTES + math.prod(shape) * dtype.itemsize
    dims = list(msg.layout.dim)
    if len(dims) != 1 or dims[0].label != LABEL or msg.layout.data_offset != 0:
        raise MessageRejected("layout", f"not a {LABEL!r} message (one dimension labelled so, data_offset 0)")
    if dims[0].size != len(data) or dims[0].stride != len(data):
        raise MessageRejected("layout", f"dim size/stride {dims[0].size}/{dims[0].stride} but {len(data)} bytes")
    if len(data) != expected_bytes:
        raise MessageRejected("size", f"expected {expected_bytes} bytes for shape {shape} {dtype}, got {len(data)}")
    index, reward, catastrophe, event = HEADER.unpack_from(data)
    if index < 1:
        raise MessageRejected("range", "record indices start at 1")
    if not math.isfinite(reward):
        raise MessageRejected("nan", f"reward must be finite, got {reward}")
    if catastrophe > 1:
        raise MessageRejected("range", f"catastrophe flag byte {catastrophe} is not 0 or 1")
    if event not in _EVENTS:
        raise MessageRejected("range", f"unknown step event {event}; known: {sorted(_EVENTS)}")
    if dtype == np.bool_ and np.frombuffer(data, np.uint8, offset=HEADER_BYTES).max(initial=0) > 1:
        raise MessageRejected("dtype", "a bool observation holds only 0 and 1")
    observation = np.frombuffer(data, dtype, offset=HEADER_BYTES).reshape(shape)
    observation.flags.writeable = False  # a view of the message: nobody mutates it by accident
    require_finite(observation, "observation")
    return StepRecord(index, observation, reward, bool(catastrophe), StepEvent(event))


def _index(index: object) -> int:
    if isinstance(index, (bool, np.bool_)) or not isinstance(index, (int, np.integer)) or not 1 <= index < 2**64:
        raise MessageRejected("range", f"a record index is an integer in [1, 2**64), got {index!r}")
    return int(index)
