"""The vectorised in-process trainer: N copies of the env, one agent, one fear learner, one replay.

Each *vector step* acts for all N envs with one batched forward pass of the Q-network, steps them
together through gymnasium's vector API, and then treats the N results as N consecutive env steps
of the single-env :class:`fear_ros.core.trainer.Trainer`: every transition goes into the shared
replay, every env's observations are labelled in their own danger/safe segments (``source="env<i>"``,
so a catastrophe in env 3 never marks env 5's states), and the learning rule runs once per env step
(:meth:`Learners.learn` for each of the N step numbers). Q updates every ``train_frequency`` env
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
from dataclasses import dataclass
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import numpy as np
import torch
from gymnasium.vector import AsyncVectorEnv, AutoresetMode, SyncVectorEnv, VectorEnv

from fear_ros.config import EnvConfig, ExperimentConfig
from fear_ros.core.device import configure_torch, select_device
from fear_ros.core.dqn import DQNAgent
from fear_ros.core.fear import FearLearner
from fear_ros.core.metrics import RunRecorder
from fear_ros.core.seeding import derive_seed
from fear_ros.core.trainer import Learners, run_training
from fear_ros.envs.catastrophe import CATASTROPHE_KEY
from fear_ros.envs.factory import describe_env, make_env


@dataclass
class VectorTransition:
    """One vector step's transitions, entry i belonging to env i."""

    observations: np.ndarray
    actions: np.ndarray
    rewards: np.ndarray
    #: The true s' of every env, including the final observation of an episode that just ended.
    next_observations: np.ndarray
    terminated: np.ndarray
    truncated: np.ndarray
    catastrophes: np.ndarray

    def __len__(self) -> int:
        return len(self.actions)

    def head(self, count: int) -> VectorTransition:
        """The transitions of the first ``count`` envs (the last vector step may need fewer than N)."""
        return VectorTransition(
            self.observations[:count],
            self.actions[:count],
            self.rewards[:count],
            self.next_observations[:count],
            self.terminated[:count],
            self.truncated[:count],
            self.catastrophes[:count],
        )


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


def describe_vector_env(envs: VectorEnv) -> dict[str, Any]:
    """:func:`describe_env` of one sub-env (it reads only the two spaces)."""
    return describe_env(
        SimpleNamespace(observation_space=envs.single_observation_space, action_space=envs.single_action_space)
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


def store_transitions(agent: DQNAgent, transition: VectorTransition) -> None:
    """Put every env's transition into the shared replay, env 0 first."""
    for i in range(len(transition)):
        agent.observe(
            transition.observations[i],
            int(transition.actions[i]),
            float(transition.rewards[i]),
            transition.next_observations[i],
            bool(transition.terminated[i]),
            bool(transition.truncated[i]),
            bool(transition.catastrophes[i]),
        )


def record_fear_per_env(fear: FearLearner, transition: VectorTransition) -> None:
    """Label every env's s' in that env's own segment, so danger windows never span two envs."""
    for i in range(len(transition)):
        fear.record(
            transition.next_observations[i],
            bool(transition.catastrophes[i]),
            bool(transition.terminated[i]),
            bool(transition.truncated[i]),
            source=env_source(i),
        )


def record_metrics(recorder: RunRecorder, agent: DQNAgent, transition: VectorTransition, first_step: int) -> None:
    """Account env i's step as env step ``first_step + i + 1``, in env i's own episode."""
    for i in range(len(transition)):
        step = first_step + i + 1
        recorder.on_step(
            step,
            float(transition.rewards[i]),
            bool(transition.catastrophes[i]),
            bool(transition.terminated[i] or transition.truncated[i]),
            agent.fear_factor(step),
            agent.epsilon(step),
            source=env_source(i),
        )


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
        configure_torch(config.common.torch_threads)
        self.device = select_device(config.common.device)
        self.learners = Learners.build(config, describe_vector_env(self.envs), self.device)
        self.agent, self.fear = self.learners.agent, self.learners.fear
        self.recorder = RunRecorder(
            self.output_dir, config.agent.total_steps, config.agent.fear_factor, config.common.seed, source
        )
        self.recorder.env_id = config.env.env_id
        self.step = 0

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
            self.fear.record(observations[i], False, False, False, source=env_source(i))
        return observations

    def advance(self, observations: np.ndarray) -> np.ndarray:
        """One vector step: act, step, store, label, learn once per env step, record; returns the next observations.

        The last vector step of a run counts only the envs it needs to reach exactly ``total_steps``.
        """
        stepped = self._step_envs(observations)
        transition = stepped.head(min(self.num_envs, self.config.agent.total_steps - self.step))
        first_step = self.step
        self.step += len(transition)
        store_transitions(self.agent, transition)
        record_fear_per_env(self.fear, transition)
        for step in range(first_step + 1, self.step + 1):
            self.learners.learn(step, self.config.common.fear_sync_interval)
        record_metrics(self.recorder, self.agent, transition, first_step)
        # Every env that finished is reset, also one left out of a shortened last step.
        return self._reset_finished(stepped.next_observations, stepped.terminated | stepped.truncated)

    def _step_envs(self, observations: np.ndarray) -> VectorTransition:
        """Act for all envs with one forward pass and step them; s' is each env's true next observation."""
        actions = act_batch(self.agent, observations, self.step)
        next_observations, rewards, terminated, truncated, infos = self.envs.step(actions)
        catastrophes = catastrophe_flags(infos, self.num_envs)
        return VectorTransition(observations, actions, rewards, next_observations, terminated, truncated, catastrophes)

    def _reset_finished(self, next_observations: np.ndarray, done: np.ndarray) -> np.ndarray:
        """Reset the envs whose episode ended and label their first observations; the rest keep s'."""
        if not done.any():
            return next_observations
        reset_observations, _ = self.envs.reset(options={"reset_mask": done})
        observations = next_observations.copy()
        observations[done] = reset_observations[done]
        for i in np.flatnonzero(done):
            self.fear.record(observations[i], False, False, False, source=env_source(int(i)))
        return observations

    def save(self) -> None:
        """Write agent.pt and fear.pt (atomically) into the output directory."""
        self.learners.save(self.output_dir, self.step, self.recorder, self.config)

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
