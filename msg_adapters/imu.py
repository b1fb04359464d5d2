"""sensor_msgs/Imu -> numpy: orientation, angular velocity and linear acceleration fields by name.

Field names (:data:`FIELDS`, shared with :mod:`msg_adapters.odometry`)
    Orientation: ``roll``, ``pitch``, ``yaw``, ``cos_yaw``, ``sin_yaw`` or the quaternion ``qx`` …
    ``qw``; angular velocity ``vroll``, ``vpitch``, ``vyaw`` (rad/s about x, y, z); linear
    acceleration ``ax``, ``ay``, ``az`` (m/s², gravity included, as the message carries it).

Missing estimates (REP 145)
    A driver sets ``covariance[0] = -1`` for a quantity it does not provide (e.g. orientation on a
    bare gyro/accelerometer). Asking for such a quantity is rejected (``"layout"``, naming it)
    rather than zero-filled: zeros would read as "level and still", a plausible state the agent
    could not tell from a real one. Configure only the fields your IMU provides; the fields of
    other groups are still read from such messages.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from sensor_msgs.msg import Imu

from msg_adapters.arrays import float32_fields
from msg_adapters.errors import MessageRejected, require_type
from msg_adapters.odometry import (
    ANGULAR_VELOCITY_FIELDS,
    ORIENTATION_FIELDS,
    QUATERNION_FIELDS,
    check_fields,
    oriented_values,
)

_ACCELERATION_FIELDS = ("ax", "ay", "az")

#: Every field an :class:`ImuAdapter` can pick.
FIELDS = (*ORIENTATION_FIELDS, *QUATERNION_FIELDS, *ANGULAR_VELOCITY_FIELDS, *_ACCELERATION_FIELDS)

# Which covariance tells whether a group is provided, and the vector it reads.
_GROUPS = {
    "orientation": (ORIENTATION_FIELDS + QUATERNION_FIELDS, "orientation_covariance"),
    "angular_velocity": (ANGULAR_VELOCITY_FIELDS, "angular_velocity_covariance"),
    "linear_acceleration": (_ACCELERATION_FIELDS, "linear_acceleration_covariance"),
}


class ImuAdapter:
    """Picks named fields of an Imu message into a float32 vector (names in :data:`FIELDS`)."""

    msg_type = Imu

    def __init__(self, fields: Sequence[str]) -> None:
        self.fields = check_fields(fields, FIELDS, "Imu")
        self._groups = [group for group, (names, _) in _GROUPS.items() if any(f in names for f in self.fields)]

    @property
    def size(self) -> int:
        """Length of :meth:`to_array`'s result."""
        return len(self.fields)

    def to_array(self, msg: Imu) -> np.ndarray:
        """The configured fields as float32.

        Rejects a requested quantity the message marks as not provided (``"layout"``), NaN/inf
        (``"nan"``), a zero orientation quaternion and values beyond float32 (``"range"``).
        """
        require_type(msg, Imu)
        values: dict[str, float] = {}
        for group in self._groups:
            names, covariance = _GROUPS[group]
            if getattr(msg, covariance)[0] == -1.0:
                raise MessageRejected("layout", f"Imu provides no {group} ({covariance}[0] == -1, REP 145)")
            if group == "orientation":
                values.update(oriented_values(msg.orientation, self.fields))
            else:
                vector = getattr(msg, group)
                values.update(zip(names, (vector.x, vector.y, vector.z), strict=True))
        return float32_fields(values, self.fields, "Imu")
