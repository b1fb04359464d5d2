"""The packed step_record message: exact round trips per dtype, and every refusal on real messages."""

from __future__ import annotations

import array

import numpy as np
import pytest
from std_msgs.msg import Float32MultiArray, MultiArrayDimension, UInt8MultiArray

from fear_ros.records import StepEvent
from msg_adapters import MessageRejected
from msg_adapters.step_record import HEADER_BYTES, LABEL, msg_to_record, record_to_msg

DTYPES = ["bool", "uint8", "int8", "uint16", "int16", "uint32", "int32", "int64", "float32", "float64"]


def sample(dtype: str, shape=(3, 5)) -> np.ndarray:
    rng = np.random.default_rng(len(dtype))
    if dtype == "bool":
        return rng.random(shape) < 0.5
    if np.dtype(dtype).kind == "f":
        return rng.standard_normal(shape).astype(dtype) * 1e3
    info = np.iinfo(dtype)
    return rng.integers(info.min, info.max, size=shape, dtype=dtype, endpoint=True)


@pytest.mark.parametrize("dtype", DTYPES)
def test_round_trip_is_exact_for_every_observation_dtype(dtype):
    observation = sample(dtype)
    msg = record_to_msg(7, observation, -2.5, True, StepEvent.TERMINATED, dtype)
    assert isinstance(msg, UInt8MultiArray) and msg.layout.dim[0].label == LABEL
    step = msg_to_record(msg, observation.shape, dtype)
    assert (step.index, step.reward, step.catastrophe, step.event) == (7, -2.5, True, StepEvent.TERMINATED)
    assert step.observation.dtype == np.dtype(dtype) and np.array_equal(step.observation, observation)
    assert not step.observation.flags.writeable, "a view of the message must not be writable"


def test_an_atari_stack_travels_at_its_own_size():
    frames = np.arange(4 * 84 * 84, dtype=np.uint64).astype(np.uint8).reshape(4, 84, 84)
    msg = record_to_msg(1, frames, 0.0, False, StepEvent.RESET, "uint8")
    assert len(msg.data) == HEADER_BYTES + frames.size
    assert np.array_equal(msg_to_record(msg, (4, 84, 84), "uint8").observation, frames)


@pytest.mark.parametrize(
    ("args", "kind"),
    [
        ((0, np.zeros(2, np.float32), 0.0, False, 0, "float32"), "range"),  # indices start at 1
        ((1, np.array([np.nan, 0.0], np.float32), 0.0, False, 0, "float32"), "nan"),
        ((1, np.zeros(2, np.float32), float("inf"), False, 0, "float32"), "nan"),
        ((1, np.zeros(2, np.float32), 1e39, False, 0, "float32"), "range"),
        ((1, np.zeros(2, np.float32), 0.0, False, 9, "float32"), "range"),
        ((1, np.array([0.5, 1.0]), 0.0, False, 0, "int32"), "dtype"),  # lossy cast to the declared dtype
        ((1, np.array([300]), 0.0, False, 0, "uint8"), "range"),
    ],
)
def test_packing_refuses_what_would_poison_a_buffer(args, kind):
    with pytest.raises(MessageRejected) as error:
        record_to_msg(*args)
    assert error.value.kind == kind


def valid() -> UInt8MultiArray:
    return record_to_msg(3, np.array([1.0, 2.0], np.float32), 1.0, False, StepEvent.STEP, "float32")


def edited(offset: int, value: bytes) -> UInt8MultiArray:
    msg = valid()
    data = bytearray(msg.data)
    data[offset : offset + len(value)] = value
    msg.data = array.array("B", bytes(data))
    return msg


def with_layout(label: str = LABEL, size: int | None = None, offset: int = 0, data: bytes | None = None):
    msg = valid()
    if data is not None:
        msg.data = array.array("B", data)
    size = len(msg.data) if size is None else size
    msg.layout.dim = [MultiArrayDimension(label=label, size=size, stride=size)]
    msg.layout.data_offset = offset
    return msg


@pytest.mark.parametrize(
    ("msg", "kind"),
    [
        (Float32MultiArray(), "type"),
        (with_layout(label="fear_ros/step_record/0"), "layout"),
        (with_layout(size=5), "layout"),
        (with_layout(offset=1), "layout"),
        (with_layout(data=bytes(HEADER_BYTES + 4)), "size"),  # one float short
        (with_layout(data=bytes(3)), "size"),  # shorter than the header
        (edited(0, bytes(8)), "range"),  # index 0
        (edited(8, np.float32(np.nan).tobytes()), "nan"),
        (edited(12, bytes([2])), "range"),  # catastrophe flag
        (edited(13, bytes([4])), "range"),  # event
        (edited(HEADER_BYTES, np.float32(-np.inf).tobytes()), "nan"),
    ],
)
def test_unpacking_refuses_bad_messages_with_their_kind(msg, kind):
    with pytest.raises(MessageRejected) as error:
        msg_to_record(msg, (2,), "float32")
    assert error.value.kind == kind


def test_an_empty_layout_is_refused():
    msg = valid()
    msg.layout.dim = []
    with pytest.raises(MessageRejected, match="step_record") as error:
        msg_to_record(msg, (2,), "float32")
    assert error.value.kind == "layout"


def test_a_bool_observation_holds_only_zero_and_one():
    msg = record_to_msg(1, np.array([True, False]), 0.0, False, 0, "bool")
    data = bytearray(msg.data)
    data[HEADER_BYTES] = 7
    msg.data = array.array("B", bytes(data))
    with pytest.raises(MessageRejected) as error:
        msg_to_record(msg, (2,), "bool")
    assert error.value.kind == "dtype"
