"""sensor_msgs/LaserScan <-> numpy: obstacle-distance features for the agent, scans for simulators.

Special values (REP 117)
    ``+inf`` means no return within ``range_max`` and reads as ``range_max``; ``-inf`` means an
    object closer than ``range_min`` and reads as ``range_min``. ``NaN`` is an invalid measurement
    (no information at all); it reads as ``range_max``, i.e. "nothing seen", because any other
    value would invent an obstacle, and min-pooling lets any valid beam in the same sector override
    it. Finite values outside ``[range_min, range_max]`` are clipped into it.

Downsampling (:func:`to_array`)
    The cleaned beams are cut into ``num_beams`` sectors of (nearly) equal beam count, in index
    order, and each sector keeps its *minimum*: for obstacle distance the nearest return is the one
    that matters, and averaging would let a thin pole between free beams vanish. Sectors are by
    index, so a scanner is assumed to keep its field of view from one message to the next (the beam
    count may vary, as it does on some spinning lidars). The result is divided by ``range_max``, so
    it lies in ``[range_min / range_max, 1]``.

Speed
    ``ranges`` is read with ``np.frombuffer`` (no copy of the message). :func:`to_array` cleans only the
    sector minima (the same values: see the comment there), four numpy calls per scan, each of which costs
    tens of microseconds after an idle gap; :func:`clean_ranges` copies every beam once.
    :func:`from_ranges` assigns ``array.array('f', ...)``, which the generated setter keeps.
"""

from __future__ import annotations

import array
import functools
import math

import numpy as np
import numpy.typing as npt
from sensor_msgs.msg import LaserScan
from std_msgs.msg import Header

from msg_adapters.arrays import number_view, numeric_array
from msg_adapters.errors import MessageRejected, require_type


def to_array(msg: LaserScan, num_beams: int) -> np.ndarray:
    """``num_beams`` float32 sector minima of the cleaned ranges, divided by ``range_max``.

    Rejects a scan with no beams, fewer beams than ``num_beams`` or a ``num_beams`` below 1
    (``"size"``) and inconsistent range limits (``"layout"``).
    """
    if isinstance(num_beams, bool) or not isinstance(num_beams, (int, np.integer)) or num_beams < 1:
        raise MessageRejected("size", f"num_beams must be a positive integer, got {num_beams!r}")
    raw, range_min, range_max = _checked_ranges(msg)
    if raw.size < num_beams:
        raise MessageRejected("size", f"scan has {raw.size} beams, fewer than the {num_beams} asked for")
    # The minimum of clipped beams is the clipped minimum, so only the sector minima are cleaned: fmin skips
    # NaN (any valid beam in the sector wins), a sector of NaN only stays NaN and fmin with range_max turns
    # it (and +inf) into range_max; fmax turns -inf into range_min. Same values as cleaning every beam first.
    sectors = np.fmin.reduceat(raw, _sector_starts(raw.size, int(num_beams)))
    np.fmin(sectors, np.float32(range_max), out=sectors)
    np.fmax(sectors, np.float32(range_min), out=sectors)
    sectors /= np.float32(range_max)
    return sectors


@functools.lru_cache(maxsize=64)
def _sector_starts(size: int, num_beams: int) -> np.ndarray:
    """First beam index of each of ``num_beams`` sectors of a ``size``-beam scan (strictly increasing)."""
    starts = np.arange(num_beams, dtype=np.intp) * size // num_beams
    starts.setflags(write=False)
    return starts


def min_range(msg: LaserScan) -> float:
    """The nearest cleaned range in metres (``range_min`` if any beam reads ``-inf``), for catastrophe rules.

    An all-NaN or all-``+inf`` scan gives ``range_max``: nothing was seen. Rejects an empty scan
    (``"size"``) and inconsistent range limits (``"layout"``).
    """
    return float(clean_ranges(msg).min())


def clean_ranges(msg: LaserScan) -> np.ndarray:
    """All beams in metres as a new float32 array, special values replaced as the module docstring says."""
    raw, range_min, range_max = _checked_ranges(msg)
    cleaned = np.nan_to_num(raw, nan=range_max, posinf=range_max, neginf=range_min)
    np.clip(cleaned, np.float32(range_min), np.float32(range_max), out=cleaned)
    return cleaned


def from_ranges(
    ranges: npt.ArrayLike,
    *,
    angle_min: float,
    angle_increment: float,
    range_min: float,
    range_max: float,
    header: Header | None = None,
    scan_time: float = 0.0,
) -> LaserScan:
    """Pack 1-D ``ranges`` (metres; ``inf``/``NaN`` allowed, they carry REP 117 meanings) into a LaserScan.

    ``angle_max`` is ``angle_min + (n - 1) * angle_increment``. Rejects a shape other than 1-D or
    an empty scan (``"size"``) and limits that are not ``0 <= range_min <= range_max``, finite and
    positive (``"layout"``).
    """
    if header is not None and not isinstance(header, Header):
        raise MessageRejected("type", f"header must be a std_msgs/Header, got {type(header).__name__}")
    values = numeric_array(ranges)
    if values.ndim != 1 or values.size == 0:
        raise MessageRejected("size", f"ranges must be a non-empty 1-D array, got shape {values.shape}")
    msg = LaserScan(
        header=Header() if header is None else header,
        angle_min=float(angle_min),
        angle_max=float(angle_min + (values.size - 1) * angle_increment),
        angle_increment=float(angle_increment),
        scan_time=float(scan_time),
        range_min=float(range_min),
        range_max=float(range_max),
    )
    _range_limits(msg)
    msg.ranges = array.array("f", values.astype(np.float32, copy=False).tobytes())
    return msg


class LaserScanAdapter:
    """A scan as ``num_beams`` normalised sector minima (:func:`to_array`), for composite states."""

    msg_type = LaserScan

    def __init__(self, num_beams: int) -> None:
        if isinstance(num_beams, bool) or not isinstance(num_beams, int) or num_beams < 1:
            raise ValueError(f"num_beams must be a positive integer, got {num_beams!r}")
        self.num_beams = num_beams

    @property
    def size(self) -> int:
        """Length of :meth:`to_array`'s result."""
        return self.num_beams

    def to_array(self, msg: LaserScan) -> np.ndarray:
        """See :func:`to_array`."""
        return to_array(msg, self.num_beams)


def _checked_ranges(msg: LaserScan) -> tuple[np.ndarray, float, float]:
    """``msg.ranges`` as a read-only float32 view (no copy), ``range_min``, ``range_max``; rejects another
    type, inconsistent limits, another encoding or an empty scan."""
    require_type(msg, LaserScan)
    range_min, range_max = _range_limits(msg)
    raw = number_view(msg.ranges, "f", "LaserScan.ranges")
    if raw.size == 0:
        raise MessageRejected("size", "empty scan (no ranges)")
    return raw, range_min, range_max


def _range_limits(msg: LaserScan) -> tuple[float, float]:
    range_min, range_max = msg.range_min, msg.range_max
    if not (math.isfinite(range_min) and math.isfinite(range_max) and 0.0 <= range_min <= range_max and range_max > 0):
        raise MessageRejected(
            "layout",
            f"range limits must satisfy 0 <= range_min <= range_max, finite, range_max > 0: [{range_min}, {range_max}]",
        )
    return float(range_min), float(range_max)
