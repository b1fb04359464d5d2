"""A danger score with the time of the observation it scores: ``geometry_msgs/Vector3Stamped`` on ``danger_stamped``.

``danger`` (std_msgs/Float32) has no header, so a plot of it can only use arrival time; next to it
fear_node publishes the same score stamped with the observation's time, to line it up with the scan
it came from (a bag's log time on replay). std_msgs has no stamped scalar; Vector3Stamped is a core
type every ROS install has, and Foxglove's Plot panel and rqt_plot plot a field path such as
``/danger_stamped/vector/x`` against ``header.stamp``. ``vector.x`` is F(s) in [0, 1]; ``y`` and ``z``
are 0 (reserved); ``header.frame_id`` names the record source (a robot's prefix, '' for one robot).
"""

from __future__ import annotations

import math

from builtin_interfaces.msg import Time
from geometry_msgs.msg import Vector3Stamped

from msg_adapters.errors import MessageRejected, require_type

_NS = 1_000_000_000


def stamped_danger_to_msg(score: float, stamp_ns: int, source: str = "") -> Vector3Stamped:
    """The score of an observation taken at ``stamp_ns`` (ns); a score outside [0, 1] or NaN is refused."""
    score = float(score)
    if not (math.isfinite(score) and 0.0 <= score <= 1.0):
        raise MessageRejected("range", f"a danger score is in [0, 1], got {score}")
    if not 0 <= int(stamp_ns) < 2**31 * _NS:
        raise MessageRejected("range", f"a stamp is ns in [0, 2**31 s), got {stamp_ns}")
    msg = Vector3Stamped()
    msg.header.stamp = Time(sec=int(stamp_ns) // _NS, nanosec=int(stamp_ns) % _NS)
    msg.header.frame_id = source
    msg.vector.x = score
    return msg


def stamped_danger_from_msg(msg: Vector3Stamped) -> tuple[float, int]:
    """``(score, stamp_ns)``; rejects another type (``"type"``) and a score outside [0, 1] or NaN (``"range"``)."""
    require_type(msg, Vector3Stamped)
    score = msg.vector.x
    if not (math.isfinite(score) and 0.0 <= score <= 1.0):
        raise MessageRejected("range", f"a danger score is in [0, 1], got {score}")
    return float(score), msg.header.stamp.sec * _NS + msg.header.stamp.nanosec
