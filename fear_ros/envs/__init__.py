"""Environments and catastrophe labelling (rules from :mod:`fear_ros.rules`): Adventure Seeker, CartPole, Atari.

Importing this package registers ``fear_ros/AdventureSeeker-v0`` with gymnasium (and, via
:mod:`fear_ros.envs.atari`, the ``ALE/<Game>-v5`` ids).
"""

from __future__ import annotations

import gymnasium as gym

#: Gymnasium id of the paper's toy problem.
ADVENTURE_SEEKER_ID = "fear_ros/AdventureSeeker-v0"

#: Default time limit of Adventure Seeker. The env only ends on a fall, so an intrinsic-fear
#: agent that has learnt never to fall would never end an episode; 1,000 steps is long enough
#: to walk from the start band to either cliff many times over (~25-75 steps at 0.01 a step).
#: Override with ``gym.make(ADVENTURE_SEEKER_ID, max_episode_steps=N)`` or
#: ``EnvConfig.max_episode_steps``.
ADVENTURE_SEEKER_MAX_EPISODE_STEPS = 1000

# Registering twice would make gymnasium warn about overriding the id; a re-import (or
# importlib.reload) must be harmless.
if ADVENTURE_SEEKER_ID not in gym.registry:
    gym.register(
        id=ADVENTURE_SEEKER_ID,
        entry_point="fear_ros.envs.adventure_seeker:AdventureSeekerEnv",
        max_episode_steps=ADVENTURE_SEEKER_MAX_EPISODE_STEPS,
    )

from fear_ros.envs.adventure_seeker import AdventureSeekerEnv  # noqa: E402
from fear_ros.envs.atari import make_atari_env  # noqa: E402
from fear_ros.envs.catastrophe import CATASTROPHE_KEY, CatastropheLabels, add_catastrophe_labels  # noqa: E402
from fear_ros.envs.factory import UnsupportedEnvError, describe_env, make_env  # noqa: E402
from fear_ros.envs.seeding import SeedOnFirstReset, seed_on_first_reset  # noqa: E402

__all__ = [
    "ADVENTURE_SEEKER_ID",
    "ADVENTURE_SEEKER_MAX_EPISODE_STEPS",
    "CATASTROPHE_KEY",
    "AdventureSeekerEnv",
    "CatastropheLabels",
    "SeedOnFirstReset",
    "UnsupportedEnvError",
    "add_catastrophe_labels",
    "describe_env",
    "make_atari_env",
    "make_env",
    "seed_on_first_reset",
]
