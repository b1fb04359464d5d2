"""Build the configured environment, with its catastrophe labelling, from an :class:`EnvConfig`.

Every env returned by :func:`make_env` puts a bool ``info["catastrophe"]`` on every step and
every reset, whatever its id, so the trainer and the nodes never special-case environments.
"""

from __future__ import annotations

import importlib
import json
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from gymnasium.wrappers import ClipReward

from fear_ros.config import ConfigError, EnvConfig
from fear_ros.envs.atari import RESERVED_MAKE_KWARGS, make_atari_env
from fear_ros.envs.catastrophe import add_catastrophe_labels
from fear_ros.envs.seeding import seed_on_first_reset
from fear_ros.records import EnvInfo


class UnsupportedEnvError(ValueError):
    """The environment's spaces are not ones the DQN agent can drive."""


def parse_env_kwargs(env_kwargs: str) -> dict[str, Any]:
    """Decode ``EnvConfig.env_kwargs`` (a JSON object) into keyword arguments for ``gym.make``."""
    try:
        kwargs = json.loads(env_kwargs) if env_kwargs.strip() else {}
    except json.JSONDecodeError as err:
        raise ConfigError(f"parameter 'env_kwargs' is not valid JSON ({err}): {env_kwargs!r}") from None
    if not isinstance(kwargs, dict):
        raise ConfigError(f"parameter 'env_kwargs' must be a JSON object, got {type(kwargs).__name__}: {env_kwargs!r}")
    return kwargs


def import_env_modules(modules: list[str]) -> None:
    """Import the modules that register third-party envs (``''`` entries are skipped)."""
    for name in modules:
        if not name:
            continue
        try:
            importlib.import_module(name)
        except ImportError as err:
            raise ConfigError(f"parameter 'env_modules': cannot import {name!r}: {err}") from err


def check_env_id(config: EnvConfig) -> None:
    """Fail before any node starts when ``env_id`` names no registered environment (one clear line).

    Imports ``env_modules`` first, as :func:`make_env` does, so third-party ids registered on import
    are known; an unknown id gets the hint to name its module there.
    """
    import_env_modules(config.env_modules)
    try:
        gym.spec(config.env_id)
    except gym.error.Error as err:
        modules = [name for name in config.env_modules if name]
        hint = (
            f" (env_modules {modules} imported)"
            if modules
            else "; if a package registers it on import, name that module in env_node's 'env_modules'"
        )
        raise ConfigError(f"parameter 'env_id' = {config.env_id!r}: {err}{hint}") from None


def make_env(config: EnvConfig, seed: int | None = None) -> gym.Env:
    """Build the environment ``config`` describes.

    Order of wrappers, innermost first: the env (with its time limit), the catastrophe
    labeller (so it sees raw rewards), reward clipping, then seeding.

    Args:
        config: Which env, its keyword arguments, time limit, catastrophe rule and clipping.
        seed: If given, the first ``reset()`` without an explicit seed uses it, and the action
            and observation spaces are seeded with it.
    """
    import_env_modules(config.env_modules)
    kwargs = parse_env_kwargs(config.env_kwargs)
    if config.env_id.startswith("ALE/"):
        clashes = sorted(set(kwargs) & set(RESERVED_MAKE_KWARGS))
        if clashes:
            raise ConfigError(
                f"parameter 'env_kwargs' must not set {clashes} for ALE envs: frame skipping is done by "
                "AtariPreprocessing, and 'repeat_action_probability' / 'max_episode_steps' are EnvConfig fields"
            )
        env = make_atari_env(
            config.env_id,
            noop_max=config.noop_max,
            repeat_action_probability=config.repeat_action_probability,
            max_episode_steps=config.max_episode_steps,
            **kwargs,
        )
    else:
        if config.max_episode_steps > 0:
            kwargs["max_episode_steps"] = config.max_episode_steps
        env = gym.make(config.env_id, **kwargs)
    env = add_catastrophe_labels(env, config.catastrophe, config.env_id)
    if config.reward_clip > 0:
        env = ClipReward(env, -config.reward_clip, config.reward_clip)
    if seed is not None:
        env = seed_on_first_reset(env, seed)
    return env


def describe_env(env: gym.Env, env_id: str) -> EnvInfo:
    """What the networks need to know about ``env`` (registered as ``env_id``).

    Raises:
        UnsupportedEnvError: the observation space is not a Box, or the action space is not a
            ``Discrete`` starting at 0 (DQN picks one of ``num_actions`` indices).
    """
    obs_space, act_space = env.observation_space, env.action_space
    if not isinstance(obs_space, spaces.Box):
        raise UnsupportedEnvError(f"observation space must be a Box (an array), got {obs_space}")
    if not isinstance(act_space, spaces.Discrete):
        raise UnsupportedEnvError(
            f"action space must be Discrete for a DQN agent, got {act_space}; "
            "discretise continuous actions (e.g. a wrapper mapping indices to commands) first"
        )
    if int(act_space.start) != 0:
        raise UnsupportedEnvError(f"Discrete action space must start at 0, got start={int(act_space.start)}")
    return EnvInfo(
        env_id,
        tuple(int(n) for n in obs_space.shape),
        np.dtype(obs_space.dtype).name,
        int(act_space.n),
    )
