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

Format (version 2)
    The same, labelled ``"fear_ros/step_record/2"``, with a 48-byte header that also carries the
    observation's time and the command executed from the previous record's observation to this one
    (what fear_node pairs with that observation to learn F(s, u)). Written only when a record has
    either; a reader takes both versions, so a v1 publisher (an older env node) still works.

    ======  =======  ===================================================
    offset  type     field
    ======  =======  ===================================================
    0..13   as v1    index, reward, catastrophe, event
    14      uint8    command flags: bit 0 an action index, bit 1 a twist, bit 2 replaced by a shield
    15      1 byte   zero padding
    16      uint64   stamp of the observation (ns; 0 = unknown)
    24      int32    action index executed (when bit 0; else 0)
    28      4 bytes  zero padding
    32      float64  twist linear_x executed, m/s (when bit 1; else 0), as the Twist carried it
    40      float64  twist angular_z executed, rad/s (when bit 1; else 0)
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

from fear_ros.records import ExecutedCommand, StepEvent, StepRecord
from msg_adapters.arrays import cast_exactly, numeric_array, require_finite
from msg_adapters.errors import MessageRejected, require_type
from msg_adapters.scalars import finite_reward, step_event

LABEL = "fear_ros/step_record/1"
#: The header of the table above (struct, not a numpy dtype: ~100x faster to pack and unpack).
HEADER = struct.Struct("<QfBB2x")
HEADER_BYTES = HEADER.size
#: Version 2: the observation's stamp and the executed command after the v1 fields.
LABEL_V2 = "fear_ros/step_record/2"
HEADER_V2 = struct.Struct("<QfBBBxQi4xdd")
HEADER_V2_BYTES = HEADER_V2.size
_HAS_ACTION, _HAS_TWIST, _REPLACED = 1, 2, 4
_INT32 = (-(2**31), 2**31 - 1)
_EVENTS = frozenset(int(event) for event in StepEvent)
_UINT32_MAX = 2**32 - 1


def record_to_msg(
    index: int,
    observation: npt.ArrayLike,
    reward: float,
    catastrophe: bool,
    event: StepEvent | int,
    observation_dtype: npt.DTypeLike,
    command: ExecutedCommand | None = None,
    stamp_ns: int = 0,
) -> UInt8MultiArray:
    """Pack one step; the observation is cast exactly to ``observation_dtype`` (a lossy cast is refused).

    With a ``command`` (executed from the previous record) or a ``stamp_ns`` the record is version 2.
    """
    values = cast_exactly(numeric_array(observation), np.dtype(observation_dtype))
    require_finite(values, "observation")
    fields = (_index(index), finite_reward(reward), bool(catastrophe), int(step_event(event)))
    if command is None and not stamp_ns:
        header, label = HEADER.pack(*fields), LABEL
    else:
        flags, action, linear_x, angular_z = _command_fields(command)
        header = HEADER_V2.pack(*fields, flags, _stamp(stamp_ns), action, linear_x, angular_z)
        label = LABEL_V2
    payload = header + np.ascontiguousarray(values).tobytes()
    if len(payload) > _UINT32_MAX:
        raise MessageRejected("size", f"a {len(payload)}-byte record exceeds the uint32 sizes of MultiArrayLayout")
    layout = MultiArrayLayout(dim=[MultiArrayDimension(label=label, size=len(payload), stride=len(payload))])
    return UInt8MultiArray(layout=layout, data=array.array("B", payload))


def msg_to_record(msg: UInt8MultiArray, expected_shape: Sequence[int], expected_dtype: npt.DTypeLike) -> StepRecord:
    """Unpack one step (version 1 or 2), validating everything a buffer could be poisoned with.

    Rejects another message class (``"type"``), a foreign or inconsistent layout (``"layout"``), a
    length that does not match the declared observation (``"size"``), a non-finite reward or
    observation (``"nan"``), an index of 0, a flag other than 0/1 or an unknown event (``"range"``),
    and a bool observation holding bytes other than 0/1 (``"dtype"``); in version 2 also unknown command
    flags (``"range"``) and a non-finite twist (``"nan"``).
    """
    require_type(msg, UInt8MultiArray)
    shape = tuple(int(size) for size in expected_shape)
    dtype = np.dtype(expected_dtype)
    data = memoryview(msg.data).cast("B")
    dims = list(msg.layout.dim)
    if len(dims) != 1 or dims[0].label not in (LABEL, LABEL_V2) or msg.layout.data_offset != 0:
        raise MessageRejected("layout", f"not a {LABEL!r} or {LABEL_V2!r} message (one dimension so labelled)")
    version_2 = dims[0].label == LABEL_V2
    header_bytes = HEADER_V2_BYTES if version_2 else HEADER_BYTES
    expected_bytes = header_bytes + math.prod(shape) * dtype.itemsize
    if dims[0].size != len(data) or dims[0].stride != len(data):
        raise MessageRejected("layout", f"dim size/stride {dims[0].size}/{dims[0].stride} but {len(data)} bytes")
    if len(data) != expected_bytes:
        raise MessageRejected("size", f"expected {expected_bytes} bytes for shape {shape} {dtype}, got {len(data)}")
    command, stamp_ns = None, 0
    if version_2:
        index, reward, catastrophe, event, flags, stamp_ns, action, linear_x, angular_z = HEADER_V2.unpack_from(data)
        command = _command(flags, action, linear_x, angular_z)
    else:
        index, reward, catastrophe, event = HEADER.unpack_from(data)
    if index < 1:
        raise MessageRejected("range", "record indices start at 1")
    if not math.isfinite(reward):
        raise MessageRejected("nan", f"reward must be finite, got {reward}")
    if catastrophe > 1:
        raise MessageRejected("range", f"catastrophe flag byte {catastrophe} is not 0 or 1")
    if event not in _EVENTS:
        raise MessageRejected("range", f"unknown step event {event}; known: {sorted(_EVENTS)}")
    if dtype == np.bool_ and np.frombuffer(data, np.uint8, offset=header_bytes).max(initial=0) > 1:
        raise MessageRejected("dtype", "a bool observation holds only 0 and 1")
    observation = np.frombuffer(data, dtype, offset=header_bytes).reshape(shape)
    observation.flags.writeable = False  # a view of the message: nobody mutates it by accident
    require_finite(observation, "observation")
    return StepRecord(index, observation, reward, bool(catastrophe), StepEvent(event), False, stamp_ns, command)


def _command_fields(command: ExecutedCommand | None) -> tuple[int, int, float, float]:
    """(flags, action, linear_x, angular_z) of the v2 header; a command that would poison F(s, u) is refused."""
    if command is None:
        return 0, 0, 0.0, 0.0
    flags, action, linear_x, angular_z = 0, 0, 0.0, 0.0
    if command.action is not None:
        value = command.action
        if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, np.integer)):
            raise MessageRejected("dtype", f"an executed action is an integer, got {value!r}")
        if not _INT32[0] <= value <= _INT32[1]:
            raise MessageRejected("range", f"executed action {value} does not fit an int32")
        flags, action = flags | _HAS_ACTION, int(value)
    if command.twist is not None:
        linear_x, angular_z = (float(v) for v in command.twist)
        if not (math.isfinite(linear_x) and math.isfinite(angular_z)):
            raise MessageRejected("nan", f"executed twist must be finite, got {command.twist}")
        flags |= _HAS_TWIST
    if command.replaced and flags:
        flags |= _REPLACED
    return flags, action, linear_x, angular_z


def _command(flags: int, action: int, linear_x: float, angular_z: float) -> ExecutedCommand | None:
    if flags & ~(_HAS_ACTION | _HAS_TWIST | _REPLACED) or flags == _REPLACED:
        raise MessageRejected("range", f"unknown command flags {flags:#x}")
    if not flags:
        return None
    if flags & _HAS_TWIST and not (math.isfinite(linear_x) and math.isfinite(angular_z)):
        raise MessageRejected("nan", f"executed twist must be finite, got ({linear_x}, {angular_z})")
    return ExecutedCommand(
        action if flags & _HAS_ACTION else None,
        (linear_x, angular_z) if flags & _HAS_TWIST else None,
        bool(flags & _REPLACED),
    )


def _stamp(stamp_ns: object) -> int:
    integer = isinstance(stamp_ns, (int, np.integer)) and not isinstance(stamp_ns, (bool, np.bool_))
    if not integer or not 0 <= stamp_ns < 2**64:
        raise MessageRejected("range", f"a stamp is an integer number of ns in [0, 2**64), got {stamp_ns!r}")
    return int(stamp_ns)


def _index(index: object) -> int:
    if isinstance(index, (bool, np.bool_)) or not isinstance(index, (int, np.integer)) or not 1 <= index < 2**64:
        raise MessageRejected("range", f"a record index is an integer in [1, 2**64), got {index!r}")
    return int(index)
