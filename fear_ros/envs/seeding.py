"""Seeding an environment at construction time.

Gymnasium seeds through ``reset(seed=...)``. The nodes and the trainer build an env from a
seed long before they reset it, and some callers reset without one; this wrapper carries the
seed to the first reset so a run is reproducible whoever resets first.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym


class SeedOnFirstReset(gym.Wrapper):
    """The first ``reset()`` that passes no seed of its own uses ``seed``; later resets are
    left alone, so they continue the env's seeded random stream (the gymnasium convention).

    Args:
        env: The environment to seed.
        seed: Seed for the first reset.
    """

    def __init__(self, env: gym.Env, seed: int) -> None:
        super().__init__(env)
        self._pending_seed: int | None = int(seed)

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[Any, dict[str, Any]]:
        if seed is None:
            seed = self._pending_seed
        self._pending_seed = None
        return self.env.reset(seed=seed, options=options)


def seed_on_first_reset(env: gym.Env, seed: int) -> gym.Env:
    """Wrap ``env`` so its first reset uses ``seed``, and seed its action and observation spaces."""
    env.action_space.seed(seed)
    env.observation_space.seed(seed)
    return SeedOnFirstReset(env, seed)
