"""msg_adapters.laser on real LaserScan messages: REP 117 special values, min-pooling, normalisation, sizes."""

from __future__ import annotations

import array
import math
from collections.abc import Callable

import numpy as np
import pytest
from rclpy.serialization import deserialize_message, serialize_message
from sensor_msgs.msg import LaserScan
from std_msgs.msg import Header

from msg_adapters import MessageRejected
from msg_adapters.laser import LaserScanAdapter, clean_ranges, from_ranges, min_range, to_array

INF, NAN = math.inf, math.nan


def rejected_kind(call: Callable[..., object], *args: object, **kwargs: object) -> str:
    with pytest.raises(MessageRejected) as caught:
        call(*args, **kwargs)
    return caught.value.kind


def scan(ranges: list[float], range_min: float = 0.1, range_max: float = 4.0) -> LaserScan:
    """A scan as a subscriber receives it (serialised and back)."""
    msg = LaserScan(range_min=range_min, range_max=range_max, angle_min=-1.0, angle_increment=0.1)
    msg.ranges = array.array("f", ranges)
    return deserialize_message(serialize_message(msg), LaserScan)


def test_special_values_follow_rep_117_and_out_of_range_values_are_clipped() -> None:
    msg = scan([1.0, INF, -INF, NAN, 0.05, 9.0, 2.0, 4.0])
    np.testing.assert_allclose(clean_ranges(msg), [1.0, 4.0, 0.1, 4.0, 0.1, 4.0, 2.0, 4.0], rtol=1e-6)
    # No downsampling: values / range_max.
    np.testing.assert_allclose(to_array(msg, 8), [0.25, 1.0, 0.025, 1.0, 0.025, 1.0, 0.5, 1.0], rtol=1e-6)


def test_sectors_keep_their_nearest_return() -> None:
    # 8 beams -> 4 sectors of 2; a thin obstacle at 0.8 m in one beam is not averaged away.
    msg = scan([4.0, 0.8, 3.0, 2.0, INF, INF, NAN, 1.0])
    result = to_array(msg, 4)
    assert result.dtype == np.float32 and result.shape == (4,)
    np.testing.assert_allclose(result, [0.2, 0.5, 1.0, 0.25], rtol=1e-6)


def test_uneven_sectors_cover_every_beam_once() -> None:
    # 10 beams -> 3 sectors starting at beams 0, 3, 6 (sizes 3, 3, 4).
    ranges = [3.0, 3.0, 1.0, 2.0, 3.0, 3.0, 3.0, 3.0, 3.0, 0.5]
    np.testing.assert_allclose(to_array(scan(ranges), 3) * 4.0, [1.0, 2.0, 0.5], rtol=1e-6)


def test_a_valid_beam_overrides_nan_in_its_sector() -> None:
    np.testing.assert_allclose(to_array(scan([NAN, 1.0, NAN, NAN]), 2), [0.25, 1.0], rtol=1e-6)


def test_sector_minima_equal_cleaning_every_beam_first() -> None:
    # to_array cleans only the sector minima; the reference cleans every beam, then takes the minima.
    rng = np.random.default_rng(0)
    specials = np.array([INF, -INF, NAN, 0.01, 50.0], dtype=np.float32)
    for _ in range(300):
        size = int(rng.integers(1, 400))
        ranges = rng.uniform(0.0, 6.0, size).astype(np.float32)
        hit = rng.random(size) < rng.choice([0.0, 0.3, 0.9, 1.0])
        ranges[hit] = rng.choice(specials, int(hit.sum()))
        msg = scan(ranges.tolist(), range_min=float(rng.uniform(0.0, 0.5)), range_max=float(rng.uniform(1.0, 8.0)))
        num_beams = int(rng.integers(1, size + 1))
        starts = np.arange(num_beams) * size // num_beams
        expected = np.minimum.reduceat(clean_ranges(msg), starts) / np.float32(msg.range_max)
        np.testing.assert_array_equal(to_array(msg, num_beams), expected)


def test_min_range_for_catastrophe_rules() -> None:
    assert min_range(scan([1.0, 0.3, INF, NAN])) == pytest.approx(0.3)
    assert min_range(scan([1.0, -INF])) == pytest.approx(0.1)  # too close: range_min
    assert min_range(scan([NAN, INF, NAN])) == pytest.approx(4.0)  # nothing seen
    assert rejected_kind(min_range, scan([])) == "size"


def test_empty_scan_wrong_beam_counts_and_bad_limits_are_rejected() -> None:
    assert rejected_kind(to_array, scan([]), 4) == "size"
    assert rejected_kind(to_array, scan([1.0, 2.0]), 4) == "size"  # fewer beams than sectors
    assert rejected_kind(to_array, scan([1.0, 2.0]), 0) == "size"
    assert rejected_kind(to_array, scan([1.0]), True) == "size"
    assert rejected_kind(to_array, scan([1.0], range_min=2.0, range_max=1.0), 1) == "layout"
    assert rejected_kind(to_array, scan([1.0], range_min=0.0, range_max=0.0), 1) == "layout"
    assert rejected_kind(to_array, scan([1.0], range_max=INF), 1) == "layout"
    assert rejected_kind(to_array, Header(), 1) == "type"


def test_from_ranges_keeps_special_values_and_metadata() -> None:
    header = Header(frame_id="base_scan")
    msg = from_ranges(
        np.array([1.0, INF, NAN]), angle_min=-0.5, angle_increment=0.5, range_min=0.1, range_max=4.0, header=header
    )
    received = deserialize_message(serialize_message(msg), LaserScan)
    assert received.angle_max == pytest.approx(0.5) and received.header.frame_id == "base_scan"
    values = np.frombuffer(received.ranges, dtype=np.float32)
    assert values[0] == 1.0 and values[1] == INF and math.isnan(values[2])
    assert rejected_kind(from_ranges, [], angle_min=0, angle_increment=1, range_min=0, range_max=1) == "size"
    assert rejected_kind(from_ranges, [[1.0]], angle_min=0, angle_increment=1, range_min=0, range_max=1) == "size"
    assert rejected_kind(from_ranges, [1.0], angle_min=0, angle_increment=1, range_min=2, range_max=1) == "layout"


def test_adapter_object_for_composite_states() -> None:
    adapter = LaserScanAdapter(2)
    assert adapter.size == 2 and adapter.msg_type is LaserScan
    np.testing.assert_allclose(adapter.to_array(scan([2.0, 4.0, 1.0, 3.0])), [0.5, 0.25], rtol=1e-6)
    with pytest.raises(ValueError, match="num_beams"):
        LaserScanAdapter(0)


def test_reading_does_not_change_the_message() -> None:
    msg = scan([NAN, INF, 1.0])
    to_array(msg, 3)
    assert math.isnan(msg.ranges[0]) and msg.ranges[1] == INF
