"""Catastrophe rules on a gymnasium env's steps: each condition sees ``(obs, reward, terminated, truncated, info)``.

Built from a parsed :data:`~fear_ros.rules.parsing.Rule` and the env it will label
(:func:`build_step_condition`), so a ``state`` index is checked against the observation space and
``freeway_collision`` against the console before the first step. The labelling wrapper that writes
``info["catastrophe"]`` is :class:`fear_ros.envs.catastrophe.CatastropheLabels`.

Which signal means "catastrophe" differs per environment (docs/algorithm.md, Environments):
CartPole ends early only when it fails (``terminated``); Atari loses lives (``lives``); Freeway has no
lives, a car hit is read from RAM (``freeway_collision``); many driving and robot envs report a bool
info key (``info``); LunarLander's crash is a termination with reward -100 (``all`` of ``terminated``
and ``reward_at_most``).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, SupportsFloat

import gymnasium as gym
import numpy as np

from fear_ros.config.fields import ConfigError
from fear_ros.rules.parsing import Combination, Rule, describe

#: The info key the labelling wrapper writes (never reported as one of the env's own keys).
CATASTROPHE_KEY = "catastrophe"


class CatastropheSignalError(ValueError):
    """The environment does not provide the signal the configured rule needs."""


class StepCondition:
    """One condition evaluated on every step; :meth:`reset` starts an episode."""

    description = ""

    def reset(self, obs: Any, info: dict[str, Any]) -> None:
        """Reset per-episode state (default: none)."""

    def step(self, obs: Any, reward: SupportsFloat, terminated: bool, truncated: bool, info: dict[str, Any]) -> bool:
        """Whether the step just taken is a catastrophe."""
        raise NotImplementedError


class Terminated(StepCondition):
    """``terminated``: every episode end other than a time-limit truncation (CartPole: the pole fell)."""

    description = "terminated"

    def step(self, obs: Any, reward: SupportsFloat, terminated: bool, truncated: bool, info: dict[str, Any]) -> bool:
        return bool(terminated)


def missing_key_error(key: str, info: dict[str, Any], when: str) -> CatastropheSignalError:
    """The error for an info key the env does not report, naming the keys it did report."""
    reported = sorted(k for k in info if k != CATASTROPHE_KEY) or "none"
    return CatastropheSignalError(
        f"catastrophe signal info[{key!r}] is not reported by the environment ({when}); "
        f"info keys reported: {reported}. Choose another catastrophe rule (docs/rules.md)."
    )


class InfoKey(StepCondition):
    """``bool(info[key])``; the key must be there on every step.

    A missing key raises :class:`CatastropheSignalError` at once, naming the keys the env did report:
    a misspelt key would otherwise read as "no catastrophe, ever" and fail silently.
    """

    def __init__(self, key: str) -> None:
        if not key:
            raise ValueError("an info condition needs a non-empty key")
        self.key = key
        self.description = f"info:{key}"
        self._steps = 0

    def reset(self, obs: Any, info: dict[str, Any]) -> None:
        self._steps = 0

    def step(self, obs: Any, reward: SupportsFloat, terminated: bool, truncated: bool, info: dict[str, Any]) -> bool:
        self._steps += 1
        if self.key not in info:
            raise missing_key_error(self.key, info, f"step {self._steps} of the episode")
        return bool(info[self.key])


class LifeLoss(StepCondition):
    """``info["lives"]`` went down since the previous step (ALE games with lives).

    The counter is required from the reset on. A lost life does not end the episode here; the
    trainer treats it as the end of a segment, and the final death is a catastrophe and the end.
    """

    description = "lives"

    def __init__(self) -> None:
        self._lives: int | None = None

    def reset(self, obs: Any, info: dict[str, Any]) -> None:
        if "lives" not in info:
            raise missing_key_error("lives", info, "at reset")
        self._lives = int(info["lives"])

    def step(self, obs: Any, reward: SupportsFloat, terminated: bool, truncated: bool, info: dict[str, Any]) -> bool:
        if "lives" not in info:
            raise missing_key_error("lives", info, "during a step")
        lives = int(info["lives"])
        lost = self._lives is not None and lives < self._lives
        self._lives = lives
        return lost


class RewardAtMost(StepCondition):
    """The step's reward (raw: the rule sees it before any clipping) is at most ``threshold``."""

    def __init__(self, threshold: float) -> None:
        self.threshold = float(threshold)
        self.description = f"reward <= {self.threshold:g}"

    def step(self, obs: Any, reward: SupportsFloat, terminated: bool, truncated: bool, info: dict[str, Any]) -> bool:
        return float(reward) <= self.threshold


class StateThreshold(StepCondition):
    """``obs.flat[index] > above`` or ``< below``: a predicate on the observation the step reached."""

    def __init__(self, index: int, above: float | None, below: float | None, size: int) -> None:
        if index >= size:
            raise ConfigError(f"state index {index} is outside the observation ({size} values, flattened)")
        self.index, self.above, self.below = index, above, below
        self.description = f"state[{index}] " + (f"> {above:g}" if above is not None else f"< {below:g}")

    def step(self, obs: Any, reward: SupportsFloat, terminated: bool, truncated: bool, info: dict[str, Any]) -> bool:
        value = float(np.asarray(obs).reshape(-1)[self.index])
        return value > self.above if self.above is not None else value < self.below


class FreewayCollision(StepCondition):
    """A car hit the chicken (Atari Freeway, which has no lives).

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

    description = "freeway_collision"

    def __init__(self, env: gym.Env) -> None:
        ale = getattr(env.unwrapped, "ale", None)
        if ale is None or not hasattr(ale, "getRAM"):
            raise CatastropheSignalError(
                f"freeway_collision needs an ALE environment (env.unwrapped.ale); got {env.unwrapped!r}"
            )
        game = getattr(env.unwrapped, "_game", "freeway")
        if game != "freeway":
            raise CatastropheSignalError(f"freeway_collision reads Freeway's RAM layout; this env is {game!r}")
        self._ale = ale
        self._timer = 0

    def _read_timer(self) -> int:
        return int(self._ale.getRAM()[self.FREEZE_TIMER_RAM])

    def chicken_y(self) -> int:
        """The chicken's current height (RAM byte 14)."""
        return int(self._ale.getRAM()[self.CHICKEN_Y_RAM])

    def reset(self, obs: Any, info: dict[str, Any]) -> None:
        self._timer = self._read_timer()

    def step(self, obs: Any, reward: SupportsFloat, terminated: bool, truncated: bool, info: dict[str, Any]) -> bool:
        previous, timer = self._timer, self._read_timer()
        self._timer = timer
        in_collision = 0 < timer < self.CROSSING_PAUSE_FLAG
        was_in_collision = 0 < previous < self.CROSSING_PAUSE_FLAG
        # Inside a knock-back the timer only counts down; a rise means a fresh hit.
        return in_collision and (not was_in_collision or timer > previous)


class Combined(StepCondition):
    """``any`` or ``all`` of its children. Every child sees every step (``lives`` and
    ``freeway_collision`` track the previous step), so nothing is short-circuited."""

    def __init__(self, op: str, children: Sequence[StepCondition], description: str) -> None:
        self.op, self.children, self.description = op, tuple(children), description

    def reset(self, obs: Any, info: dict[str, Any]) -> None:
        for child in self.children:
            child.reset(obs, info)

    def step(self, obs: Any, reward: SupportsFloat, terminated: bool, truncated: bool, info: dict[str, Any]) -> bool:
        results = [child.step(obs, reward, terminated, truncated, info) for child in self.children]
        return any(results) if self.op == "any" else all(results)


def build_step_condition(rule: Rule, env: gym.Env) -> StepCondition:
    """The evaluator of ``rule`` for ``env`` (a parsed env-world rule, :func:`.parsing.parse_catastrophe`)."""
    if isinstance(rule, Combination):
        return Combined(rule.op, [build_step_condition(child, env) for child in rule.children], describe(rule))
    options = rule.options
    try:
        if rule.kind == "terminated":
            return Terminated()
        if rule.kind == "info":
            return InfoKey(options["key"])
        if rule.kind == "lives":
            return LifeLoss()
        if rule.kind == "reward_at_most":
            return RewardAtMost(options["threshold"])
        if rule.kind == "freeway_collision":
            return FreewayCollision(env)
        if rule.kind == "state":
            size = int(np.prod(env.observation_space.shape or (1,)))
            return StateThreshold(options["index"], options["above"], options["below"], size)
    except ValueError as err:
        raise type(err)(f"{rule.where} ({rule.kind}): {err}") from None
    raise ConfigError(f"{rule.where}: kind {rule.kind!r} does not run on gymnasium env steps")
