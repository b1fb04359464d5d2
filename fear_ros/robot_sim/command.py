"""The latest velocity command and its timeout, as a robot base holds ``cmd_vel``."""

from __future__ import annotations


class CommandHold:
    """Keeps the newest (linear, angular) command; after ``timeout_ns`` without a new one it is zero.

    Times are integer nanoseconds of the simulation's clock, so a timeout means the same simulated
    time at every real-time factor.
    """

    def __init__(self, timeout_ns: int) -> None:
        self.timeout_ns = int(timeout_ns)
        self.command = (0.0, 0.0)
        self.stamp_ns: int | None = None

    def set(self, linear: float, angular: float, now_ns: int) -> None:
        """A new command, received at ``now_ns``."""
        self.command = (float(linear), float(angular))
        self.stamp_ns = int(now_ns)

    def get(self, now_ns: int) -> tuple[float, float]:
        """The command to apply at ``now_ns``: the latest one, or zeros if none is fresh."""
        if self.stamp_ns is None or now_ns - self.stamp_ns > self.timeout_ns:
            return (0.0, 0.0)
        return self.command

    def clear(self) -> None:
        """Forget the command (after a reset, so an old command does not move the new episode)."""
        self.command, self.stamp_ns = (0.0, 0.0), None
