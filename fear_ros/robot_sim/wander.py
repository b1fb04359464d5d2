"""A scripted wander controller that knows nothing about fear: forward, then a turn at random, forever.

It stands in for "any controller" (Nav2, teleop, a learned policy) in the observe-mode and shield
benchmarks: it ignores obstacles, so it crashes now and then, and fear learns from its crashes.
Durations are drawn in control ticks (geometric, from a seeded generator), so a run is the same on
any real-time factor; ``wander_node`` publishes each tick's command on ``cmd_vel``.
"""

from __future__ import annotations

import numpy as np

from fear_ros.config.node_options import WanderNodeOptions


class WanderPolicy:
    """Alternates a forward stretch and a turn (random direction, and rate if several are given); lengths are geometric.

    ``settings`` gives the speeds and mean lengths (its ``seed`` seeds the draws).
    """

    def __init__(self, settings: WanderNodeOptions) -> None:
        if settings.mean_forward_ticks < 1 or settings.mean_turn_ticks < 1:
            raise ValueError(f"mean stretch lengths are at least one tick, got {settings}")
        self.settings = settings
        self.rng = np.random.default_rng(settings.seed)
        self.turning = False
        self.direction = 1.0
        self.turn_rate = settings.turn_speed
        self.remaining = self._length(settings.mean_forward_ticks)

    def _length(self, mean: float) -> int:
        return int(self.rng.geometric(1.0 / mean))

    def step(self) -> tuple[float, float]:
        """The command ``(linear_x, angular_z)`` for the next tick."""
        if self.remaining <= 0:
            self.turning = not self.turning
            mean = self.settings.mean_turn_ticks if self.turning else self.settings.mean_forward_ticks
            self.remaining = self._length(mean)
            if self.turning:
                self.direction = 1.0 if self.rng.random() < 0.5 else -1.0
                if self.settings.turn_speeds:  # drawn after the direction: without a list the stream is as before
                    self.turn_rate = float(self.rng.choice(self.settings.turn_speeds))
        self.remaining -= 1
        return self.command

    @property
    def command(self) -> tuple[float, float]:
        """The command of the current tick (the last ``step``'s)."""
        if self.turning:
            return self.settings.turn_forward_speed, self.direction * self.turn_rate
        return self.settings.forward_speed, 0.0
