"""msg_adapters.arrays on real std_msgs messages: shapes survive, bad layouts and values are refused."""

from __future__ import annotations

import array

import numpy as np
import pytest
from sensor_msgs.msg import Image
from std_msgs import msg as std_msgs

from msg_adapters import MessageRejected
from msg_adapters.arrays import (
    FLOAT32_OVERFLOW,
    flat_parameters_to_msg,
    float32_fields,
    from_array,
    msg_to_flat_parameters,
    require_finite,
    to_array,
)
from tests.messages import (
    assert_data_kept_by_checked_setter,
    assert_read_only_view_unless_copied,
    rejected_kind,
    through_rclpy,
)


@pytest.mark.parametrize("shape", [(7,), (2, 3, 4), (4, 84, 84), (0, 3), (1, 1, 1, 1)])
def test_round_trip_keeps_values_and_shape(shape: tuple[int, ...]) -> None:
    values = np.random.default_rng(0).standard_normal(shape).astype(np.float32)
    msg = from_array(values)
    result = to_array(msg)
    assert result.shape == shape
    assert result.dtype == np.float32
    np.testing.assert_array_equal(result, values)


def test_layout_records_labels_sizes_and_row_major_strides() -> None:
    msg = from_array(np.zeros((2, 3, 4)), labels=["channel", "height", "width"])
    assert [(d.label, d.size, d.stride) for d in msg.layout.dim] == [
        ("channel", 2, 24),
        ("height", 3, 12),
        ("width", 4, 4),
    ]
    assert msg.layout.data_offset == 0


def test_data_is_assigned_as_array_array_that_the_checked_setter_keeps() -> None:
    msg = from_array(np.arange(6, dtype=np.float64).reshape(2, 3))
    assert type(msg) is std_msgs.Float32MultiArray
    assert_data_kept_by_checked_setter(msg, "f")


def test_result_is_a_read_only_view_unless_copied() -> None:
    assert_read_only_view_unless_copied(from_array(np.arange(6, dtype=np.float32).reshape(2, 3)), to_array, np.float32)


def test_survives_rclpy_serialization() -> None:
    values = np.arange(24, dtype=np.float32).reshape(2, 3, 4)
    received = through_rclpy(from_array(values, labels=["a", "b", "c"]))
    np.testing.assert_array_equal(to_array(received), values)
    assert [d.label for d in received.layout.dim] == ["a", "b", "c"]


@pytest.mark.parametrize(
    ("msg_type", "dtype"),
    [
        (std_msgs.Float64MultiArray, np.float64),
        (std_msgs.Int8MultiArray, np.int8),
        (std_msgs.Int16MultiArray, np.int16),
        (std_msgs.Int32MultiArray, np.int32),
        (std_msgs.Int64MultiArray, np.int64),
        (std_msgs.UInt8MultiArray, np.uint8),
        (std_msgs.UInt16MultiArray, np.uint16),
        (std_msgs.UInt32MultiArray, np.uint32),
        (std_msgs.UInt64MultiArray, np.uint64),
    ],
)
def test_other_element_types_round_trip(msg_type: type, dtype: type) -> None:
    values = np.array([[0, 1, 2], [3, 4, 5]], dtype=dtype)
    msg = from_array(values, msg_type=msg_type)
    assert type(msg) is msg_type
    received = through_rclpy(msg)
    result = to_array(received)
    assert result.dtype == dtype
    np.testing.assert_array_equal(result, values)


def test_dims_product_must_match_data_length() -> None:
    msg = from_array(np.zeros((2, 3), dtype=np.float32))
    msg.layout.dim[0].size = 3  # 3 * 3 = 9 elements described, 6 present
    assert rejected_kind(to_array, msg) == "layout"


def test_padded_strides_are_refused_but_missing_strides_accepted() -> None:
    msg = from_array(np.zeros((2, 3), dtype=np.float32))
    msg.layout.dim[1].stride = 4
    assert rejected_kind(to_array, msg) == "layout"
    for dim in msg.layout.dim:
        dim.stride = 0
    assert to_array(msg).shape == (2, 3)


def test_data_offset_skips_leading_elements() -> None:
    msg = std_msgs.Float32MultiArray()
    msg.data = array.array("f", [99.0, 1.0, 2.0, 3.0, 4.0])
    msg.layout.data_offset = 1
    msg.layout.dim = [
        std_msgs.MultiArrayDimension(label="", size=2, stride=4),
        std_msgs.MultiArrayDimension(label="", size=2, stride=2),
    ]
    np.testing.assert_array_equal(to_array(msg), [[1.0, 2.0], [3.0, 4.0]])


def test_message_without_dims_is_flat_or_takes_the_expected_shape() -> None:
    msg = std_msgs.Float32MultiArray()
    msg.data = array.array("f", [1.0, 2.0, 3.0, 4.0, 5.0, 6.0])
    assert to_array(msg).shape == (6,)
    np.testing.assert_array_equal(to_array(msg, expected_shape=(2, 3)), [[1, 2, 3], [4, 5, 6]])
    assert rejected_kind(to_array, msg, expected_shape=(4,)) == "size"


def test_expected_shape_must_match_the_layout() -> None:
    msg = from_array(np.zeros((2, 3)))
    assert to_array(msg, expected_shape=[2, 3]).shape == (2, 3)
    assert rejected_kind(to_array, msg, expected_shape=(3, 2)) == "size"
    assert rejected_kind(to_array, msg, expected_shape=(6,)) == "size"


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_non_finite_values_are_refused_unless_allowed(bad: float) -> None:
    msg = from_array(np.array([0.0, bad, 1.0]))
    assert rejected_kind(to_array, msg) == "nan"
    assert np.isnan(to_array(msg, allow_nan=True)[1]) == np.isnan(bad)


@pytest.mark.parametrize("size", [1, 4, 64, 65, 10_000])  # both sides of the small-array fast path
@pytest.mark.parametrize("dtype", ["float16", "float32", "float64"])
def test_require_finite_finds_one_bad_value_anywhere(size: int, dtype: str) -> None:
    rng = np.random.default_rng(size)
    values = rng.normal(size=size).astype(dtype)
    require_finite(values, "state")
    require_finite(values.reshape(1, size, 1), "state")
    for bad in (np.nan, np.inf, -np.inf):
        poisoned = values.copy()
        poisoned[rng.integers(size)] = bad
        assert rejected_kind(require_finite, poisoned, "state") == "nan"
        assert rejected_kind(require_finite, poisoned.reshape(size, 1), "state") == "nan"
    require_finite(np.array([2**62], np.int64), "state")  # integers are finite by construction


def test_casts_that_change_values_are_refused() -> None:
    assert rejected_kind(from_array, np.array([256]), msg_type=std_msgs.UInt8MultiArray) == "range"
    assert rejected_kind(from_array, np.array([-1]), msg_type=std_msgs.UInt32MultiArray) == "range"
    assert rejected_kind(from_array, np.array([1.5]), msg_type=std_msgs.Int32MultiArray) == "dtype"
    assert rejected_kind(from_array, np.array([np.nan]), msg_type=std_msgs.Int64MultiArray) == "nan"
    assert rejected_kind(from_array, np.array([2.0**63]), msg_type=std_msgs.Int64MultiArray) == "range"
    assert rejected_kind(from_array, np.array([1e300]), msg_type=std_msgs.Float32MultiArray) == "range"
    np.testing.assert_array_equal(
        to_array(from_array(np.array([3.0, 255.0]), msg_type=std_msgs.UInt8MultiArray)), [3, 255]
    )


def test_bad_inputs_raise_only_message_rejected() -> None:
    assert rejected_kind(from_array, np.array(["a", "b"])) == "dtype"
    assert rejected_kind(from_array, [[1.0, 2.0], [3.0]]) == "dtype"
    assert rejected_kind(from_array, np.zeros((2, 2)), labels=["only one"]) == "layout"
    assert rejected_kind(from_array, np.zeros(2), labels="x") == "layout"
    assert rejected_kind(from_array, np.zeros(2), msg_type=std_msgs.ByteMultiArray) == "type"
    assert rejected_kind(to_array, Image()) == "type"
    assert rejected_kind(to_array, std_msgs.ByteMultiArray()) == "type"


def test_snapshot_round_trip_and_label_format() -> None:
    vector = np.linspace(-1.0, 1.0, 10, dtype=np.float32)
    msg = flat_parameters_to_msg(vector, step=1200, fingerprint="0a1b2c3d4e5f")
    assert isinstance(msg, std_msgs.Float32MultiArray)
    assert [(d.label, d.size, d.stride) for d in msg.layout.dim] == [
        ("fear_parameters step=1200 fingerprint=0a1b2c3d4e5f", 10, 10)
    ]
    received = through_rclpy(msg)
    parameters, step = msg_to_flat_parameters(received, expected_size=10, fingerprint="0a1b2c3d4e5f")
    assert step == 1200
    np.testing.assert_array_equal(parameters, vector)
    assert parameters.flags.writeable  # owned: it is loaded into a model with torch.from_numpy


def test_snapshot_of_another_network_is_refused() -> None:
    msg = flat_parameters_to_msg(np.zeros(10, dtype=np.float32), step=5, fingerprint="abc")
    assert rejected_kind(msg_to_flat_parameters, msg, 10, "abd") == "fingerprint"
    assert rejected_kind(msg_to_flat_parameters, msg, 11, "abc") == "size"


def test_snapshot_with_broken_layout_or_values_is_refused() -> None:
    msg = flat_parameters_to_msg(np.zeros(4, dtype=np.float32), step=0, fingerprint="ff")
    msg.data = array.array("f", [0.0, np.nan, 0.0, 0.0])
    assert rejected_kind(msg_to_flat_parameters, msg, 4, "ff") == "nan"
    msg.data = array.array("f", [0.0, 0.0, 0.0])
    assert rejected_kind(msg_to_flat_parameters, msg, 4, "ff") == "layout"
    msg.layout.dim[0].label = "fear_parameters step=-1 fingerprint=ff"
    assert rejected_kind(msg_to_flat_parameters, msg, 4, "ff") == "layout"
    plain = from_array(np.zeros((2, 2), dtype=np.float32))
    assert rejected_kind(msg_to_flat_parameters, plain, 4, "ff") == "layout"
    assert rejected_kind(msg_to_flat_parameters, std_msgs.Float64MultiArray(), 4, "ff") == "type"


def test_snapshot_sender_validates_its_inputs() -> None:
    assert rejected_kind(flat_parameters_to_msg, np.array([0.0, np.inf]), 1, "ff") == "nan"
    assert rejected_kind(flat_parameters_to_msg, np.zeros((2, 2)), 1, "ff") == "size"
    assert rejected_kind(flat_parameters_to_msg, np.zeros(2), -1, "ff") == "range"
    assert rejected_kind(flat_parameters_to_msg, np.zeros(2), 1.0, "ff") == "range"
    assert rejected_kind(flat_parameters_to_msg, np.zeros(2), 1, "not hex") == "fingerprint"
    assert rejected_kind(flat_parameters_to_msg, np.zeros(2), 1, "FF") == "fingerprint"


def test_fear_model_snapshot_loads_into_a_twin() -> None:
    torch = pytest.importorskip("torch")
    from fear_ros.core.fear import FearModel

    def model(seed: int) -> FearModel:
        return FearModel((4,), "float32", [8], 1e-3, seed=seed, device=torch.device("cpu"))

    source, target = model(1), model(2)
    msg = flat_parameters_to_msg(source.flat_parameters(), step=7, fingerprint=source.fingerprint)
    parameters, step = msg_to_flat_parameters(msg, target.num_parameters, target.fingerprint)
    target.load_flat_parameters(parameters)
    np.testing.assert_array_equal(target.flat_parameters(), source.flat_parameters())
    assert step == 7


def test_float32_fields_reject_what_float32_cannot_hold_exactly_as_numpy_would() -> None:
    # The boundary is numpy's own: the largest double that does not round to inf as float32 is kept.
    below = np.nextafter(FLOAT32_OVERFLOW, 0.0)
    assert np.isfinite(np.float64(below).astype(np.float32))
    with np.errstate(over="ignore"):
        assert np.isinf(np.float64(FLOAT32_OVERFLOW).astype(np.float32))
    out = float32_fields({"a": below, "b": -1.5}, ["b", "a"], "Test")
    assert out.dtype == np.float32 and out.tolist() == [-1.5, float(np.float32(below))]
    for bad, kind in ((FLOAT32_OVERFLOW, "range"), (-FLOAT32_OVERFLOW, "range"), (np.inf, "nan"), (np.nan, "nan")):
        with pytest.raises(MessageRejected, match=r"\['a'\]") as caught:
            float32_fields({"a": bad, "b": 0.0}, ["b", "a"], "Test")
        assert caught.value.kind == kind
