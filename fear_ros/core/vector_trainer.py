"""The vectorised in-process trainer: N copies of the env, one agent, one fear learner, one replay.

Each *vector step* acts for all N envs with one batched forward pass of the Q-network, steps them
together through gymnasium's vector API, and then treats the N results as N consecutive env steps
of the single-env :class:`fear_ros.core.trainer.Trainer`: every transition goes into the shared
replay, every env's observations are labelled in their own danger/safe segments (``source="env<i>"``,
so a catastrophe in env 3 never marks env 5's states), and the learning step runs once per env
step, env 0's first (:meth:`Learners.step`, the single-env trainer's rule). Q updates every ``train_frequency`` env
steps, fear updates every ``fear_train_frequency``, target and replica syncs therefore happen after
exactly the same env-step counts as in the single-env trainer: N / ``train_frequency`` Q updates per
vector step on average (:attr:`VectorTrainer.updates_per_step`), and with N = 1 the two trainers
produce identical metrics. Only the acting differs: all N envs act with the network (and ε) of the
vector step's start.

Autoreset. Gymnasium 1.x vector envs reset a finished sub-env by themselves; in the default
``NEXT_STEP`` mode the step *after* an episode end returns the reset observation (a naive loop
would store ``(s_last, a, 0, s_reset)``), and in ``SAME_STEP`` mode the ending step's ``info`` is
replaced by the reset's (``info["catastrophe"]`` of a terminal catastrophe would read ``False``).
We build the vector env with ``autoreset_mode=DISABLED`` instead: a step returns each env's true
s' and its own info, and the trainer resets the finished envs itself (``reset_mask``) after storing
their transitions, so the last transition of an episode always ends in its real final observation.
"""

from __future__ import annotations

import functools
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import numpy as np
import torch
from gymnasium.vector import AsyncVectorEnv, AutoresetMode, SyncVectorEnv, VectorEnv

from fear_ros.config import EnvConfig, ExperimentConfig
from fear_ros.core.dqn import DQNAgent
from fear_ros.core.seeding import derive_seed
from fear_ros.core.trainer import build_learners, run_training
from fear_ros.envs.catastrophe import CATASTROPHE_KEY
from fear_ros.envs.factory import describe_env, make_env
from fear_ros.records import EnvInfo, Transition


def env_source(index: int) -> str:
    """The key under which env ``index``'s segments and episodes are kept apart from the other envs'."""
    return f"env{index}"


def make_vector_env(config: EnvConfig, num_envs: int, seed: int, asynchronous: bool = False) -> VectorEnv:
    """N envs from :func:`make_env`, env i seeded with ``seed + i``, autoreset disabled (see module doc).

    ``asynchronous`` steps them in worker processes (``AsyncVectorEnv``, spawned so that no CUDA
    state is forked; a script that uses it needs the ``if __name__ == "__main__":`` guard);
    otherwise one after the other in this process (``SyncVectorEnv``).
    """
    env_fns = [functools.partial(make_env, config, seed=seed + i) for i in range(num_envs)]
    if asynchronous:
        return AsyncVectorEnv(env_fns, context="spawn", autoreset_mode=AutoresetMode.DISABLED)
    return SyncVectorEnv(env_fns, autoreset_mode=AutoresetMode.DISABLED)


def describe_vector_env(envs: VectorEnv, env_id: str) -> EnvInfo:
    """:func:`describe_env` of one sub-env (it reads only the two spaces)."""
    return describe_env(
        SimpleNamespace(observation_space=envs.single_observation_space, action_space=envs.single_action_space),
        env_id,
    )


def act_batch(agent: DQNAgent, observations: np.ndarray, step: int) -> np.ndarray:
    """ε-greedy actions for a batch of observations with one forward pass of the Q-network.

    Draws the same random numbers in the same order as :meth:`DQNAgent.act` called once per
    observation (explore-or-not, then a random action), so one env reproduces the single-env trainer.
    """
    epsilon = agent.epsilon(step)
    count = len(observations)
    explore = np.empty(count, dtype=bool)
    random_actions = np.empty(count, dtype=np.int64)
    for i in range(count):
        explore[i] = agent.exploration_rng.random() < epsilon
        random_actions[i] = agent.exploration_rng.integers(agent.num_actions)
    if explore.all():
        return random_actions
    with torch.no_grad():
        q_values = agent.q_network(torch.from_numpy(np.ascontiguousarray(observations)).to(agent.device))
    greedy = q_values.argmax(dim=1).cpu().numpy()
    return np.where(explore, random_actions, greedy)


def catastrophe_flags(infos: dict[str, Any], num_envs: int) -> np.ndarray:
    """``info["catastrophe"]`` of every env from a vector step's infos (every env reports it every step)."""
    flags, reported = infos.get(CATASTROPHE_KEY), infos.get(f"_{CATASTROPHE_KEY}")
    if flags is None or reported is None or not np.all(reported) or len(flags) != num_envs:
        raise ValueError(f"every env must report info[{CATASTROPHE_KEY!r}] on every step (build envs with make_env)")
    return np.asarray(flags, dtype=bool)


def split_transitions(
    observations: np.ndarray,
    actions: np.ndarray,
    rewards: np.ndarray,
    next_observations: np.ndarray,
    terminated: np.ndarray,
    truncated: np.ndarray,
    catastrophes: np.ndarray,
) -> list[Transition]:
    """A vector step's arrays as one :class:`Transition` per env, env 0 first."""
    return [
        Transition(
            observations[i],
            int(actions[i]),
            float(rewards[i]),
            next_observations[i],
            bool(terminated[i]),
            bool(truncated[i]),
            bool(catastrophes[i]),
        )
        for i in range(len(actions))
    ]


class VectorTrainer:
    """Trains one IF-DQN (or, with fear_factor 0, DQN) agent on ``num_envs`` copies of one environment.

    Writes the same result files as :class:`fear_ros.core.trainer.Trainer` (metrics.csv, summary.json,
    curves.png, agent.pt, fear.pt); ``step`` counts env steps over all envs. A run always starts
    afresh (there is no ``resume``).

    Args:
        config: The experiment, as for the single-env trainer.
        output_dir: Where the result files go.
        num_envs: N, the env copies stepped together (env i seeded with the env seed + i).
        asynchronous: Step the envs in worker processes instead of one after another.
        source: The summary's ``source`` label.
    """

    def __init__(
        self,
        config: ExperimentConfig,
        output_dir: str | Path,
        num_envs: int = 8,
        asynchronous: bool = False,
        source: str = "vector",
    ) -> None:
        if num_envs < 1:
            raise ValueError(f"num_envs must be at least 1, got {num_envs}")
        self.config = config
        self.output_dir = Path(output_dir)
        self.num_envs = num_envs
        self.asynchronous = asynchronous
        self.env_seed = derive_seed(config.common.seed, "env")
        # Envs first: spawned workers start before torch touches a GPU.
        self.envs = make_vector_env(config.env, num_envs, self.env_seed, asynchronous)
        env_info = describe_vector_env(self.envs, config.env.env_id)
        self.learners = build_learners(config, env_info, self.output_dir, source)
        self.agent, self.fear = self.learners.agent, self.learners.fear
        self.device = self.agent.device

    @property
    def step(self) -> int:
        """Env steps taken so far, over all envs."""
        return self.learners.learning.step

    @property
    def updates_per_step(self) -> float:
        """Q updates per vector step on average: N / ``train_frequency``, the single-env trainer's ratio."""
        return self.num_envs / self.config.agent.train_frequency

    def run(self, progress: bool = True) -> dict:
        """Train up to ``total_steps`` env steps; on Ctrl-C or SIGTERM stop early, still writing results."""
        return run_training(self, progress)

    def start_episodes(self) -> np.ndarray:
        """Reset every env (env i with the env seed + i) and label each first observation in its own segment."""
        observations, _ = self.envs.reset(seed=self.env_seed)
        for i in range(self.num_envs):
            self.learners.start_segment(observations[i], env_source(i))
        return observations

    def advance(self, observations: np.ndarray) -> np.ndarray:
        """One vector step: act, step, then learn from env 0's, env 1's, ... transition; returns the next observations.

        The last vector step of a run counts only the envs it needs to reach exactly ``total_steps``.
        """
        actions = act_batch(self.agent, observations, self.step)
        next_observations, rewards, terminated, truncated, infos = self.envs.step(actions)
        catastrophes = catastrophe_flags(infos, self.num_envs)
        transitions = split_transitions(
            observations, actions, rewards, next_observations, terminated, truncated, catastrophes
        )
        for i, transition in enumerate(transitions[: self.config.agent.total_steps - self.step]):
            self.learners.step(transition, env_source(i))
        # Every env that finished is reset, also one left out of a shortened last step.
        return self._reset_finished(next_observations, terminated | truncated)

    def _reset_finished(self, next_observations: np.ndarray, done: np.ndarray) -> np.ndarray:
        """Reset the envs whose episode ended and label their first observations; the rest keep s'."""
        if not done.any():
            return next_observations
        reset_observations, _ = self.envs.reset(options={"reset_mask": done})
        observations = next_observations.copy()
        observations[done] = reset_observations[done]
        for i in np.flatnonzero(done):
            self.learners.start_segment(observations[i], env_source(int(i)))
        return observations

    def close(self) -> None:
        """Close the vector env (and its worker processes)."""
        self.envs.close()

    def summary_extras(self) -> dict[str, Any]:
        """The vector settings, appended to summary.json."""
        return {
            "num_envs": self.num_envs,
            "vector_env": "async" if self.asynchronous else "sync",
            "q_updates_per_vector_step": self.updates_per_step,
        }
