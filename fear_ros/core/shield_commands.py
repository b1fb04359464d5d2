"""The commands a shield chooses among: planar twists or discrete actions, their candidates and distances.

A twist is a float array ``[linear_x, angular_z]`` (m/s, rad/s); a discrete action an ``np.int64``
index into the action set. Both spaces offer the same four things :class:`fear_ros.core.shield.Shield`
needs: ``safe_command``, ``as_command``, ``candidates(requested)`` (always holding an escape motion:
rotations in place, reverse) and ``distances(requested, commands)``.
"""

from __future__ import annotations

from collections.abc import Sequence
from numbers import Integral

import numpy as np


def is_escape_motion(linear_x: float, angular_z: float) -> bool:
    """A motion that does not drive forward: a rotation in place or any reverse (how a robot backs off)."""
    return linear_x < 0.0 or (linear_x == 0.0 and angular_z != 0.0)


class TwistCommands:
    """Planar twists ``[linear_x, angular_z]``; the distance is Euclidean after dividing by the limits.

    Dividing by ``max_linear_x`` and ``max_angular_z`` makes a full-speed change of either axis count the
    same, whatever the units. The safe command is the zero twist.
    """

    def __init__(
        self,
        max_linear_x: float,
        max_angular_z: float,
        scale_factors: Sequence[float],
        rotation_speed: float,
        reverse_speed: float,
    ) -> None:
        self.limits = np.array([max_linear_x, max_angular_z], np.float64)
        self.scale_factors = tuple(float(f) for f in scale_factors)
        self.rotation_speed = float(rotation_speed)
        self.reverse_speed = float(reverse_speed)
        self.safe_command = np.zeros(2)

    def as_command(self, command: object) -> np.ndarray:
        """``command`` as a float array of shape (2,); ``ValueError`` unless two finite numbers."""
        arr = np.asarray(command, dtype=np.float64)
        if arr.shape != (2,) or not np.all(np.isfinite(arr)):
            raise ValueError(f"a twist command is two finite numbers [linear_x, angular_z], got {command!r}")
        return arr

    def candidates(self, requested: np.ndarray) -> np.ndarray:
        """The request slowed by each scale factor, the rotations in place (+, -), reverse, stop, in that order.

        The order breaks exact ties (motions before stop). A row equal to the request or to an earlier row
        is dropped, so a stopped robot's candidates are the rotations and the reverse.
        """
        rows = [requested * factor for factor in self.scale_factors]
        rows += [np.array([0.0, self.rotation_speed]), np.array([0.0, -self.rotation_speed])]
        if self.reverse_speed > 0.0:
            rows.append(np.array([-self.reverse_speed, 0.0]))
        rows.append(self.safe_command)
        kept: list[np.ndarray] = []
        for row in rows:
            if not any(np.array_equal(row, seen) for seen in [requested, *kept]):
                kept.append(row)
        return np.array(kept).reshape(-1, 2)

    def distances(self, requested: np.ndarray, commands: np.ndarray) -> np.ndarray:
        return np.linalg.norm((commands - requested) / self.limits, axis=1)


class DiscreteActions:
    """A discrete action set (the ``action`` topic): every other action is a candidate.

    With a twist table the distance between two actions is the distance between their twists, each axis
    divided by the table's largest magnitude on it; without one, the shield knows nothing about how actions
    relate, so every other action is equally far (0 for the same action, 1 otherwise) and the choice among
    safe ones falls to the least dangerous. The candidate set is the action set, nothing added: whether it
    holds an escape motion is the table's business (:meth:`escape_actions` lets a node warn).
    """

    def __init__(self, num_actions: int, safe_action: int, twists: Sequence[Sequence[float]] | None = None) -> None:
        if num_actions < 1:
            raise ValueError(f"an action set has at least one action, got {num_actions}")
        self.num_actions = num_actions
        self.twists: np.ndarray | None = None
        self._normalised: np.ndarray | None = None
        if twists is not None:
            table = np.asarray(twists, np.float64)
            if table.shape != (num_actions, 2):
                raise ValueError(f"need a ({num_actions}, 2) twist table, got shape {table.shape}")
            spread = np.abs(table).max(axis=0)
            self.twists = table
            self._normalised = table / np.where(spread > 0.0, spread, 1.0)
        self.safe_command = self.as_command(safe_action)

    @classmethod
    def from_twist_table(cls, twists: Sequence[Sequence[float]], safe_action: int | None = None) -> DiscreteActions:
        """The actions of a twist table; the safe action defaults to its zero-twist (stop) entry."""
        if safe_action is None:
            stops = [i for i, twist in enumerate(twists) if all(v == 0.0 for v in twist)]
            if not stops:
                raise ValueError("the twist table has no [0, 0] entry; configure the safe action explicitly")
            safe_action = stops[0]
        return cls(len(twists), safe_action, twists)

    def as_command(self, command: object) -> np.ndarray:
        """``command`` as an ``np.int64``; ``ValueError`` unless an integer in range."""
        value = command.item() if isinstance(command, np.ndarray) and command.shape == () else command
        if isinstance(value, bool | np.bool_) or not isinstance(value, Integral):
            raise ValueError(f"an action is an integer, got {command!r}")
        if not 0 <= value < self.num_actions:
            raise ValueError(f"action {value} outside [0, {self.num_actions})")
        return np.int64(value)

    def candidates(self, requested: np.ndarray) -> np.ndarray:
        """Every action but the request, in index order (lower indices win exact ties)."""
        return np.array([a for a in range(self.num_actions) if a != requested], np.int64)

    def distances(self, requested: np.ndarray, commands: np.ndarray) -> np.ndarray:
        if self._normalised is None:
            return (commands != requested).astype(np.float64)
        return np.linalg.norm(self._normalised[commands] - self._normalised[requested], axis=1)

    def escape_actions(self) -> tuple[int, ...]:
        """The table's rotations in place and reverses (empty without a table)."""
        if self.twists is None:
            return ()
        return tuple(i for i, (linear_x, angular_z) in enumerate(self.twists) if is_escape_motion(linear_x, angular_z))


#: What the shield needs of a kind of command: ``safe_command``, ``as_command``, ``candidates``, ``distances``.
CommandSpace = TwistCommands | DiscreteActions
