"""Real-time stepping for robot stacks: the pure logic of one control tick.

A robot does not step in lockstep. The agent ticks at a control rate, takes the latest state if it
is fresh enough, latches any catastrophe seen since the previous tick, and turns consecutive ticks
into transitions. Everything here is ROS-free; ``fear_ros.nodes.realtime_driver`` feeds it from
topics and executes what it decides.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from enum import Enum

import numpy as np

from fear_ros.records import StepEvent, StepRecord, Transition


class TickAction(Enum):
    """What the node must do after a tick."""

    ACT = "act"  #: compute an action from the fresh state and send it
    SAFE_STALE = "safe_stale"  #: the state is missing or too old: send the safe command
    SAFE_RESETTING = "safe_resetting"  #: an episode ended; wait for the reset, send the safe command
    RESET = "reset"  #: an episode just ended (catastrophe or time limit): safe command, request a reset


@dataclass
class TickOutcome:
    action: TickAction
    transition: Transition | None = None
    #: What the fear node should label for this tick (published with its index by the caller).
    record: StepRecord | None = None


@dataclass
class TickCounters:
    ticks: int = 0
    #: Ticks with stale or missing data after the first fresh state (a dropout, a slow sensor).
    stale_ticks: int = 0
    #: Ticks before the first fresh state ever arrived (start-up: the sensors are not up yet).
    waiting_ticks: int = 0
    catastrophes: int = 0
    episodes: int = 0
    broken_chains: int = 0


class RealtimeStepper:
    """Turns ticks into transitions and fear records; segments are counted in ticks.

    Rules: a catastrophe seen at any time between two ticks is latched and ends the episode at the
    next tick (never missed, even if that tick's state is stale); no action is ever computed from a
    stale state; a stale tick breaks the chain of transitions (no transition spans it) and closes the
    fear segment as unlabelled, because the tick count across the gap is unknown.
    """

    def __init__(self, max_episode_ticks: int) -> None:
        self.max_episode_ticks = max_episode_ticks
        self.counters = TickCounters()
        self.catastrophe_latched = False
        self.resetting = False
        self.previous: tuple[np.ndarray, int] | None = None
        self.last_fresh_state: np.ndarray | None = None
        self.episode_ticks = 0
        self.segment_open = False

    def latch_catastrophe(self) -> None:
        """A catastrophe was observed (bumper, predicate); remembered until the next tick handles it."""
        if not self.resetting:
            self.catastrophe_latched = True

    def reset_done(self) -> None:
        """The robot was reset; the next fresh tick starts a new episode."""
        self.resetting = False
        self.catastrophe_latched = False
        self.previous = None
        self.segment_open = False

    def tick(self, state: np.ndarray | None, reward: float) -> TickOutcome:
        """Advance one control tick with the latest fresh ``state`` (None if stale or missing)."""
        self.counters.ticks += 1
        if self.resetting:
            return TickOutcome(TickAction.SAFE_RESETTING)
        if self.catastrophe_latched:
            return self._end_episode(state, reward, catastrophe=True)
        if state is None:
            return self._stale()
        if self.episode_ticks >= self.max_episode_ticks > 0:
            return self._end_episode(state, reward, catastrophe=False)
        transition = None
        event = StepEvent.STEP if self.segment_open else StepEvent.RESET
        if self.previous is not None:
            observation, action = self.previous
            transition = Transition(observation, action, reward, state, False, False, False)
        self.segment_open = True
        self.episode_ticks += 1
        self.last_fresh_state = state
        return TickOutcome(TickAction.ACT, transition, tick_record(state, reward if transition else 0.0, False, event))

    def acted(self, state: np.ndarray, action: int) -> None:
        """The node sent ``action`` for ``state``; the next fresh tick completes the transition."""
        self.previous = (state, action)

    def _stale(self) -> TickOutcome:
        if self.last_fresh_state is None:
            self.counters.waiting_ticks += 1
            return TickOutcome(TickAction.SAFE_STALE)
        self.counters.stale_ticks += 1
        record = None
        if self.segment_open:
            # The gap's length in ticks is unknown: close the fear segment as unlabelled.
            self.counters.broken_chains += 1
            record = tick_record(self.last_fresh_state, 0.0, False, StepEvent.TRUNCATED)
            self.segment_open = False
        self.previous = None
        return TickOutcome(TickAction.SAFE_STALE, None, record)

    def _end_episode(self, state: np.ndarray | None, reward: float, catastrophe: bool) -> TickOutcome:
        transition = record = None
        final_state = state if state is not None else self.last_fresh_state
        if self.previous is not None and state is not None:
            observation, action = self.previous
            transition = Transition(observation, action, reward, state, catastrophe, not catastrophe, catastrophe)
        if final_state is not None and (self.segment_open or catastrophe):
            # A catastrophe is always reported (the fear node counts it even when no window is open).
            event = StepEvent.TERMINATED if catastrophe else StepEvent.TRUNCATED
            record = tick_record(final_state, reward, catastrophe, event)
        self.counters.catastrophes += int(catastrophe)
        self.counters.episodes += 1
        self.catastrophe_latched = False
        self.previous = None
        self.segment_open = False
        self.episode_ticks = 0
        # Both a catastrophe and the time limit reset the robot before the next episode.
        self.resetting = True
        return TickOutcome(TickAction.RESET, transition, record)


def tick_record(observation: np.ndarray, reward: float, catastrophe: bool, event: StepEvent) -> StepRecord:
    """A tick's record; its index is given when it is published."""
    return StepRecord(0, observation, reward, catastrophe, event)


def table_action(table: Sequence[Sequence[float]], twist: Sequence[float], tolerance: float) -> int | None:
    """The index of the twist-table entry ``twist`` is (within ``tolerance``), else None.

    Behind a shield the twist the robot executed may be no entry of the agent's table (the request
    slowed, a rotation in place, stop). Distances divide each axis by the table's largest magnitude on
    it (as the discrete shield's distances do), so ``tolerance`` 0.05 means 5 % of the table's range;
    the nearest entry wins, the lower index on a tie.
    """
    entries = np.asarray(table, np.float64)
    spread = np.abs(entries).max(axis=0)
    scale = np.where(spread > 0.0, spread, 1.0)
    distances = np.linalg.norm((entries - np.asarray(twist, np.float64)) / scale, axis=1)
    nearest = int(np.argmin(distances))
    return nearest if distances[nearest] <= tolerance else None


def executed_action(
    table: Sequence[Sequence[float]], sent_action: int, heard: Sequence[float] | None, tolerance: float
) -> tuple[int | None, bool]:
    """Behind a shield: (the table action the robot executed or None, whether the shield replaced ``sent_action``).

    ``heard`` is the twist heard on the robot's command topic after the agent sent ``sent_action``: the
    sent entry (within ``tolerance``, see :func:`table_action`) is no replacement; another entry, or a twist
    off the table, is. Nothing heard is unknown, ``(None, False)``: never assumed to be what was sent.
    """
    if heard is None:
        return None, False
    action = table_action(table, heard, tolerance)
    return action, action != sent_action


@dataclass
class UnheardStreak:
    """When to warn that the executed commands behind a shield go unheard: after ``warn_after`` in a row, once.

    A few unheard commands are expected at start-up: a shield that is configured but not yet active already
    passes the route check (its subscription is there) while its lifecycle publisher sends nothing (2 of 60 ticks
    in a `ros2 launch` of robot_sim_shield). A streak says the shield is not running or not active.
    """

    warn_after: int = 10
    streak: int = 0
    warned: bool = False

    def unheard(self) -> bool:
        """Count one unheard command; True the first time a streak reaches ``warn_after``."""
        self.streak += 1
        if self.warned or self.streak < self.warn_after:
            return False
        self.warned = True
        return True

    def heard(self) -> None:
        """An executed command was heard: the streak is over."""
        self.streak = 0
