"""The in-process reference trainer: env, DQN agent and fear learner in one loop.

It runs the same core objects with the same per-step order as the ROS pipeline
(env step -> replay -> fear labelling and update -> replica refresh -> Q update -> act),
so for one config and seed the two produce the same learning.

The pieces every in-process trainer shares live here as well: :class:`Learners` (the agent with its
:class:`~fear_ros.core.learning_step.LearningStep`, the fear learner and the agent's replica of F)
and :func:`run_training` (the loop around the steps: progress bar, SIGTERM, result files). The vectorised
trainer (:mod:`fear_ros.core.vector_trainer`) drives them with N envs instead of one.
"""

from __future__ import annotations

import signal
from collections.abc import Hashable
from pathlib import Path
from typing import Any, Protocol

import numpy as np
import torch

from fear_ros.config import ConfigError, ExperimentConfig, experiment_to_dict
from fear_ros.core.checkpoint import (
    AGENT_CHECKPOINT,
    AGENT_FORMAT,
    COMMAND_FEAR_KEY,
    FEAR_CHECKPOINT,
    FEAR_FORMAT,
    load_checkpoint,
    restoring_from,
    save_agent_checkpoint,
    save_fear_checkpoint,
)
from fear_ros.core.command_fear import TWIST, CommandEncoding, CommandFearLearner, command_state_size
from fear_ros.core.device import configure_torch, select_device
from fear_ros.core.dqn import DQNAgent
from fear_ros.core.fear import BalancedLearner, FearLearner, build_fear_model
from fear_ros.core.gradient_step import PendingUpdate, apply_updates
from fear_ros.core.learning_step import LearningStep
from fear_ros.core.metrics import RunRecorder
from fear_ros.core.progress import PROGRESS_INTERVAL, TrainingProgress
from fear_ros.core.schedules import is_due
from fear_ros.core.seeding import derive_seed
from fear_ros.core.update_thread import UpdateThread
from fear_ros.envs.catastrophe import CATASTROPHE_KEY
from fear_ros.envs.factory import describe_env, make_env
from fear_ros.records import EnvInfo, Transition


class Learners:
    """The learning side of an in-process run: the agent with its :class:`LearningStep`, the fear
    learner, the agent's replica of F, and, with ``command_fear``, the learner of F(s, u).

    Args:
        config: The experiment.
        env_info: The env's spaces.
        device: Where the networks live.
        recorder: The run's metrics.
        output_dir: Where agent.pt and fear.pt are written.
    """

    def __init__(
        self,
        config: ExperimentConfig,
        env_info: EnvInfo,
        device: torch.device,
        recorder: RunRecorder,
        output_dir: Path,
    ) -> None:
        shape, dtype = env_info.observation_shape, env_info.observation_dtype
        self.config = config
        self.output_dir = output_dir
        self.recorder = recorder
        self.agent = DQNAgent(config.common, config.agent, shape, dtype, env_info.num_actions, device)
        self.fear = FearLearner(config.common, config.fear, shape, dtype, device)
        #: The agent reads F from a replica refreshed every ``fear_sync_interval`` steps, exactly as
        #: agent_node reads the snapshots fear_node publishes.
        self.fear_replica = build_fear_model(config.common, config.fear, shape, dtype, device)
        self.learning = LearningStep(self.agent, recorder, config.agent, self.save)
        #: F(s, u) on (state, executed action) pairs; None unless ``command_fear`` is on.
        self.command_fear = build_command_fear_learner(config, env_info, device)
        #: Where F's updates run beside the Q update; None (``fear_update_thread`` off): with it, in one call.
        self.update_thread = UpdateThread(config.common.torch_threads) if config.fear.fear_update_thread else None

    def start_segment(self, observation: np.ndarray, source: Hashable = 0) -> None:
        """Label the first observation of an episode of ``source``."""
        self.fear.record(observation, False, False, False, source)

    def step(self, transition: Transition, source: Hashable = 0) -> None:
        """One env step of ``source``, in the pipeline's order: replay and metrics, fear labelling and
        update, replica refresh, Q update, checkpoint."""
        step = self.learning.record(transition, source)
        self.fear.record(
            transition.next_observation, transition.catastrophe, transition.terminated, transition.truncated, source
        )
        learners: list[BalancedLearner] = [self.fear]
        if self.command_fear is not None:
            self.command_fear.observe(
                transition.observation,
                transition.action,
                transition.catastrophe,
                transition.terminated,
                transition.truncated,
                source,
            )
            learners.append(self.command_fear)
        # Each learner's draws are its own seeded stream, made here in step order wherever its update runs.
        batches = [(learner, batch) for learner in learners if (batch := learner.pending_batch(step)) is not None]

        def fear_updates() -> list[PendingUpdate]:
            return [learner.update_on(batch) for learner, batch in batches]

        if is_due(step, self.config.common.fear_sync_interval):
            # The replica copies F after this step's update, and Q's targets read the copy: F first.
            self.wait_for_fear_updates()
            apply_updates(fear_updates())
            self.fear_replica.copy_from(self.fear.model)
            self.learning.train(self.fear_replica)
        elif self.update_thread is not None:
            # F's updates go to the thread once it has F(s') of the Q batch (the replica's: not F).
            if batches:
                self.update_thread.start(fear_updates)
            self.learning.train(self.fear_replica, fear_scorer=self.update_thread)
            self.update_thread.flush()
        else:
            # F's and Q's updates are independent: one backward and one Adam call for all.
            self.learning.train(self.fear_replica, fear_updates())

    def wait_for_fear_updates(self) -> None:
        """Until F's updates on the update thread (if any) are made: before F is copied, saved or read."""
        if self.update_thread is not None:
            self.update_thread.wait()

    def close(self) -> None:
        """Stop the update thread (its last updates made)."""
        if self.update_thread is not None:
            self.update_thread.close()

    def save(self) -> None:
        """Write agent.pt and fear.pt (atomically) into the output directory."""
        self.wait_for_fear_updates()
        document = experiment_to_dict(self.config)
        step = self.learning.step
        command_fear = None if self.command_fear is None else self.command_fear.state_dict()
        save_fear_checkpoint(self.output_dir, step, self.fear.state_dict(), document, command_fear_state=command_fear)
        save_agent_checkpoint(
            self.output_dir,
            step,
            self.agent.state_dict(),
            self.fear_replica.state_dict()["network"],
            self.recorder.state_dict(),
            document,
        )

    def resume(self, run_dir: Path) -> None:
        """Continue from the checkpoints in ``run_dir``."""
        agent_state = load_checkpoint(run_dir / AGENT_CHECKPOINT, AGENT_FORMAT)
        fear_state = load_checkpoint(run_dir / FEAR_CHECKPOINT, FEAR_FORMAT)
        with restoring_from(run_dir):
            self.agent.load_state_dict(agent_state["agent"])
            self.fear_replica.network.load_state_dict(agent_state["fear_replica"])
            self.recorder.load_state_dict(agent_state["recorder"])
            self.fear.load_state_dict(fear_state["fear"])
            # A checkpoint from before command_fear was turned on has none: F(s, u) starts empty.
            if self.command_fear is not None and COMMAND_FEAR_KEY in fear_state:
                self.command_fear.load_state_dict(fear_state[COMMAND_FEAR_KEY])
        self.learning.resume_at(int(agent_state["step"]))

    def counters(self) -> dict[str, int]:
        """How much learning happened (summary.json entries)."""
        counters = {
            "fear_updates": self.fear.updates,
            "q_updates": self.agent.updates,
            "danger_states": len(self.fear.buffers.danger),
            "safe_states": len(self.fear.buffers.safe),
        }
        if self.command_fear is not None:
            counters.update(
                command_fear_updates=self.command_fear.updates,
                command_danger_pairs=len(self.command_fear.buffers.danger),
                command_safe_pairs=len(self.command_fear.buffers.safe),
            )
        return counters


def build_command_fear_learner(
    config: ExperimentConfig, env_info: EnvInfo, device: torch.device
) -> CommandFearLearner | None:
    """F(s, u)'s learner for an in-process run when ``command_fear`` is on: one-hot over the env's actions.

    In-process the executed command is the action index, so only the discrete encoding fits; a twist
    encoding is for a robot's ``cmd_vel``, which only fear_node sees.
    """
    if not config.fear.command_fear:
        return None
    if config.fear.command_encoding == TWIST:
        raise ConfigError(
            "command_encoding 'twist' needs a robot's cmd_vel (fear_node); in-process runs execute discrete "
            "actions: use command_encoding 'discrete'"
        )
    state_size = command_state_size(env_info.observation_shape, env_info.observation_dtype)
    encoding = CommandEncoding.discrete(env_info.num_actions)
    return CommandFearLearner(config.common, config.fear, state_size, encoding, device)


class SteppedRun(Protocol):
    """What :func:`run_training` drives: a trainer that advances its env(s) through its :class:`Learners`."""

    config: ExperimentConfig
    learners: Learners

    def start_episodes(self) -> np.ndarray:
        """Reset the env(s) and label the first observation(s); return what to act from."""

    def advance(self, observation: np.ndarray) -> np.ndarray:
        """Take env step(s) and learn from them; return what to act from next (>= 1 step learned)."""

    def close(self) -> None:
        """Close the env(s)."""

    def summary_extras(self) -> dict[str, Any]:
        """Trainer-specific entries appended to summary.json."""


def run_training(run: SteppedRun, progress: bool) -> dict:
    """Train ``run`` up to ``total_steps``; on Ctrl-C or SIGTERM stop early, still writing checkpoints and results."""
    config, learners = run.config, run.learners
    learning, recorder = learners.learning, learners.recorder
    recorder.start_file(append=learning.step > 0)
    bar = TrainingProgress(config.agent.total_steps, initial=learning.step, enabled=progress)
    previous_handler = signal.signal(signal.SIGTERM, raise_keyboard_interrupt)
    observation = run.start_episodes()
    interrupted = False
    try:
        while not learning.finished:
            before = learning.step
            observation = run.advance(observation)
            if passed_multiple(before, learning.step, PROGRESS_INTERVAL) or learning.finished:
                bar.update(
                    learning.step,
                    len(recorder.catastrophe_steps),
                    learners.agent.fear_factor(learning.step),
                    recorder.recent_return(),
                )
    except KeyboardInterrupt:
        interrupted = True
    finally:
        signal.signal(signal.SIGTERM, previous_handler)
        bar.close()
    rates = learning.rates()
    steps_per_second = rates.pop("steps_per_second")
    learners.save()
    learners.close()
    run.close()
    extra = {
        "env_id": config.env.env_id,
        "interrupted": interrupted,
        **learners.counters(),
        **rates,
        **run.summary_extras(),
    }
    return recorder.finish(steps_per_second, extra)


def passed_multiple(before: int, after: int, interval: int) -> bool:
    """True when a positive multiple of ``interval`` lies in (before, after] (``is_due`` for steps of any size)."""
    return interval > 0 and after > before >= 0 and after // interval > before // interval


def build_learners(config: ExperimentConfig, env_info: EnvInfo, output_dir: Path, source: str) -> Learners:
    """Torch set up as configured, the run's recorder, and the learners for an env described by ``env_info``."""
    configure_torch(config.common.torch_threads)
    recorder = RunRecorder(output_dir, config.agent.total_steps, config.agent.fear_factor, config.common.seed, source)
    recorder.env_id = config.env.env_id
    return Learners(config, env_info, select_device(config.common.device), recorder, output_dir)


class Trainer:
    """Trains one IF-DQN (or, with fear_factor 0, DQN) agent on one environment."""

    def __init__(self, config: ExperimentConfig, output_dir: str | Path, source: str = "in-process") -> None:
        self.config = config
        self.output_dir = Path(output_dir)
        self.env = make_env(config.env, seed=derive_seed(config.common.seed, "env"))
        self.learners = build_learners(config, describe_env(self.env, config.env.env_id), self.output_dir, source)
        self.agent, self.fear = self.learners.agent, self.learners.fear
        self.device = self.agent.device

    @property
    def step(self) -> int:
        """Env steps taken so far."""
        return self.learners.learning.step

    def resume(self, run_dir: str | Path) -> None:
        """Continue from the checkpoints in ``run_dir`` (a new episode starts; the env state is not saved)."""
        self.learners.resume(Path(run_dir))

    def run(self, progress: bool = True) -> dict:
        """Train up to ``total_steps``; on Ctrl-C or SIGTERM stop early, still writing checkpoints and results."""
        return run_training(self, progress)

    def start_episodes(self) -> np.ndarray:
        """Reset the env with the run's seed and label its first observation."""
        observation, _ = self.env.reset(seed=derive_seed(self.config.common.seed, "env"))
        self.learners.start_segment(observation)
        return observation

    def advance(self, observation: np.ndarray) -> np.ndarray:
        """One env step in the pipeline's order; returns the observation to act from next."""
        action = self.agent.act(observation, self.step)
        next_observation, reward, terminated, truncated, info = self.env.step(action)
        transition = Transition(
            observation, action, float(reward), next_observation, terminated, truncated, bool(info[CATASTROPHE_KEY])
        )
        self.learners.step(transition)
        if transition.ends_episode:
            next_observation, _ = self.env.reset()
            self.learners.start_segment(next_observation)
        return next_observation

    def close(self) -> None:
        """Close the env."""
        self.env.close()

    def summary_extras(self) -> dict[str, Any]:
        """The single-env trainer adds nothing to the common summary."""
        return {}


def raise_keyboard_interrupt(signum, frame) -> None:
    """SIGTERM ends a run the way Ctrl-C does (final checkpoint and results written)."""
    raise KeyboardInterrupt
