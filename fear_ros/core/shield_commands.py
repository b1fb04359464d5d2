"""The commands a shield chooses among: planar twists or discrete actions, their candidates and distances.

A twist is a float array ``[linear_x, angular_z]`` (m/s, rad/s); a discrete action an ``np.int64``
index into the action set. Both spaces offer what :class:`fear_ros.core.shield.Shield` needs:
``safe_command``, ``as_command``, ``candidates(requested)`` (always holding an escape motion: rotations
in place, reverse), ``distances(requested, commands)``, ``scored_rows(requested)``, the request and
its candidates with their distances in one call (the hot path), and ``escape_rows(commands)``.
"""

from __future__ import annotations

import math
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
        steer_rates: Sequence[float] = (),
        fixed_twists: Sequence[Sequence[float]] = (),
    ) -> None:
        self.limits = np.array([max_linear_x, max_angular_z], np.float64)
        self.scale_factors = tuple(float(f) for f in scale_factors)
        self.steer_rates = tuple(float(r) for r in steer_rates)
        #: Candidates instead of the request's scaled and steered copies (a table agent's twists), if any.
        self.fixed_twists = tuple((float(x), float(z)) for x, z in fixed_twists)
        self.rotation_speed = float(rotation_speed)
        self.reverse_speed = float(reverse_speed)
        self.safe_command = np.zeros(2)
        # The candidates that do not depend on the request, as Python floats: the shield's hot path builds
        # its few rows in plain Python, where each numpy call after an idle gap costs tens of microseconds.
        escapes = [(0.0, self.rotation_speed), (0.0, -self.rotation_speed)]
        if self.reverse_speed > 0.0:
            escapes.append((-self.reverse_speed, 0.0))
        self._escape_rows = (*escapes, (0.0, 0.0))
        self._limits = (float(max_linear_x), float(max_angular_z))

    def as_command(self, command: object) -> np.ndarray:
        """``command`` as a float array of shape (2,); ``ValueError`` unless two finite numbers."""
        arr = np.asarray(command, dtype=np.float64)
        if arr.shape != (2,) or not all(map(math.isfinite, arr.tolist())):
            raise ValueError(f"a twist command is two finite numbers [linear_x, angular_z], got {command!r}")
        return arr

    def candidates(self, requested: np.ndarray) -> np.ndarray:
        """The request steered (its turn rate + and - each steer rate, same speed), slowed by each scale factor,
        the rotations in place (+, -), reverse, stop, in that order; with fixed twists, those instead of the
        steered and slowed copies.

        The order breaks exact ties (motions before stop). A row equal to the request or to an earlier row
        is dropped, so a stopped robot's candidates are the rotations and the reverse.
        """
        return np.array(self._rows(requested)[1:], np.float64).reshape(-1, 2)

    def distances(self, requested: np.ndarray, commands: np.ndarray) -> np.ndarray:
        return np.linalg.norm((commands - requested) / self.limits, axis=1)

    def scored_rows(self, requested: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The request (row 0) and its :meth:`candidates`, and each row's :meth:`distances` to the request.

        The same numbers as those two methods, bit for bit (``norm`` sums the two squares in this order).
        """
        rows = self._rows(requested)
        (linear_x, angular_z), (limit_x, limit_z) = rows[0], self._limits
        steps = [((x - linear_x) / limit_x, (z - angular_z) / limit_z) for x, z in rows]
        distances = [math.sqrt(step_x * step_x + step_z * step_z) for step_x, step_z in steps]
        return np.array(rows, np.float64), np.array(distances, np.float64)

    def escape_rows(self, commands: np.ndarray) -> list[int]:
        """The rows of ``commands`` after the request (row 0) that are escape motions (:func:`is_escape_motion`)."""
        return [
            row
            for row, (linear_x, angular_z) in enumerate(commands.tolist())
            if row and is_escape_motion(linear_x, angular_z)
        ]

    def _rows(self, requested: np.ndarray) -> list[tuple[float, float]]:
        """The request, then its candidates without repeats, as Python float pairs."""
        linear_x, angular_z = np.asarray(requested, np.float64).tolist()
        rows = [(linear_x, angular_z)]
        # Float equality, as np.array_equal's (0.0 == -0.0); the request is finite, so no NaN to mind.
        seen = set(rows)
        if self.fixed_twists:
            copies = list(self.fixed_twists)
        else:
            limit_z = self._limits[1]
            steered = [
                (linear_x, min(limit_z, max(-limit_z, angular_z + sign * rate)))
                for rate in self.steer_rates
                for sign in (1.0, -1.0)
            ]
            copies = steered + [(linear_x * factor, angular_z * factor) for factor in self.scale_factors]
        for row in copies + list(self._escape_rows):
            if row not in seen:
                seen.add(row)
                rows.append(row)
        return rows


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

    def scored_rows(self, requested: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The request (row 0) and its :meth:`candidates`, and each row's :meth:`distances` to the request."""
        commands = np.concatenate([np.reshape(requested, 1), self.candidates(requested)])
        return commands, self.distances(requested, commands)

    def distances(self, requested: np.ndarray, commands: np.ndarray) -> np.ndarray:
        if self._normalised is None:
            return (commands != requested).astype(np.float64)
        return np.linalg.norm(self._normalised[commands] - self._normalised[requested], axis=1)

    def escape_rows(self, commands: np.ndarray) -> list[int]:
        """The rows of ``commands`` after the request (row 0) whose action is one of :meth:`escape_actions`."""
        escapes = self.escape_actions()
        return [row for row, action in enumerate(commands.tolist()) if row and action in escapes]

    def escape_actions(self) -> tuple[int, ...]:
        """The table's rotations in place and reverses (empty without a table)."""
        if self.twists is None:
            return ()
        return tuple(i for i, (linear_x, angular_z) in enumerate(self.twists) if is_escape_motion(linear_x, angular_z))


def same_command(first: np.ndarray | np.integer, second: np.ndarray | np.integer) -> bool:
    """Two commands of one space are equal (as ``np.array_equal``; one C call instead of several)."""
    return first.tolist() == second.tolist()


#: What the shield needs of a kind of command: ``safe_command``, ``as_command``, ``candidates``,
#: ``distances``, ``scored_rows`` (request and candidates with their distances in one call) and ``escape_rows``.
CommandSpace = TwistCommands | DiscreteActions
