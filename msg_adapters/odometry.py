"""nav_msgs/Odometry <-> numpy: chosen pose and twist fields by name, and planar odometry for simulators.

Field names (:data:`FIELDS`)
    Pose (``pose.pose``): ``x``, ``y``, ``z``; orientation as ``roll``, ``pitch``, ``yaw`` (ZYX
    Euler angles in radians, as tf2's ``getRPY``), ``cos_yaw`` and ``sin_yaw`` (a yaw without the
    jump at ±π, easier for a network) or the quaternion ``qx``, ``qy``, ``qz``, ``qw``.
    Twist (``twist.twist``, in ``child_frame_id``): ``vx``, ``vy``, ``vz`` (m/s) and ``vroll``,
    ``vpitch``, ``vyaw`` (rad/s about x, y, z). The same names mean the same quantities in
    :mod:`msg_adapters.imu`. Covariances are ignored.

An :class:`OdometryAdapter` is built once from configuration (an unknown name is a
``ValueError`` then, not a rejection per message) and returns its fields in the configured order.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence

import numpy as np
from geometry_msgs.msg import Quaternion
from nav_msgs.msg import Odometry
from std_msgs.msg import Header

from msg_adapters.arrays import float32_fields
from msg_adapters.errors import MessageRejected, require_type

#: Orientation as Euler angles (and yaw as a unit vector), shared with :mod:`msg_adapters.imu`.
ORIENTATION_FIELDS = ("roll", "pitch", "yaw", "cos_yaw", "sin_yaw")
#: Orientation as the quaternion's components.
QUATERNION_FIELDS = ("qx", "qy", "qz", "qw")
#: Angular velocity about x, y, z.
ANGULAR_VELOCITY_FIELDS = ("vroll", "vpitch", "vyaw")

#: Every field an :class:`OdometryAdapter` can pick, in a canonical order.
FIELDS = ("x", "y", "z", *ORIENTATION_FIELDS, *QUATERNION_FIELDS, "vx", "vy", "vz", *ANGULAR_VELOCITY_FIELDS)


def euler_from_quaternion(x: float, y: float, z: float, w: float) -> tuple[float, float, float]:
    """``(roll, pitch, yaw)`` of a quaternion (normalised first); rejects a zero or non-finite one.

    Non-finite components are ``"nan"``; a norm below 1e-9 has no orientation (``"range"``).
    """
    if not all(math.isfinite(value) for value in (x, y, z, w)):
        raise MessageRejected("nan", f"quaternion has non-finite components ({x}, {y}, {z}, {w})")
    norm = math.sqrt(x * x + y * y + z * z + w * w)
    if norm < 1e-9:
        raise MessageRejected("range", "quaternion has zero norm: no orientation")
    x, y, z, w = x / norm, y / norm, z / norm, w / norm
    roll = math.atan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
    pitch = math.asin(max(-1.0, min(1.0, 2.0 * (w * y - z * x))))
    yaw = math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    return roll, pitch, yaw


def quaternion_from_yaw(yaw: float) -> Quaternion:
    """The quaternion of a rotation by ``yaw`` about z."""
    return Quaternion(x=0.0, y=0.0, z=math.sin(yaw / 2.0), w=math.cos(yaw / 2.0))


def oriented_values(quaternion: Quaternion, fields: Sequence[str]) -> dict[str, float]:
    """The orientation ``fields`` (any of roll … sin_yaw, qx … qw) of ``quaternion``, by name."""
    q = (quaternion.x, quaternion.y, quaternion.z, quaternion.w)
    values = dict(zip(QUATERNION_FIELDS, q, strict=True))
    if any(name in ORIENTATION_FIELDS for name in fields):
        roll, pitch, yaw = euler_from_quaternion(*q)
        values.update(roll=roll, pitch=pitch, yaw=yaw, cos_yaw=math.cos(yaw), sin_yaw=math.sin(yaw))
    return {name: values[name] for name in fields if name in values}


def check_fields(fields: Sequence[str], known: Sequence[str], what: str) -> tuple[str, ...]:
    """``fields`` as a tuple, or a ``ValueError`` for an empty list, unknown or repeated names."""
    if isinstance(fields, str) or not isinstance(fields, Sequence) or not fields:
        raise ValueError(f"{what} fields must be a non-empty list of names from {list(known)}, got {fields!r}")
    unknown = [name for name in fields if name not in known]
    if unknown:
        raise ValueError(f"unknown {what} field(s) {unknown}; known: {list(known)}")
    if len(set(fields)) != len(fields):
        raise ValueError(f"{what} fields repeat a name: {list(fields)}")
    return tuple(fields)


class OdometryAdapter:
    """Picks named pose/twist fields of an Odometry message into a float32 vector (names in :data:`FIELDS`)."""

    msg_type = Odometry

    def __init__(self, fields: Sequence[str]) -> None:
        self.fields = check_fields(fields, FIELDS, "Odometry")
        self._orientation = [name for name in self.fields if name in ORIENTATION_FIELDS + QUATERNION_FIELDS]
        self._direct = [name for name in self.fields if name not in self._orientation]
        self._getters: dict[str, Callable[[Odometry], float]] = {
            "x": lambda msg: msg.pose.pose.position.x,
            "y": lambda msg: msg.pose.pose.position.y,
            "z": lambda msg: msg.pose.pose.position.z,
            "vx": lambda msg: msg.twist.twist.linear.x,
            "vy": lambda msg: msg.twist.twist.linear.y,
            "vz": lambda msg: msg.twist.twist.linear.z,
            "vroll": lambda msg: msg.twist.twist.angular.x,
            "vpitch": lambda msg: msg.twist.twist.angular.y,
            "vyaw": lambda msg: msg.twist.twist.angular.z,
        }

    @property
    def size(self) -> int:
        """Length of :meth:`to_array`'s result."""
        return len(self.fields)

    def to_array(self, msg: Odometry) -> np.ndarray:
        """The configured fields as float32.

        Rejects NaN/inf (``"nan"``), a zero quaternion and values beyond float32 (``"range"``: they
        would become infinities in the state vector).
        """
        require_type(msg, Odometry)
        values = oriented_values(msg.pose.pose.orientation, self._orientation) if self._orientation else {}
        for name in self._direct:
            values[name] = self._getters[name](msg)
        return float32_fields(values, self.fields, "Odometry")


def from_planar_pose(
    x: float,
    y: float,
    yaw: float,
    linear_x: float = 0.0,
    angular_z: float = 0.0,
    *,
    header: Header | None = None,
    child_frame_id: str = "base_link",
) -> Odometry:
    """Odometry of a robot on the plane: pose (x, y, yaw) and body twist (linear_x, angular_z).

    Rejects non-finite values (``"nan"``), since a NaN pose would poison every consumer.
    """
    if header is not None and not isinstance(header, Header):
        raise MessageRejected("type", f"header must be a std_msgs/Header, got {type(header).__name__}")
    if not all(math.isfinite(value) for value in (x, y, yaw, linear_x, angular_z)):
        raise MessageRejected("nan", f"planar odometry must be finite: {(x, y, yaw, linear_x, angular_z)}")
    msg = Odometry(header=Header() if header is None else header, child_frame_id=child_frame_id)
    msg.pose.pose.position.x = float(x)
    msg.pose.pose.position.y = float(y)
    msg.pose.pose.orientation = quaternion_from_yaw(float(yaw))
    msg.twist.twist.linear.x = float(linear_x)
    msg.twist.twist.angular.z = float(angular_z)
    return msg
