"""Atari (ale-py) environments with the standard DQN preprocessing.

The chain is gymnasium's own wrappers, not copies: ``gym.make(env_id, frameskip=1)`` →
``AtariPreprocessing`` (no-op starts, frame skip with max-pooling, 84x84 grayscale) →
``FrameStackObservation`` (the last 4 frames), giving uint8 observations of shape
``(4, 84, 84)`` and the ALE's ``info["lives"]``.
"""

from __future__ import annotations

from typing import Any

import ale_py
import gymnasium as gym
from gymnasium.wrappers import AtariPreprocessing, FrameStackObservation, TimeLimit

from fear_ros.envs.seeding import seed_on_first_reset

# Importing ale_py registers the ALE/<Game>-v5 ids; register_envs documents the dependency
# (and keeps linters from dropping the import). Python imports a module once, so this is
# idempotent.
gym.register_envs(ale_py)

#: gym.make keywords that make_atari_env sets itself; passing them again would conflict.
RESERVED_MAKE_KWARGS = ("frameskip", "repeat_action_probability", "max_episode_steps")


def make_atari_env(
    env_id: str,
    seed: int | None = None,
    noop_max: int = 30,
    repeat_action_probability: float = 0.25,
    frame_skip: int = 4,
    screen_size: int = 84,
    frame_stack: int = 4,
    max_episode_steps: int = 0,
    **make_kwargs: Any,
) -> gym.Env:
    """Build a preprocessed ALE environment.

    Args:
        env_id: An ALE id such as ``"ALE/Seaquest-v5"``.
        seed: If given, the first ``reset()`` without an explicit seed uses it, and the
            action space is seeded with it.
        noop_max: Up to this many no-op actions at reset (random start states).
        repeat_action_probability: Sticky-action probability (ALE v5 default 0.25).
        frame_skip: Agent steps last this many emulator frames (done by AtariPreprocessing,
            so the base env is built with ``frameskip=1``; the wrapper refuses a double skip).
        screen_size: Side of the square grayscale frame.
        frame_stack: How many recent frames form one observation.
        max_episode_steps: Time limit in *agent* steps (after frame skipping); 0 keeps the
            ALE's own limit (108,000 frames for v5). Applied on top of the preprocessing
            because ``gym.make(..., max_episode_steps=...)`` would count emulator frames.
        **make_kwargs: Further keywords for ``gym.make`` (``mode``, ``difficulty``,
            ``full_action_space``, ...).
    """
    clashes = sorted(set(make_kwargs) & set(RESERVED_MAKE_KWARGS))
    if clashes:
        raise ValueError(f"make_atari_env sets {clashes} itself; pass them as its own arguments instead")
    env = gym.make(env_id, frameskip=1, repeat_action_probability=repeat_action_probability, **make_kwargs)
    env = AtariPreprocessing(env, noop_max=noop_max, frame_skip=frame_skip, screen_size=screen_size)
    env = FrameStackObservation(env, frame_stack)
    if max_episode_steps > 0:
        env = TimeLimit(env, max_episode_steps)
    if seed is not None:
        env = seed_on_first_reset(env, seed)
    return env
