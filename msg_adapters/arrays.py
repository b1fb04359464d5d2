"""std_msgs ``*MultiArray`` <-> numpy arrays, and fear-model parameter snapshots in a Float32MultiArray.

Array messages
    :func:`from_array` writes one ``MultiArrayDimension`` per axis (``label``, ``size``, and the
    row-major ``stride`` = product of this axis' size and all later ones, as std_msgs documents) with
    ``data_offset`` 0, so the shape survives the trip. :func:`to_array` rebuilds it and validates it.
    Every numeric ``*MultiArray`` except ``ByteMultiArray`` is supported; ``Float32MultiArray`` is
    the default.

Speed
    ``data`` is assigned as ``array.array(typecode, arr.tobytes())``: rclpy's generated setter
    keeps (or memcpy-copies) an ``array.array`` of its own typecode, whereas a list or ndarray is
    converted element by element (about 1 ms for 28 KB, docs/topics.md). :func:`to_array` reads with
    ``np.frombuffer``, so the result is a zero-copy view of ``msg.data``.

Aliasing
    Unless ``copy=True``, the array returned by :func:`to_array` shares memory with ``msg.data``
    and is marked read-only, so nobody mutates a message by accident. While such a view is alive,
    ``msg.data`` cannot be resized in place (``BufferError``); assigning a new ``msg.data`` is fine.

Parameter snapshot format (fear model F, published transient-local as the "latest model")
    A ``Float32MultiArray`` with exactly one dimension whose

    * ``label`` is ``"fear_parameters step=<step> fingerprint=<fingerprint>"``: ``<step>`` is the
      decimal training step (no sign, no padding) at which the parameters were taken and
      ``<fingerprint>`` the lowercase hex architecture hash
      (``fear_ros.core.networks.architecture_fingerprint``), single spaces between fields;
    * ``size`` and ``stride`` equal the number of parameters;

    ``data_offset`` is 0 and ``data`` holds the flat float32 parameter vector (all finite) in the
    order of ``torch.nn.utils.parameters_to_vector``. Loading needs no pickle: a receiver checks the
    fingerprint and the size against its own network before copying the values in.
"""

from __future__ import annotations

import array
import math
import re
from collections.abc import Sequence
from typing import Any

import numpy as np
import numpy.typing as npt
from std_msgs.msg import (
    Float32MultiArray,
    Float64MultiArray,
    Int8MultiArray,
    Int16MultiArray,
    Int32MultiArray,
    Int64MultiArray,
    MultiArrayDimension,
    MultiArrayLayout,
    UInt8MultiArray,
    UInt16MultiArray,
    UInt32MultiArray,
    UInt64MultiArray,
)

from msg_adapters.errors import MessageRejected, ros_type_name

ArrayMessage = (
    Float32MultiArray
    | Float64MultiArray
    | Int8MultiArray
    | Int16MultiArray
    | Int32MultiArray
    | Int64MultiArray
    | UInt8MultiArray
    | UInt16MultiArray
    | UInt32MultiArray
    | UInt64MultiArray
)

# The array.array typecode each generated setter uses (checked against rosidl's output for Jazzy).
_ELEMENTS: dict[type, tuple[str, np.dtype]] = {
    Float32MultiArray: ("f", np.dtype(np.float32)),
    Float64MultiArray: ("d", np.dtype(np.float64)),
    Int8MultiArray: ("b", np.dtype(np.int8)),
    Int16MultiArray: ("h", np.dtype(np.int16)),
    Int32MultiArray: ("i", np.dtype(np.int32)),
    Int64MultiArray: ("q", np.dtype(np.int64)),
    UInt8MultiArray: ("B", np.dtype(np.uint8)),
    UInt16MultiArray: ("H", np.dtype(np.uint16)),
    UInt32MultiArray: ("I", np.dtype(np.uint32)),
    UInt64MultiArray: ("Q", np.dtype(np.uint64)),
}

#: The same, by ROS type name: a message decoded from bytes has rosbags' class, not rclpy's.
_ELEMENTS_BY_NAME = {ros_type_name(msg_type): element for msg_type, element in _ELEMENTS.items()}

_UINT32_MAX = 2**32 - 1
PARAMETERS_LABEL_PREFIX = "fear_parameters"
_PARAMETERS_LABEL = re.compile(r"fear_parameters step=(?P<step>[0-9]+) fingerprint=(?P<fingerprint>[0-9a-f]+)")
_FINGERPRINT = re.compile(r"[0-9a-f]+")
#: Arrays up to this size are checked for NaN element by element in Python (no ufunc overhead).
_SMALL = 64


def from_array(
    arr: npt.ArrayLike,
    labels: Sequence[str] | None = None,
    *,
    msg_type: type[ArrayMessage] = Float32MultiArray,
) -> ArrayMessage:
    """Pack ``arr`` (any shape) into a new ``msg_type`` message whose layout records its shape.

    ``labels`` names the axes (one per dimension, default ``""``). Values are cast to the message's
    element type; a cast that would change a value (overflow, non-integral or out-of-range values
    for integer messages) is rejected rather than silently wrapped.
    """
    typecode, dtype = _element_type(msg_type)
    values = cast_exactly(numeric_array(arr), dtype)
    msg = msg_type()
    msg.layout = MultiArrayLayout(dim=_dimensions(values.shape, _axis_labels(labels, values.ndim)), data_offset=0)
    msg.data = array.array(typecode, values.tobytes())
    return msg


def to_array(
    msg: ArrayMessage,
    expected_shape: Sequence[int] | None = None,
    allow_nan: bool = False,
    *,
    copy: bool = False,
) -> np.ndarray:
    """Read ``msg`` as an array shaped by its layout (1-D when it has no dims).

    Rejects dims whose product differs from the data length (``"layout"``), a shape other than
    ``expected_shape`` (``"size"``; a message without dims is reshaped to ``expected_shape`` when the
    element count fits, for publishers that leave the layout empty) and, for float messages,
    non-finite values unless ``allow_nan`` (``"nan"``). Returns a read-only view of ``msg.data``, or
    an owned writable copy when ``copy`` is true.
    """
    typecode, _ = _element_type(type(msg))
    values = _shaped(number_view(msg.data, typecode, f"{type(msg).__name__}.data"), msg.layout, expected_shape)
    if not allow_nan:
        require_finite(values, "array")
    if copy:
        return values.copy()
    values.flags.writeable = False
    return values


def flat_parameters_to_msg(vector: np.ndarray, step: int, fingerprint: str) -> Float32MultiArray:
    """Pack a flat parameter vector as a snapshot (format in the module docstring).

    Rejects a vector that is not 1-D (``"size"``) or not finite (``"nan"``), a negative or
    non-integer ``step`` (``"range"``) and a fingerprint that is not lowercase hex (``"fingerprint"``).
    """
    values = cast_exactly(numeric_array(vector), np.dtype(np.float32))
    if values.ndim != 1:
        raise MessageRejected("size", f"a parameter vector must be 1-D, got shape {values.shape}")
    if isinstance(step, bool) or not isinstance(step, (int, np.integer)) or step < 0:
        raise MessageRejected("range", f"step must be a non-negative integer, got {step!r}")
    if not isinstance(fingerprint, str) or not _FINGERPRINT.fullmatch(fingerprint):
        raise MessageRejected("fingerprint", f"fingerprint must be lowercase hex, got {fingerprint!r}")
    require_finite(values, "parameter vector")
    label = f"{PARAMETERS_LABEL_PREFIX} step={int(step)} fingerprint={fingerprint}"
    return from_array(values, labels=[label])


def msg_to_flat_parameters(msg: Float32MultiArray, expected_size: int, fingerprint: str) -> tuple[np.ndarray, int]:
    """Unpack a snapshot into ``(parameters, step)`` after checking it fits this network.

    Rejects a layout that is not the snapshot format (``"layout"``), another architecture's
    fingerprint (``"fingerprint"``), a parameter count other than ``expected_size`` (``"size"``) and
    non-finite values (``"nan"``).
    """
    if type(msg) is not Float32MultiArray:
        raise MessageRejected("type", f"a parameter snapshot is a Float32MultiArray, got {type(msg).__name__}")
    dims = msg.layout.dim
    if len(dims) != 1:
        raise MessageRejected("layout", f"a parameter snapshot has exactly one dimension, got {len(dims)}")
    label = dims[0].label
    match = _PARAMETERS_LABEL.fullmatch(label) if isinstance(label, str) else None
    if match is None:
        raise MessageRejected("layout", f"not a parameter snapshot label: {label!r}")
    if match["fingerprint"] != fingerprint:
        raise MessageRejected(
            "fingerprint", f"snapshot is for architecture {match['fingerprint']}, this network is {fingerprint}"
        )
    # A snapshot is rare and outlives the message (it is loaded into a model), so an owned copy is
    # worth its few microseconds: torch.from_numpy warns on read-only arrays.
    parameters = to_array(msg, expected_shape=(expected_size,), copy=True)
    return parameters, int(match["step"])


def numeric_array(arr: npt.ArrayLike) -> np.ndarray:
    """``np.asarray(arr)``, rejecting anything that is not bool, integer or real float (``"dtype"``)."""
    try:
        values = np.asarray(arr)
    except (TypeError, ValueError) as error:
        raise MessageRejected("dtype", f"not convertible to a numeric array: {error}") from error
    if values.dtype.kind not in "biuf":
        raise MessageRejected("dtype", f"expected a bool, integer or float array, got dtype {values.dtype}")
    return values


def cast_exactly(values: np.ndarray, dtype: np.dtype) -> np.ndarray:
    """Cast ``values`` to ``dtype`` (no copy when it already is), rejecting casts that change a value.

    Float targets reject overflow to infinity (``"range"``; float rounding is accepted). Integer
    targets reject NaN/inf (``"nan"``), non-integral values (``"dtype"``) and values outside the
    type's range (``"range"``).
    """
    if values.dtype == dtype:
        return values
    if dtype.kind == "f":
        try:
            with np.errstate(over="raise"):
                return values.astype(dtype)
        except FloatingPointError as error:
            raise MessageRejected("range", f"values overflow {dtype}") from error
    if values.size == 0:
        return values.astype(dtype)
    if values.dtype.kind == "f":
        require_finite(values, f"values cast to {dtype}")
        if not np.array_equal(values, np.trunc(values)):
            raise MessageRejected("dtype", f"non-integral values cannot be cast to {dtype}")
    info = np.iinfo(dtype)
    low, high = values.min(), values.max()
    if low < info.min or high > info.max:
        raise MessageRejected("range", f"values in [{low}, {high}] do not fit {dtype} [{info.min}, {info.max}]")
    try:
        with np.errstate(invalid="raise"):
            return values.astype(dtype)
    except FloatingPointError as error:  # floats just past the int64 edge compare equal to it
        raise MessageRejected("range", f"values do not fit {dtype}") from error


#: Doubles of this magnitude or more round to infinity as float32 (half an ulp above float32's largest).
FLOAT32_OVERFLOW = 2.0**128 - 2.0**103


def float32_fields(values: dict[str, float], fields: Sequence[str], what: str) -> np.ndarray:
    """``values[name]`` for each of ``fields``, in order, as a float32 vector.

    Rejects NaN/inf (``"nan"``, naming the fields) and values that would become infinities as float32
    (``"range"``). Checked in Python, one numpy call in all: a message's few fields are converted on
    every message, where each numpy call costs tens of microseconds after an idle gap.
    """
    out = [values[name] for name in fields]
    bad = [name for name, value in zip(fields, out, strict=True) if not math.isfinite(value)]
    if bad:
        raise MessageRejected("nan", f"{what} field(s) {bad} are not finite")
    huge = [name for name, value in zip(fields, out, strict=True) if abs(value) >= FLOAT32_OVERFLOW]
    if huge:
        raise MessageRejected("range", f"{what} field(s) {huge} overflow float32")
    return np.array(out, dtype=np.float32)


def require_finite(values: np.ndarray, what: str) -> None:
    """Reject float ``values`` holding NaN or infinity (``"nan"``); other dtypes always pass."""
    if values.dtype.kind != "f":
        return
    if values.size <= _SMALL and values.itemsize <= 8:
        # A vector state is checked on every message: a Python loop is ~5x faster than a ufunc call here.
        finite = all(map(math.isfinite, values.ravel().tolist()))
    else:
        finite = bool(np.isfinite(values).all())
    if not finite:
        bad = np.flatnonzero(~np.isfinite(values))
        raise MessageRejected("nan", f"{what} has {bad.size} non-finite values (first at flat index {bad[0]})")


def number_view(data: Any, typecode: str, what: str) -> np.ndarray:
    """A message's number array as a 1-D numpy view, no copy; ``"dtype"`` unless of ``typecode``'s type.

    rclpy's generated classes hold ``array.array(typecode)``; messages decoded from bytes
    (:mod:`msg_adapters.serialized`) hold a 1-D ndarray of the same element type.
    """
    if isinstance(data, array.array) and data.typecode == typecode:
        return np.frombuffer(data, dtype=typecode)
    if isinstance(data, np.ndarray) and data.ndim == 1 and data.dtype == np.dtype(typecode):
        return data
    raise MessageRejected(
        "dtype", f"{what} must be array.array({typecode!r}) (decoded: a 1-D {np.dtype(typecode)} array)"
    )


def _element_type(msg_type: type) -> tuple[str, np.dtype]:
    try:
        return _ELEMENTS_BY_NAME[ros_type_name(msg_type)]
    except KeyError:
        raise MessageRejected("type", f"not a supported numeric MultiArray message: {msg_type.__name__}") from None


def _axis_labels(labels: Sequence[str] | None, ndim: int) -> list[str]:
    if labels is None:
        return [""] * ndim
    if isinstance(labels, str) or len(labels) != ndim or not all(isinstance(label, str) for label in labels):
        raise MessageRejected("layout", f"labels must be {ndim} strings (one per axis), got {labels!r}")
    return list(labels)


def _dimensions(shape: tuple[int, ...], labels: list[str]) -> list[MultiArrayDimension]:
    strides = [math.prod(shape[axis:]) for axis in range(len(shape))]
    if strides and strides[0] > _UINT32_MAX:
        raise MessageRejected("size", f"{strides[0]} elements exceed the uint32 sizes of MultiArrayLayout")
    return [
        MultiArrayDimension(label=label, size=int(size), stride=int(stride))
        for label, size, stride in zip(labels, shape, strides, strict=True)
    ]


def _shaped(flat: np.ndarray, layout: MultiArrayLayout, expected_shape: Sequence[int] | None) -> np.ndarray:
    offset = layout.data_offset
    if not isinstance(offset, int) or not 0 <= offset <= flat.size:
        raise MessageRejected("layout", f"data_offset {offset!r} outside data of length {flat.size}")
    dims = list(layout.dim)
    sizes = tuple(dim.size for dim in dims)
    strides = tuple(dim.stride for dim in dims)
    if not all(isinstance(value, int) and value >= 0 for value in sizes + strides):
        raise MessageRejected("layout", f"dim sizes and strides must be non-negative integers: {sizes} {strides}")
    values = flat[offset:]
    if dims:
        total = math.prod(sizes)
        if total != values.size:
            raise MessageRejected(
                "layout", f"dims {sizes} describe {total} elements but data holds {values.size} after the offset"
            )
        # All-zero strides are accepted as "not filled in" (common in hand-built messages); any other
        # strides must be dense row-major, since padded layouts would be misread as dense.
        dense = tuple(math.prod(sizes[axis:]) for axis in range(len(sizes)))
        if any(strides) and strides != dense:
            raise MessageRejected("layout", f"strides {strides} are not dense row-major {dense} for sizes {sizes}")
        values = values.reshape(sizes)
    if expected_shape is None:
        return values
    expected = tuple(int(size) for size in expected_shape)
    if not dims and values.size == math.prod(expected):
        values = values.reshape(expected)
    if values.shape != expected:
        raise MessageRejected("size", f"expected shape {expected}, got {values.shape}")
    return values
