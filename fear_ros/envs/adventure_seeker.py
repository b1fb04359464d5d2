"""Adventure Seeker, the toy problem of Lipton et al. ("Combating Reinforcement Learning's
Sisyphean Curse with Intrinsic Fear").

A hiker on a ridge at position s in [0, 1]: the further right, the better the view (reward
s), but stepping past either end is a fall. Reward grows towards the cliff at s = 1, so a
greedy agent keeps drifting right and a DQN that forgets what a fall looks like falls again.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

#: Action 0 steps left (-1), action 1 steps right (+1).
ACTION_DIRECTIONS = (-1.0, 1.0)


class AdventureSeekerEnv(gym.Env[np.ndarray, int]):
    """The paper's dynamics: ``s' = s + 0.01 * a + N(0, 0.01^2)``, reward ``s_t``, and a
    catastrophe (which also terminates the episode) when ``s' > 1`` or ``s' < 0``.

    The episode has no end of its own besides a fall; the registered id adds a time limit
    (see :mod:`fear_ros.envs`). ``info["catastrophe"]`` is reported on every step and reset.

    Args:
        step_size: How far one action moves the hiker (0.01 in the paper).
        noise_std: Standard deviation of the Gaussian step noise (0.01 in the paper).
        start_low: Lower end of the uniform start distribution (0.25 in the paper).
        start_high: Upper end of the uniform start distribution (0.75 in the paper).
    """

    metadata: dict[str, Any] = {"render_modes": []}

    def __init__(
        self,
        step_size: float = 0.01,
        noise_std: float = 0.01,
        start_low: float = 0.25,
        start_high: float = 0.75,
    ) -> None:
        if not 0.0 <= start_low <= start_high <= 1.0:
            raise ValueError(f"need 0 <= start_low <= start_high <= 1, got [{start_low}, {start_high}]")
        self.step_size = float(step_size)
        self.noise_std = float(noise_std)
        self.start_low = float(start_low)
        self.start_high = float(start_high)
        self.observation_space = spaces.Box(low=0.0, high=1.0, shape=(1,), dtype=np.float32)
        self.action_space = spaces.Discrete(2)
        #: The hiker's position. Kept as a Python float (float64) so that the catastrophe test
        #: ``s' > 1`` is decided at full precision, not after rounding to float32.
        self.state: float = 0.5

    def _observation(self) -> np.ndarray:
        # A fall leaves s' just outside [0, 1]; the returned observation is clipped so it stays
        # inside the declared Box. Nothing downstream needs the exact overshoot: the catastrophe
        # target is r - lambda (no bootstrap from s'), and the fear model learns from the states
        # *before* the fall. The unclipped value stays readable as ``self.state``.
        return np.array([min(max(self.state, 0.0), 1.0)], dtype=np.float32)

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """Start at ``s ~ U[start_low, start_high]``, or at ``options["initial_state"]`` if given."""
        super().reset(seed=seed)
        if options and "initial_state" in options:
            self.state = float(options["initial_state"])
        else:
            self.state = float(self.np_random.uniform(self.start_low, self.start_high))
        return self._observation(), {"catastrophe": False}

    def step(self, action: int) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        """Move left (0) or right (1); the reward is the position *before* the move."""
        if not self.action_space.contains(action):
            raise ValueError(f"invalid action {action!r}; expected 0 (left) or 1 (right)")
        reward = self.state
        noise = float(self.np_random.normal(0.0, self.noise_std))
        self.state = self.state + self.step_size * ACTION_DIRECTIONS[int(action)] + noise
        catastrophe = self.state > 1.0 or self.state < 0.0
        return self._observation(), reward, catastrophe, False, {"catastrophe": catastrophe}
