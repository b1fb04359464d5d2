"""The data every layer passes around: one transition, one step record, its episode event, the env's spaces.

Trainers, nodes, bags and message adapters all use these types (and no copies of them), so a
record read from a bag, unpacked from a ``step_record`` message or produced by a real-time tick is
the same object a learner consumes.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import IntEnum

import numpy as np


class StepEvent(IntEnum):
    """What a record is in its episode's life (carried as a UInt8 next to the observation)."""

    STEP = 0  #: an ordinary step; the agent acts from this observation
    RESET = 1  #: the first observation of an episode (no reward, no transition into it)
    TERMINATED = 2  #: the episode ended in a terminal state (goal or catastrophe); no action follows
    TRUNCATED = 3  #: the time limit (or a gap in the data) ended the episode; no action follows

    @property
    def ends_episode(self) -> bool:
        return self in (StepEvent.TERMINATED, StepEvent.TRUNCATED)


@dataclass(frozen=True)
class Transition:
    """One env step (or control tick) as the replay buffer stores it: (s, a, r, s', terminated, truncated, c)."""

    observation: np.ndarray
    action: int
    reward: float
    #: The true s', also when the episode ended with this step.
    next_observation: np.ndarray
    terminated: bool
    truncated: bool
    #: The step was a catastrophe (it may also be terminal, as in CartPole, or not, as an Atari life loss).
    catastrophe: bool

    @property
    def ends_episode(self) -> bool:
        return self.terminated or self.truncated


@dataclass(frozen=True)
class ExecutedCommand:
    """The command executed from one record's observation until the next: an action index, a twist, or both.

    A robot agent's record carries both (the action and the ``[linear_x, angular_z]`` its twist table
    gives it); an env's record the action only. fear_node pairs it with the previous observation to
    learn F(s, u).
    """

    action: int | None = None
    #: ``(linear_x m/s, angular_z rad/s)``.
    twist: tuple[float, float] | None = None
    #: A shield (or another command filter) sent this instead of what the controller asked for.
    replaced: bool = False


@dataclass
class StepRecord:
    """One observation with the reward and catastrophe flag that came with it and its :class:`StepEvent`.

    What an env node publishes per step, a real-time tick produces, and a bag holds; the fear
    learner labels records, the agent pairs consecutive ones into :class:`Transition` s.
    """

    #: Position in its publisher's stream (1, 2, ...); 0 for a record not yet published.
    index: int
    observation: np.ndarray
    reward: float
    catastrophe: bool
    event: StepEvent
    #: Records before this one were lost (or this is the first one a late subscriber saw).
    gap_before: bool = False
    #: When the observation was taken (ns; a bag's log time), 0 where unknown.
    stamp_ns: int = 0
    #: The command executed from the previous record's observation to this one (None: unknown, or a reset).
    command: ExecutedCommand | None = None


@dataclass(frozen=True)
class EnvInfo:
    """An environment's spaces as learners need them (published once per env node on ``env_info``)."""

    env_id: str
    observation_shape: tuple[int, ...]
    observation_dtype: str
    num_actions: int

    def same_spaces(self, other: EnvInfo) -> bool:
        """Whether ``other`` describes the same spaces (the env id may differ: robots of one fleet)."""
        return (self.observation_shape, self.observation_dtype, self.num_actions) == (
            other.observation_shape,
            other.observation_dtype,
            other.num_actions,
        )
