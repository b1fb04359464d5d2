"""Wrappers that label catastrophes: each puts a bool ``info["catastrophe"]`` on every step
(and ``False`` on every reset), so the rest of the system reads one signal whatever the env.

Which signal means "catastrophe" differs per environment (docs/algorithm.md, Environments):

- :class:`TerminationCatastrophe`: an early termination (CartPole: the pole fell or the cart
  left the track). A truncation (time limit) is not a catastrophe.
- :class:`LifeLossCatastrophe`: ``info["lives"]`` decreased (Atari). A lost life is a
  catastrophe but not an episode end; the final death is both.
- :class:`FreewayCollisionCatastrophe`: Freeway has no lives; a car hitting the chicken is
  the catastrophe, read from the console RAM.
- :class:`InfoKeyCatastrophe`: any env that reports a boolean ``info`` key (``crashed``,
  ``collision``, ...).
"""

from __future__ import annotations

from typing import Any, SupportsFloat

import gymnasium as gym

#: The info key every wrapper here writes.
CATASTROPHE_KEY = "catastrophe"


class CatastropheSignalError(ValueError):
    """The environment does not provide the signal the configured catastrophe mode needs."""


class CatastropheWrapper(gym.Wrapper):
    """Base class: subclasses decide per step with :meth:`is_catastrophe`.

    The info dict is copied before the flag is added, so an env that reuses one dict object
    across steps never sees (or leaks) a stale flag.
    """

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[Any, dict[str, Any]]:
        obs, info = self.env.reset(seed=seed, options=options)
        info = dict(info)
        self.on_reset(obs, info)
        info[CATASTROPHE_KEY] = False
        return obs, info

    def step(self, action: Any) -> tuple[Any, SupportsFloat, bool, bool, dict[str, Any]]:
        obs, reward, terminated, truncated, info = self.env.step(action)
        info = dict(info)
        info[CATASTROPHE_KEY] = bool(self.is_catastrophe(obs, reward, terminated, truncated, info))
        return obs, reward, terminated, truncated, info

    def on_reset(self, obs: Any, info: dict[str, Any]) -> None:
        """Reset per-episode detector state (default: none)."""

    def is_catastrophe(
        self, obs: Any, reward: SupportsFloat, terminated: bool, truncated: bool, info: dict[str, Any]
    ) -> bool:
        """Whether the step just taken was a catastrophe."""
        raise NotImplementedError


class TerminationCatastrophe(CatastropheWrapper):
    """Catastrophe = ``terminated``: every episode end other than a time-limit truncation."""

    def is_catastrophe(
        self, obs: Any, reward: SupportsFloat, terminated: bool, truncated: bool, info: dict[str, Any]
    ) -> bool:
        return bool(terminated)


def _missing_key_error(key: str, info: dict[str, Any], when: str) -> CatastropheSignalError:
    reported = sorted(k for k in info if k != CATASTROPHE_KEY) or "none"
    return CatastropheSignalError(
        f"catastrophe signal info[{key!r}] is not reported by the environment ({when}); "
        f"info keys reported: {reported}. Choose another catastrophe mode "
        f"('terminated', 'lives' or 'info:<key>')."
    )


class InfoKeyCatastrophe(CatastropheWrapper):
    """Catastrophe = ``bool(info[key])``.

    The key must be present on every step. A key that is missing raises
    :class:`CatastropheSignalError` at once, naming the keys the env did report: a misspelt
    key would otherwise read as "no catastrophe, ever" and fail silently.

    Args:
        env: The environment to label.
        key: The info key holding the env's own collision / crash flag.
    """

    def __init__(self, env: gym.Env, key: str) -> None:
        super().__init__(env)
        if not key:
            raise ValueError("InfoKeyCatastrophe needs a non-empty info key")
        self.key = key
        self._steps = 0

    def on_reset(self, obs: Any, info: dict[str, Any]) -> None:
        self._steps = 0

    def is_catastrophe(
        self, obs: Any, reward: SupportsFloat, terminated: bool, truncated: bool, info: dict[str, Any]
    ) -> bool:
        self._steps += 1
        if self.key not in info:
            raise _missing_key_error(self.key, info, f"step {self._steps} of the episode")
        return bool(info[self.key])


class LifeLossCatastrophe(CatastropheWrapper):
    """Catastrophe = ``info["lives"]`` went down since the previous step.

    Works for any env reporting a life counter (all ALE games with lives). The counter is
    required from the reset on; an env without it raises :class:`CatastropheSignalError`.
    A lost life does not end the episode here (that would be ``terminal_on_life_loss``);
    the trainer treats it as the end of a segment.
    """

    def __init__(self, env: gym.Env) -> None:
        super().__init__(env)
        self._lives: int | None = None

    def on_reset(self, obs: Any, info: dict[str, Any]) -> None:
        if "lives" not in info:
            raise _missing_key_error("lives", info, "at reset")
        self._lives = int(info["lives"])

    def is_catastrophe(
        self, obs: Any, reward: SupportsFloat, terminated: bool, truncated: bool, info: dict[str, Any]
    ) -> bool:
        if "lives" not in info:
            raise _missing_key_error("lives", info, "during a step")
        lives = int(info["lives"])
        lost = self._lives is not None and lives < self._lives
        self._lives = lives
        return lost


class FreewayCollisionCatastrophe(CatastropheWrapper):
    """Catastrophe = a car hit the chicken (Atari Freeway, which has no lives).

    Measured on ``ALE/Freeway-v5`` (ale-py 0.12.1, frame skip 4): RAM byte 14 is the chicken's
    height (6 on the start pavement, +4 per step going up, reset to 6 with reward 1 at a
    crossing). RAM byte 106 is a freeze timer: 0 while the chicken can move; on a hit it jumps
    to about 90 and counts down by 2 per step (the chicken is pushed down, then stunned);
    after a crossing it counts down from about 143 (bit 7 set).

    A drop in height alone is *not* a usable collision signal: pressing DOWN also lowers the
    chicken (2,000 random steps gave 340-390 height-drop runs but only 14-20 hits). So a hit is
    the timer entering the collision range (1..127) from 0, or jumping back up inside it: a
    car can strike a chicken that is still stunned, which is a second collision. The flag is
    raised on the step in which the car struck; the height drop shows from the next step.
    Holding UP, this count matches the count of height-drop runs without reward exactly.
    """

    #: RAM index of the chicken's height (player 1).
    CHICKEN_Y_RAM = 14
    #: RAM index of the player-1 freeze timer (collision knock-back and post-crossing pause).
    FREEZE_TIMER_RAM = 106
    #: Timer values with bit 7 set belong to the pause after a crossing, not to a collision.
    CROSSING_PAUSE_FLAG = 0x80

    def __init__(self, env: gym.Env) -> None:
        super().__init__(env)
        ale = getattr(env.unwrapped, "ale", None)
        if ale is None or not hasattr(ale, "getRAM"):
            raise CatastropheSignalError(
                f"FreewayCollisionCatastrophe needs an ALE environment (env.unwrapped.ale); got {env.unwrapped!r}"
            )
        game = getattr(env.unwrapped, "_game", "freeway")
        if game != "freeway":
            raise CatastropheSignalError(
                f"FreewayCollisionCatastrophe reads Freeway's RAM layout; this env is {game!r}"
            )
        self._ale = ale
        self._timer = 0

    def _read_timer(self) -> int:
        return int(self._ale.getRAM()[self.FREEZE_TIMER_RAM])

    def chicken_y(self) -> int:
        """The chicken's current height (RAM byte 14)."""
        return int(self._ale.getRAM()[self.CHICKEN_Y_RAM])

    def on_reset(self, obs: Any, info: dict[str, Any]) -> None:
        self._timer = self._read_timer()

    def is_catastrophe(
        self, obs: Any, reward: SupportsFloat, terminated: bool, truncated: bool, info: dict[str, Any]
    ) -> bool:
        previous, timer = self._timer, self._read_timer()
        self._timer = timer
        in_collision = 0 < timer < self.CROSSING_PAUSE_FLAG
        was_in_collision = 0 < previous < self.CROSSING_PAUSE_FLAG
        # Inside a knock-back the timer only counts down; a rise means a fresh hit.
        return in_collision and (not was_in_collision or timer > previous)
