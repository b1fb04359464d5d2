"""The agent's learning rule for one env step, the same wherever the agent runs.

Per env step (or real-time tick), in this order:

1. :meth:`LearningStep.record` counts the step, stores the transition in the replay buffer and
   accounts it in the run's metrics (reward, catastrophe, and that step's λ_t and ε);
2. the caller brings F up to date for this step: in process, the fear learner labels s', trains and
   refreshes the agent's replica (:class:`fear_ros.core.trainer.Learners`); agent_node waits for
   fear_node's snapshot of this step;
3. :meth:`LearningStep.train` makes the Q update and target sync (if due), then the checkpoint (if
   due); :attr:`LearningStep.finished` tells when ``total_steps`` is reached.

The reference trainer, the vector trainer, agent_node and its real-time driver all call these two
methods, so their learning cannot drift apart (the pipeline's metrics.csv is byte-identical to the
trainer's).
"""

from __future__ import annotations

from collections.abc import Callable, Hashable

from fear_ros.config import AgentConfig
from fear_ros.core.dqn import DQNAgent
from fear_ros.core.fear import FearModel
from fear_ros.core.metrics import RunRecorder, StepTimer
from fear_ros.core.schedules import is_due
from fear_ros.records import Transition


class LearningStep:
    """Steps counted, transitions stored and accounted, Q updates and checkpoints made when due.

    Args:
        agent: The DQN agent whose replay and networks learn.
        recorder: The run's metrics (metrics.csv, summary.json).
        config: The agent's schedule: ``total_steps``, ``learning_starts``, ``checkpoint_interval``.
        save: Writes the checkpoint(s); called every ``checkpoint_interval`` steps.
    """

    def __init__(self, agent: DQNAgent, recorder: RunRecorder, config: AgentConfig, save: Callable[[], None]) -> None:
        self.agent = agent
        self.recorder = recorder
        self.config = config
        self.save = save
        #: Env steps (ticks) learned from so far, over every source.
        self.step = 0
        self.timer = StepTimer(0, config.learning_starts)

    def resume_at(self, step: int) -> None:
        """Continue counting from a checkpoint's ``step`` (throughput is measured from here)."""
        self.step = step
        self.timer = StepTimer(step, self.config.learning_starts)

    @property
    def finished(self) -> bool:
        """Whether ``total_steps`` steps have been recorded (the caller still trains on the last one)."""
        return self.step >= self.config.total_steps

    def record(self, transition: Transition, source: Hashable = 0) -> int:
        """Count one env step of ``source`` (an env, a robot), store and account it; returns its step number."""
        self.step += 1
        self.agent.observe(transition)
        self.recorder.on_step(
            self.step,
            transition.reward,
            transition.catastrophe,
            transition.ends_episode,
            self.agent.fear_factor(self.step),
            self.agent.epsilon(self.step),
            source,
        )
        return self.step

    def train(self, fear_model: FearModel | None) -> None:
        """The current step's Q update with F = ``fear_model`` (if due), then its checkpoint (if due)."""
        self.agent.train_step(self.step, fear_model)
        self.timer.tick(self.step)
        if is_due(self.step, self.config.checkpoint_interval):
            self.save()

    def rates(self) -> dict[str, float | None]:
        """Steps per second, overall and after ``learning_starts`` (summary.json)."""
        return self.timer.rates(self.step)
