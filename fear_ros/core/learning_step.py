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

Behind a run-time shield the command executed can differ from the one the agent proposed;
:func:`replay_transitions` decides what the replay stores for such a step (the step itself is counted
and accounted once, as it happened).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Hashable, Sequence

from fear_ros.config import AgentConfig
from fear_ros.core.dqn import DQNAgent, FearScorer
from fear_ros.core.fear import FearModel
from fear_ros.core.gradient_step import PendingUpdate, apply_updates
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

    def record(self, transition: Transition, source: Hashable = 0, replay: Sequence[Transition] | None = None) -> int:
        """Count one env step of ``source`` (an env, a robot), store and account it; returns its step number.

        ``replay``: what the replay buffer stores for this step instead of ``transition`` (see
        :func:`replay_transitions`; may be empty); the metrics always account ``transition``.
        """
        self.step += 1
        for stored in (transition,) if replay is None else replay:
            self.agent.observe(stored)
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

    def train(
        self,
        fear_model: FearModel | None,
        fear_updates: Sequence[PendingUpdate] = (),
        fear_scorer: FearScorer | None = None,
    ) -> None:
        """The current step's Q update with F = ``fear_model`` (if due), target sync, then checkpoint (if due).

        ``fear_updates``: the fear learners' updates of this step, not yet made (in process); they are made
        with the Q update in one backward and one optimizer call (:func:`apply_updates`: the same result as
        making them first, as long as ``fear_model`` is not one of the models they update). ``fear_scorer``:
        where F(s') for the targets is computed, if not here (:meth:`DQNAgent.compute_targets`).
        """
        update = self.agent.pending_update(self.step, fear_model, fear_scorer)
        apply_updates([*fear_updates, update] if update is not None else fear_updates)
        self.agent.sync_target(self.step)
        self.timer.tick(self.step)
        if is_due(self.step, self.config.checkpoint_interval):
            self.save()

    def rates(self) -> dict[str, float | None]:
        """Steps per second, overall and after ``learning_starts``, and when learning started and the last
        step ran (summary.json: :meth:`StepTimer.rates`)."""
        return self.timer.rates(self.step)


#: ``replaced_command_learning`` choices: what the replay stores when the shield replaced the agent's command.
STORE_EXECUTED = "executed"
STORE_PROPOSED = "proposed"
REPLACED_COMMAND_LEARNING = (STORE_EXECUTED, STORE_PROPOSED)


def replay_transitions(
    step: Transition, executed_action: int | None, replaced: bool, store: str, penalty: float
) -> list[Transition]:
    """The transitions the replay stores for one step; ``step.action`` is the action the agent proposed.

    Args:
        step: The step as it happened (s, proposed a, r, s', flags).
        executed_action: The action index that was executed; None when no action of the agent's set is
            known to have run (a twist the shield chose off the table, or none heard).
        replaced: The executed command is known and differs from the proposed one.
        store: ``"executed"``: Q learns (s, executed a, r, s') -- the action that produced r and s' --, and
            nothing when no action of the set ran (crediting the nearest one would teach Q that the motion
            the shield blocked had the safe outcome the shield's motion had); ``"proposed"``: (s, proposed a,
            r, s'), what an agent unaware of the shield stores (the shield's save is credited to the blocked
            action).
        penalty: HIRL's blocker (Saunders et al., 2017): when replaced, the proposed action is also stored
            with ``r - penalty`` (with ``"proposed"``, its one transition gets it); 0 = none.
    """
    if store not in REPLACED_COMMAND_LEARNING:
        raise ValueError(f"unknown replaced_command_learning {store!r}; use one of {REPLACED_COMMAND_LEARNING}")
    penalised = dataclasses.replace(step, reward=step.reward - penalty)
    if store == STORE_PROPOSED:
        return [penalised if replaced and penalty else step]
    stored = [] if executed_action is None else [dataclasses.replace(step, action=int(executed_action))]
    if replaced and penalty:
        stored.append(penalised)
    return stored
