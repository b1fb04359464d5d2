"""Catastrophe labelling: every step (and reset) of a built env carries a bool ``info["catastrophe"]``,
so the rest of the system reads one signal whatever the env.

Which steps are catastrophes is said in the rule language (``EnvConfig.catastrophe``, docs/rules.md):
:mod:`fear_ros.rules.parsing` reads it, :mod:`fear_ros.rules.auto` resolves ``auto`` by env id, and
:mod:`fear_ros.rules.env_catastrophe` evaluates it on each step; this module only applies it.
"""

from __future__ import annotations

import logging
from typing import Any, SupportsFloat

import gymnasium as gym

from fear_ros.rules.auto import resolve_env_rule
from fear_ros.rules.env_catastrophe import CATASTROPHE_KEY, StepCondition, build_step_condition

__all__ = ["CATASTROPHE_KEY", "CatastropheLabels", "add_catastrophe_labels"]

_log = logging.getLogger(__name__)


class CatastropheLabels(gym.Wrapper):
    """Puts ``info["catastrophe"] = condition.step(...)`` on every step and ``False`` on every reset.

    The info dict is copied before the flag is added, so an env that reuses one dict object
    across steps never sees (or leaks) a stale flag.
    """

    def __init__(self, env: gym.Env, condition: StepCondition) -> None:
        super().__init__(env)
        self.condition = condition

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[Any, dict[str, Any]]:
        obs, info = self.env.reset(seed=seed, options=options)
        info = dict(info)
        self.condition.reset(obs, info)
        info[CATASTROPHE_KEY] = False
        return obs, info

    def step(self, action: Any) -> tuple[Any, SupportsFloat, bool, bool, dict[str, Any]]:
        obs, reward, terminated, truncated, info = self.env.step(action)
        info = dict(info)
        info[CATASTROPHE_KEY] = bool(self.condition.step(obs, reward, terminated, truncated, info))
        return obs, reward, terminated, truncated, info


def add_catastrophe_labels(env: gym.Env, catastrophe: str, env_id: str) -> CatastropheLabels:
    """Wrap ``env`` (registered as ``env_id``) with the rule ``catastrophe`` (``EnvConfig.catastrophe``).

    ``auto`` picks the rule by env id and logs what it picked; an env it does not know is a ConfigError.
    """
    rule, note = resolve_env_rule(catastrophe, env_id)
    if note:
        _log.info(note)
    return CatastropheLabels(env, build_step_condition(rule, env))
