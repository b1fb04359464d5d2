"""geometry_msgs/Twist <-> discrete actions: a configured table of (linear_x, angular_z) velocity commands.

A DQN agent picks an index; :meth:`TwistTable.to_msg` turns it into the ``cmd_vel`` a
differential-drive base understands (``linear.x`` in m/s, ``angular.z`` in rad/s, every other
component zero). :func:`safe_command` is the all-zero Twist sent when the agent must not act (stale
sensors, after a catastrophe). :func:`from_msg` is the robot's side: the two components it obeys
(:func:`from_stamped_msg` for a ``TwistStamped``, as Jazzy's Nav2 can publish).
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from numbers import Integral, Real

import numpy as np
from geometry_msgs.msg import Twist, TwistStamped

from msg_adapters.errors import MessageRejected, require_type


class TwistTable:
    """Maps action ``i`` to ``Twist(linear.x = actions[i][0], angular.z = actions[i][1])``."""

    def __init__(self, actions: Sequence[Sequence[float]]) -> None:
        if isinstance(actions, str) or not isinstance(actions, Sequence) or not actions:
            raise ValueError(f"a twist table is a non-empty list of [linear_x, angular_z] pairs, got {actions!r}")
        pairs = []
        for i, action in enumerate(actions):
            if (
                isinstance(action, str)
                or not isinstance(action, Sequence)
                or len(action) != 2
                or not all(isinstance(v, Real) and not isinstance(v, bool) and math.isfinite(v) for v in action)
            ):
                raise ValueError(
                    f"twist table entry {i} must be two finite numbers [linear_x, angular_z], got {action!r}"
                )
            pairs.append((float(action[0]), float(action[1])))
        self.actions: tuple[tuple[float, float], ...] = tuple(pairs)

    @classmethod
    def from_json(cls, text: str) -> TwistTable:
        """A table from a JSON list such as ``"[[0.25, 0.0], [0.15, 1.0]]"`` (a ROS string parameter)."""
        try:
            return cls(json.loads(text))
        except json.JSONDecodeError as err:
            raise ValueError(f"twist table is not valid JSON: {err}") from None

    @property
    def num_actions(self) -> int:
        """Size of the discrete action space."""
        return len(self.actions)

    def to_msg(self, index: int) -> Twist:
        """The Twist of action ``index``; rejects non-integers (``"dtype"``) and indices out of range (``"range"``)."""
        if isinstance(index, (bool, np.bool_)) or not isinstance(index, Integral):
            raise MessageRejected("dtype", f"an action is an integer, got {type(index).__name__}")
        if not 0 <= index < len(self.actions):
            raise MessageRejected("range", f"action {index} outside [0, {len(self.actions)})")
        linear_x, angular_z = self.actions[int(index)]
        msg = Twist()
        msg.linear.x = linear_x
        msg.angular.z = angular_z
        return msg


def safe_command() -> Twist:
    """The zero Twist: stop (what a base does on a ``cmd_vel`` timeout anyway)."""
    return Twist()


def from_msg(msg: Twist) -> tuple[float, float]:
    """``(linear.x, angular.z)`` of a command for a planar base; rejects NaN/inf in either (``"nan"``).

    The other four components are ignored: a differential drive cannot follow them.
    """
    require_type(msg, Twist)
    linear_x, angular_z = msg.linear.x, msg.angular.z
    if not (math.isfinite(linear_x) and math.isfinite(angular_z)):
        raise MessageRejected("nan", f"Twist command must be finite, got linear.x={linear_x}, angular.z={angular_z}")
    return float(linear_x), float(angular_z)


def check_limits(command: tuple[float, float], max_linear_x: float, max_angular_z: float, factor: float) -> None:
    """Reject (``"range"``) a command over ``factor`` times the robot's limits: garbage (a unit mix-up, a
    corrupt message), not a command to clip and learn from as if the robot had driven at full speed."""
    linear_x, angular_z = command
    if abs(linear_x) > factor * max_linear_x or abs(angular_z) > factor * max_angular_z:
        raise MessageRejected(
            "range", f"twist ({linear_x:g}, {angular_z:g}) is over {factor:g}x the limits: not a real command"
        )


def from_stamped_msg(msg: TwistStamped) -> tuple[float, float]:
    """``(linear.x, angular.z)`` of a ``TwistStamped`` command; rejected as :func:`from_msg` rejects."""
    require_type(msg, TwistStamped)
    return from_msg(msg.twist)
