"""The durable danger log: entries survive a torn write, foreign files are refused."""

import numpy as np
import pytest

from fear_ros.core.checkpoint import CheckpointError
from fear_ros.core.danger_log import DangerLog


def windows(count: int, size: int = 3) -> list[np.ndarray]:
    return [np.arange(size * 2, dtype=np.float32).reshape(size, 2) + 100 * i for i in range(count)]


def write_log(path, entries: list[np.ndarray]) -> list[np.ndarray]:
    """Open (keeping what is there), append `entries`, close; return what the open read back."""
    log = DangerLog(path, (2,), "float32")
    existing = log.open(keep_existing=True)
    for window in entries:
        log.append(window)
    log.close()
    return existing


def test_entries_read_back_in_order(tmp_path):
    assert write_log(tmp_path / "d.bin", windows(4)) == []
    read = DangerLog(tmp_path / "d.bin", (2,), "float32").read()
    assert len(read) == 4
    for got, expected in zip(read, windows(4), strict=True):
        np.testing.assert_array_equal(got, expected)


def test_torn_last_entry_is_dropped_and_cut_off(tmp_path):
    path = tmp_path / "d.bin"
    write_log(path, windows(3))
    whole = path.read_bytes()
    path.write_bytes(whole[:-5])  # a kill in the middle of the third append
    reopened = DangerLog(path, (2,), "float32")
    assert len(reopened.open(keep_existing=True)) == 2
    assert reopened.torn_bytes > 0
    reopened.append(windows(1)[0] + 7)  # appending after the cut gives a clean log again
    reopened.close()
    read = DangerLog(path, (2,), "float32").read()
    assert len(read) == 3
    np.testing.assert_array_equal(read[2], windows(1)[0] + 7)


def test_corrupt_entry_ends_the_valid_part(tmp_path):
    path = tmp_path / "d.bin"
    write_log(path, windows(3))
    data = bytearray(path.read_bytes())
    data[-3] ^= 0xFF  # a flipped bit in the last payload: its CRC no longer matches
    path.write_bytes(bytes(data))
    assert len(DangerLog(path, (2,), "float32").read()) == 2


def test_other_shape_or_foreign_file_is_refused(tmp_path):
    path = tmp_path / "d.bin"
    write_log(path, windows(1))
    with pytest.raises(CheckpointError, match="another shape"):
        DangerLog(path, (3,), "float32").read()
    (tmp_path / "junk.bin").write_bytes(b"hello world")
    with pytest.raises(CheckpointError, match="not a fear_ros danger log"):
        DangerLog(tmp_path / "junk.bin", (2,), "float32").read()


def test_fresh_start_moves_the_previous_log_aside(tmp_path):
    path = tmp_path / "d.bin"
    write_log(path, windows(1))
    fresh = DangerLog(path, (2,), "float32")
    assert fresh.open(keep_existing=False) == []
    fresh.close()
    assert len(DangerLog(tmp_path / "d.bin.prev", (2,), "float32").read()) == 1
