"""The in-process reference trainer: env, DQN agent and fear learner in one loop.

It runs the same core objects with the same per-step order as the ROS pipeline
(env step -> replay -> fear labelling and update -> replica refresh -> Q update -> act),
so for one config and seed the two produce the same learning.
"""

from __future__ import annotations

import signal
from pathlib import Path

import numpy as np

from fear_ros.config import ExperimentConfig, experiment_to_dict
from fear_ros.core.checkpoint import (
    AGENT_CHECKPOINT,
    FEAR_CHECKPOINT,
    load_checkpoint,
    save_agent_checkpoint,
    save_fear_checkpoint,
)
from fear_ros.core.device import configure_torch, select_device
from fear_ros.core.dqn import DQNAgent
from fear_ros.core.fear import FearLearner, build_fear_model
from fear_ros.core.metrics import RunRecorder, StepTimer
from fear_ros.core.progress import TrainingProgress
from fear_ros.core.schedules import is_due
from fear_ros.core.seeding import derive_seed
from fear_ros.envs.factory import describe_env, make_env


class Trainer:
    """Trains one IF-DQN (or, with fear_factor 0, DQN) agent on one environment."""

    def __init__(self, config: ExperimentConfig, output_dir: str | Path, source: str = "in-process") -> None:
        self.config = config
        self.output_dir = Path(output_dir)
        configure_torch(config.common.torch_threads)
        self.device = select_device(config.common.device)
        self.env = make_env(config.env, seed=derive_seed(config.common.seed, "env"))
        spec = describe_env(self.env)
        shape, dtype = tuple(spec["observation_shape"]), spec["observation_dtype"]
        self.agent = DQNAgent(config.common, config.agent, shape, dtype, spec["num_actions"], self.device)
        self.fear = FearLearner(config.common, config.fear, shape, dtype, self.device)
        # The agent reads F from a replica refreshed every fear_sync_interval steps, exactly as
        # agent_node reads the snapshots fear_node publishes.
        self.fear_replica = build_fear_model(config.common, config.fear, shape, dtype, self.device)
        self.recorder = RunRecorder(
            self.output_dir, config.agent.total_steps, config.agent.fear_factor, config.common.seed, source
        )
        self.step = 0

    def save(self) -> None:
        """Write agent.pt and fear.pt (atomically) into the output directory."""
        document = experiment_to_dict(self.config)
        save_fear_checkpoint(self.output_dir, self.step, self.fear.state_dict(), document)
        save_agent_checkpoint(
            self.output_dir,
            self.step,
            self.agent.state_dict(),
            self.fear_replica.state_dict()["network"],
            self.recorder.state_dict(),
            document,
        )

    def resume(self, run_dir: str | Path) -> None:
        """Continue from the checkpoints in ``run_dir`` (a new episode starts; the env state is not saved)."""
        run_dir = Path(run_dir)
        agent_state = load_checkpoint(run_dir / AGENT_CHECKPOINT)
        fear_state = load_checkpoint(run_dir / FEAR_CHECKPOINT)
        self.agent.load_state_dict(agent_state["agent"])
        self.fear_replica.network.load_state_dict(agent_state["fear_replica"])
        self.recorder.load_state_dict(agent_state["recorder"])
        self.fear.load_state_dict(fear_state["fear"])
        self.step = int(agent_state["step"])

    def run(self, progress: bool = True) -> dict:
        """Train up to ``total_steps``; on Ctrl-C or SIGTERM stop early, still writing checkpoints and results."""
        config = self.config
        total = config.agent.total_steps
        self.recorder.start_file(append=self.step > 0)
        bar = TrainingProgress(total, initial=self.step, enabled=progress)
        previous_handler = signal.signal(signal.SIGTERM, _raise_keyboard_interrupt)
        observation, _ = self.env.reset(seed=derive_seed(config.common.seed, "env"))
        self.fear.record(observation, False, False, False)
        timer = StepTimer(self.step, config.agent.learning_starts)
        interrupted = False
        try:
            while self.step < total:
                observation = self._one_step(observation)
                timer.tick(self.step)
                if self.step % 200 == 0 or self.step == total:
                    bar.update(
                        self.step,
                        len(self.recorder.catastrophe_steps),
                        self.agent.fear_factor(self.step),
                        self.recorder.recent_return(),
                    )
                if is_due(self.step, config.agent.checkpoint_interval):
                    self.save()
        except KeyboardInterrupt:
            interrupted = True
        finally:
            signal.signal(signal.SIGTERM, previous_handler)
            bar.close()
        rates = timer.rates(self.step)
        self.save()
        self.env.close()
        extra = {
            "env_id": config.env.env_id,
            "interrupted": interrupted,
            "fear_updates": self.fear.updates,
            "q_updates": self.agent.updates,
            "danger_states": len(self.fear.buffers.danger),
            "safe_states": len(self.fear.buffers.safe),
            "steps_per_second_after_learning_starts": rates["steps_per_second_after_learning_starts"],
        }
        return self.recorder.finish(rates["steps_per_second"], extra)

    def _one_step(self, observation: np.ndarray) -> np.ndarray:
        """One env step in the pipeline's order; returns the observation to act from next."""
        agent, fear = self.agent, self.fear
        action = agent.act(observation, self.step)
        next_observation, reward, terminated, truncated, info = self.env.step(action)
        catastrophe = bool(info["catastrophe"])
        self.step += 1
        agent.observe(observation, action, float(reward), next_observation, terminated, truncated, catastrophe)
        fear.record(next_observation, catastrophe, terminated, truncated)
        fear.train_step(self.step)
        if is_due(self.step, self.config.common.fear_sync_interval):
            self.fear_replica.copy_from(fear.model)
        agent.train_step(self.step, self.fear_replica)
        episode_over = terminated or truncated
        self.recorder.on_step(
            self.step, float(reward), catastrophe, episode_over, agent.fear_factor(self.step), agent.epsilon(self.step)
        )
        if episode_over:
            next_observation, _ = self.env.reset()
            fear.record(next_observation, False, False, False)
        return next_observation


def _raise_keyboard_interrupt(signum, frame) -> None:
    """SIGTERM ends a run the way Ctrl-C does (final checkpoint and results written)."""
    raise KeyboardInterrupt
