"""The in-process reference trainer: env, DQN agent and fear learner in one loop.

It runs the same core objects with the same per-step order as the ROS pipeline
(env step -> replay -> fear labelling and update -> replica refresh -> Q update -> act),
so for one config and seed the two produce the same learning.

The pieces every in-process trainer shares live here as well: :class:`Learners` (the agent, the
fear learner and the agent's replica of F, with the per-step learning rule) and :func:`run_training`
(the loop around the steps: progress bar, checkpoints, SIGTERM, result files). The vectorised
trainer (:mod:`fear_ros.core.vector_trainer`) drives them with N envs instead of one.
"""

from __future__ import annotations

import signal
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

import numpy as np
import torch

from fear_ros.config import ExperimentConfig, experiment_to_dict
from fear_ros.core.checkpoint import (
    AGENT_CHECKPOINT,
    AGENT_FORMAT,
    FEAR_CHECKPOINT,
    FEAR_FORMAT,
    load_checkpoint,
    restoring_from,
    save_agent_checkpoint,
    save_fear_checkpoint,
)
from fear_ros.core.device import configure_torch, select_device
from fear_ros.core.dqn import DQNAgent
from fear_ros.core.fear import FearLearner, FearModel, build_fear_model
from fear_ros.core.metrics import RunRecorder, StepTimer
from fear_ros.core.progress import PROGRESS_INTERVAL, TrainingProgress
from fear_ros.core.schedules import is_due
from fear_ros.core.seeding import derive_seed
from fear_ros.envs.factory import describe_env, make_env


@dataclass
class Learners:
    """The learning side of a run: the DQN agent, the fear learner, and the agent's replica of F."""

    agent: DQNAgent
    fear: FearLearner
    #: The agent reads F from a replica refreshed every ``fear_sync_interval`` steps, exactly as
    #: agent_node reads the snapshots fear_node publishes.
    fear_replica: FearModel

    @classmethod
    def build(cls, config: ExperimentConfig, env_spec: dict[str, Any], device: torch.device) -> Learners:
        """Agent, fear learner and replica for an env described by :func:`describe_env`."""
        shape, dtype = tuple(env_spec["observation_shape"]), env_spec["observation_dtype"]
        return cls(
            agent=DQNAgent(config.common, config.agent, shape, dtype, env_spec["num_actions"], device),
            fear=FearLearner(config.common, config.fear, shape, dtype, device),
            fear_replica=build_fear_model(config.common, config.fear, shape, dtype, device),
        )

    def learn(self, step: int, fear_sync_interval: int) -> None:
        """After env step ``step`` (1-based): fear update, replica refresh and Q update, each if due."""
        self.fear.train_step(step)
        if is_due(step, fear_sync_interval):
            self.fear_replica.copy_from(self.fear.model)
        self.agent.train_step(step, self.fear_replica)

    def save(self, output_dir: Path, step: int, recorder: RunRecorder, config: ExperimentConfig) -> None:
        """Write agent.pt and fear.pt (atomically) into ``output_dir``."""
        document = experiment_to_dict(config)
        save_fear_checkpoint(output_dir, step, self.fear.state_dict(), document)
        save_agent_checkpoint(
            output_dir,
            step,
            self.agent.state_dict(),
            self.fear_replica.state_dict()["network"],
            recorder.state_dict(),
            document,
        )

    def counters(self) -> dict[str, int]:
        """How much learning happened (summary.json entries)."""
        return {
            "fear_updates": self.fear.updates,
            "q_updates": self.agent.updates,
            "danger_states": len(self.fear.buffers.danger),
            "safe_states": len(self.fear.buffers.safe),
        }


class SteppedRun(Protocol):
    """What :func:`run_training` drives: a trainer that advances its env(s) and counts env steps."""

    config: ExperimentConfig
    step: int
    learners: Learners
    recorder: RunRecorder

    def start_episodes(self) -> np.ndarray:
        """Reset the env(s) and label the first observation(s); return what to act from."""

    def advance(self, observation: np.ndarray) -> np.ndarray:
        """Take env step(s), learn, record; return what to act from next (``step`` grows by >= 1)."""

    def save(self) -> None:
        """Write the checkpoints."""

    def close(self) -> None:
        """Close the env(s)."""

    def summary_extras(self) -> dict[str, Any]:
        """Trainer-specific entries appended to summary.json."""


def run_training(run: SteppedRun, progress: bool) -> dict:
    """Train ``run`` up to ``total_steps``; on Ctrl-C or SIGTERM stop early, still writing checkpoints and results."""
    config = run.config
    total = config.agent.total_steps
    run.recorder.start_file(append=run.step > 0)
    bar = TrainingProgress(total, initial=run.step, enabled=progress)
    previous_handler = signal.signal(signal.SIGTERM, raise_keyboard_interrupt)
    observation = run.start_episodes()
    timer = StepTimer(run.step, config.agent.learning_starts)
    interrupted = False
    try:
        while run.step < total:
            before = run.step
            observation = run.advance(observation)
            timer.tick(run.step)
            if passed_multiple(before, run.step, PROGRESS_INTERVAL) or run.step == total:
                agent = run.learners.agent
                bar.update(
                    run.step,
                    len(run.recorder.catastrophe_steps),
                    agent.fear_factor(run.step),
                    run.recorder.recent_return(),
                )
            if passed_multiple(before, run.step, config.agent.checkpoint_interval):
                run.save()
    except KeyboardInterrupt:
        interrupted = True
    finally:
        signal.signal(signal.SIGTERM, previous_handler)
        bar.close()
    rates = timer.rates(run.step)
    run.save()
    run.close()
    extra = {
        "env_id": config.env.env_id,
        "interrupted": interrupted,
        **run.learners.counters(),
        "steps_per_second_after_learning_starts": rates["steps_per_second_after_learning_starts"],
        **run.summary_extras(),
    }
    return run.recorder.finish(rates["steps_per_second"], extra)


def passed_multiple(before: int, after: int, interval: int) -> bool:
    """True when a positive multiple of ``interval`` lies in (before, after] (``is_due`` for steps of any size)."""
    return interval > 0 and after > before >= 0 and after // interval > before // interval


class Trainer:
    """Trains one IF-DQN (or, with fear_factor 0, DQN) agent on one environment."""

    def __init__(self, config: ExperimentConfig, output_dir: str | Path, source: str = "in-process") -> None:
        self.config = config
        self.output_dir = Path(output_dir)
        configure_torch(config.common.torch_threads)
        self.device = select_device(config.common.device)
        self.env = make_env(config.env, seed=derive_seed(config.common.seed, "env"))
        self.learners = Learners.build(config, describe_env(self.env), self.device)
        self.agent, self.fear, self.fear_replica = self.learners.agent, self.learners.fear, self.learners.fear_replica
        self.recorder = RunRecorder(
            self.output_dir, config.agent.total_steps, config.agent.fear_factor, config.common.seed, source
        )
        self.recorder.env_id = config.env.env_id
        self.step = 0

    def save(self) -> None:
        """Write agent.pt and fear.pt (atomically) into the output directory."""
        self.learners.save(self.output_dir, self.step, self.recorder, self.config)

    def resume(self, run_dir: str | Path) -> None:
        """Continue from the checkpoints in ``run_dir`` (a new episode starts; the env state is not saved)."""
        run_dir = Path(run_dir)
        agent_state = load_checkpoint(run_dir / AGENT_CHECKPOINT, AGENT_FORMAT)
        fear_state = load_checkpoint(run_dir / FEAR_CHECKPOINT, FEAR_FORMAT)
        with restoring_from(run_dir):
            self.agent.load_state_dict(agent_state["agent"])
            self.fear_replica.network.load_state_dict(agent_state["fear_replica"])
            self.recorder.load_state_dict(agent_state["recorder"])
            self.fear.load_state_dict(fear_state["fear"])
        self.step = int(agent_state["step"])

    def run(self, progress: bool = True) -> dict:
        """Train up to ``total_steps``; on Ctrl-C or SIGTERM stop early, still writing checkpoints and results."""
        return run_training(self, progress)

    def start_episodes(self) -> np.ndarray:
        """Reset the env with the run's seed and label its first observation."""
        observation, _ = self.env.reset(seed=derive_seed(self.config.common.seed, "env"))
        self.fear.record(observation, False, False, False)
        return observation

    def advance(self, observation: np.ndarray) -> np.ndarray:
        """One env step in the pipeline's order; returns the observation to act from next."""
        agent, fear = self.agent, self.fear
        action = agent.act(observation, self.step)
        next_observation, reward, terminated, truncated, info = self.env.step(action)
        catastrophe = bool(info["catastrophe"])
        self.step += 1
        agent.observe(observation, action, float(reward), next_observation, terminated, truncated, catastrophe)
        fear.record(next_observation, catastrophe, terminated, truncated)
        self.learners.learn(self.step, self.config.common.fear_sync_interval)
        episode_over = terminated or truncated
        self.recorder.on_step(
            self.step, float(reward), catastrophe, episode_over, agent.fear_factor(self.step), agent.epsilon(self.step)
        )
        if episode_over:
            next_observation, _ = self.env.reset()
            fear.record(next_observation, False, False, False)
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
