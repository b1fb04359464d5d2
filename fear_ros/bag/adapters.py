"""Serialized CDR bytes from a bag -> numpy observations and catastrophe flags.

Bytes are turned into the generated ROS message classes with ``rclpy.serialization`` (no ROS
context needed), then handed to the same ``msg_adapters`` functions the live nodes use, so a bag
is validated exactly like live data:

* ``std_msgs/msg/Float32MultiArray`` and ``sensor_msgs/msg/Image`` of a fear_ros recording: as
  fear_node reads them (``msg_to_observation`` with the recorded ``env_info``);
* any numeric ``*MultiArray``: its own layout (``msg_adapters.arrays``); an ``Image``:
  channels-first (``msg_adapters.image``);
* ``sensor_msgs/msg/LaserScan``: every beam in metres, cleaned per REP 117
  (``msg_adapters.laser.clean_ranges``);
* ``nav_msgs/msg/Odometry``: the fields ``x, y, cos_yaw, sin_yaw, vx, vyaw``
  (``msg_adapters.odometry.OdometryAdapter``).

With ``options`` (a mapping, e.g. ``{"num_beams": 24}`` or ``{"fields": ["x", "vx"]}``) the
observation is decoded by the real-time robot interface's state part
(``msg_adapters.composite.StatePart``) with exactly those options, so a model learnt from a bag
sees the features a live real-time agent would compute from the same topic.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable, Mapping, Sequence
from typing import Any

import numpy as np
from rclpy.serialization import deserialize_message, serialize_message

from msg_adapters import MessageRejected, arrays, image, laser
from msg_adapters.observation import msg_to_observation
from msg_adapters.odometry import OdometryAdapter
from msg_adapters.scalars import action_from_msg, flag_from_msg
from msg_adapters.twist import from_msg as twist_from_msg
from msg_adapters.twist import from_stamped_msg as twist_from_stamped_msg

#: Decodes one deserialized message into an observation array.
ObservationDecoder = Callable[[Any], np.ndarray]

_ARRAY_TYPES = {
    f"std_msgs/msg/{name}MultiArray"
    for name in ("Float32", "Float64", "Int8", "Int16", "Int32", "Int64", "UInt8", "UInt16", "UInt32", "UInt64")
}
#: Observation message types a bag may hold.
OBSERVATION_TYPES = frozenset(
    _ARRAY_TYPES | {"sensor_msgs/msg/Image", "sensor_msgs/msg/LaserScan", "nav_msgs/msg/Odometry"}
)
#: Odometry fields of an observation when no options choose others.
ODOMETRY_FIELDS = ("x", "y", "cos_yaw", "sin_yaw", "vx", "vyaw")
#: Catastrophe flag message types a bag may hold.
FLAG_TYPES = frozenset({"std_msgs/msg/Bool"})
#: Command message types a bag may hold: a robot's velocity command, or an agent's action index.
TWIST_COMMAND_TYPES = frozenset({"geometry_msgs/msg/Twist", "geometry_msgs/msg/TwistStamped"})
ACTION_COMMAND_TYPES = frozenset({"std_msgs/msg/Int32", "std_msgs/msg/Int64"})


def message_class(msgtype: str) -> type:
    """The generated class of ``pkg/msg/Name`` (e.g. ``std_msgs/msg/Float32``)."""
    try:
        package, kind, name = msgtype.split("/")
        return getattr(importlib.import_module(f"{package}.{kind}"), name)
    except (ValueError, ImportError, AttributeError):
        raise MessageRejected("type", f"message type {msgtype!r} is not installed here") from None


def deserialize(data: bytes, msgtype: str) -> Any:
    """CDR bytes -> a message of ``msgtype``; corrupt bytes are rejected (``"layout"``)."""
    cls = message_class(msgtype)
    try:
        return deserialize_message(data, cls)
    except Exception as err:  # rclpy raises plain RuntimeError/TypeError for malformed CDR
        raise MessageRejected("layout", f"bytes are not a valid {msgtype}: {err}") from None


def serialize(msg: Any) -> bytes:
    """A message -> CDR bytes (what a publisher sends and a recorder stores)."""
    return serialize_message(msg)


def observation_decoder(
    msgtype: str,
    expected_shape: Sequence[int] | None = None,
    expected_dtype: str | None = None,
    options: Mapping[str, Any] | None = None,
) -> ObservationDecoder:
    """The decoder for observations of ``msgtype`` (rules in the module docstring).

    ``options`` selects the composite state part; a configuration it rejects raises ``ValueError``.
    """
    if options:
        from msg_adapters.composite import StatePart

        return StatePart.from_config({"topic": "observation", "type": msgtype, **options}).adapter.to_array
    if msgtype not in OBSERVATION_TYPES:
        raise MessageRejected("type", f"no observation adapter for {msgtype}; supported: {sorted(OBSERVATION_TYPES)}")
    if (
        expected_shape is not None
        and expected_dtype is not None
        and msgtype
        in (
            "std_msgs/msg/Float32MultiArray",
            "sensor_msgs/msg/Image",
        )
    ):
        shape = tuple(expected_shape)
        return lambda msg: msg_to_observation(msg, shape, expected_dtype)
    if msgtype == "sensor_msgs/msg/Image":
        return lambda msg: image.to_array(msg, channels_first=True)
    if msgtype == "sensor_msgs/msg/LaserScan":
        return laser.clean_ranges
    if msgtype == "nav_msgs/msg/Odometry":
        return OdometryAdapter(ODOMETRY_FIELDS).to_array
    return lambda msg: arrays.to_array(msg)


def flag_decoder(msgtype: str) -> Callable[[Any], bool]:
    """The decoder for catastrophe flags of ``msgtype`` (``std_msgs/msg/Bool``)."""
    if msgtype not in FLAG_TYPES:
        raise MessageRejected("type", f"a catastrophe flag must be one of {sorted(FLAG_TYPES)}, got {msgtype}")
    return flag_from_msg


def command_decoder(msgtype: str, num_actions: int = 0) -> Callable[[Any], np.ndarray | int]:
    """The decoder for executed commands of ``msgtype``: a Twist (stamped or not) -> ``[linear_x, angular_z]``,
    an Int32/Int64 action -> its index (checked against ``num_actions``); NaN twists are rejected."""
    if msgtype == "geometry_msgs/msg/Twist":
        return lambda msg: np.array(twist_from_msg(msg))
    if msgtype == "geometry_msgs/msg/TwistStamped":
        return lambda msg: np.array(twist_from_stamped_msg(msg))
    if msgtype in ACTION_COMMAND_TYPES:
        if num_actions < 1:
            raise MessageRejected("type", f"action commands ({msgtype}) need the number of actions (env_info)")
        return lambda msg: action_from_msg(msg, num_actions)
    raise MessageRejected(
        "type", f"a command must be one of {sorted(TWIST_COMMAND_TYPES | ACTION_COMMAND_TYPES)}, got {msgtype}"
    )
