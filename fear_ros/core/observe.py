"""Observe mode: fear records from a robot that something else drives (Nav2, teleop, a script), one tick at a time.

No agent acts here. At each control tick the caller hands over the latest fresh state (None if stale
or missing), the command the robot has been executing since the previous tick, whether a
catastrophe was seen since then, and whether the catastrophe signal has cleared again (the robot was
reset or freed). :class:`ObserveStepper` turns that into :class:`~fear_ros.records.StepRecord` s, each
carrying the command executed from the previous record's state, so fear_node labels them with the
same code as the records of an env node or of agent_node's real-time ticks (F(s) and F(s, u)).

Rules (those of :class:`fear_ros.core.realtime.RealtimeStepper`, minus acting): a catastrophe seen
between two ticks is never missed and ends the segment at the next tick; stale data is never labelled
(a stale tick closes the open segment unlabelled, since the tick count across the gap is unknown);
after a catastrophe nothing is recorded until the catastrophe signal has cleared, because resetting
the robot is the controller's or the robot's business (robot_sim_node's ``auto_reset_after_s``, a
human, a recovery behaviour), and the ticks in between are not the controller's driving.
Everything here is ROS-free; ``fear_ros.nodes.observe_sampler`` feeds it from topics.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from fear_ros.records import ExecutedCommand, StepEvent, StepRecord


@dataclass
class ObserveCounters:
    """What a fear node in observe mode reports per robot (diagnostics, tests)."""

    ticks: int = 0
    #: Ticks that produced a labelled-later record (the robot's driving as fear learns it).
    recorded_ticks: int = 0
    #: Ticks with stale or missing state after the first fresh one (a dropout, a slow sensor).
    stale_ticks: int = 0
    #: Ticks before the first fresh state ever arrived (the sensors are not up yet).
    waiting_ticks: int = 0
    #: Ticks after a catastrophe while its signal had not cleared yet (the robot not reset).
    resetting_ticks: int = 0
    catastrophes: int = 0
    #: Segments closed unlabelled by a stale tick.
    broken_chains: int = 0
    #: Recorded ticks whose executed command was not the controller's request (request_topic set).
    replaced_ticks: int = 0


#: The command a robot executes when it has none (or its last one timed out): a base stops.
STOPPED = (0.0, 0.0)


def is_replaced(
    executed: tuple[float, float],
    requests: Sequence[tuple[float, float]],
    request_age_ns: int,
    timeout_ns: int,
) -> bool:
    """Whether the robot executed something other than what its controller asked for (a filter replaced it).

    ``requests`` are the controller's latest ones, newest last: a filter's output lags its input by a
    callback, so the command executed at a tick may answer the request before the newest. Requests older than
    ``timeout_ns`` ask for a stop (the filter's, and the base's, timeout). No request ever heard: False (no
    filter is known to be in between).
    """
    if not requests:
        return False
    if request_age_ns > timeout_ns:
        return executed != STOPPED
    return executed not in requests


class ObserveStepper:
    """Turns observed ticks of one robot into fear records (segments counted in ticks)."""

    def __init__(self) -> None:
        self.counters = ObserveCounters()
        self.segment_open = False
        self.resetting = False
        self.last_fresh_state: np.ndarray | None = None

    def tick(
        self,
        state: np.ndarray | None,
        command: tuple[float, float],
        catastrophe: bool,
        cleared: bool,
        replaced: bool = False,
    ) -> StepRecord | None:
        """One control tick; returns the record to label, if any (its index is the caller's).

        Args:
            state: The latest state, or None when a part is stale or missing.
            command: ``(linear_x, angular_z)`` executed since the previous tick (zero when the robot
                had no command, or its last one timed out).
            catastrophe: A catastrophe was seen since the previous tick (latched by the caller).
            cleared: The catastrophe signal has cleared since the last catastrophe (ignored otherwise).
            replaced: ``command`` is not what the controller asked for (a shield in between replaced it).
        """
        self.counters.ticks += 1
        if self.resetting:
            if not cleared:
                self.counters.resetting_ticks += 1
                return None
            self.resetting = False
            self.last_fresh_state = None  # the pose before the reset says nothing about the next segment
        if catastrophe:
            return self._catastrophe(state, ExecutedCommand(twist=command, replaced=replaced))
        if state is None:
            return self._stale()
        event = StepEvent.STEP if self.segment_open else StepEvent.RESET
        executed = ExecutedCommand(twist=command, replaced=replaced) if self.segment_open else None
        self.segment_open = True
        self.last_fresh_state = state
        self.counters.recorded_ticks += 1
        self.counters.replaced_ticks += replaced
        return StepRecord(0, state, 0.0, False, event, command=executed)

    def _catastrophe(self, state: np.ndarray | None, command: ExecutedCommand) -> StepRecord | None:
        """End the segment with the catastrophe (always reported, so it is counted even with no window)."""
        self.counters.catastrophes += 1
        final_state = state if state is not None else self.last_fresh_state
        executed = command if self.segment_open else None
        self.segment_open = False
        self.resetting = True
        if final_state is None:
            return None  # no state ever seen: nothing to label, nothing to pair
        return StepRecord(0, final_state, 0.0, True, StepEvent.TERMINATED, command=executed)

    def _stale(self) -> StepRecord | None:
        if self.last_fresh_state is None:
            self.counters.waiting_ticks += 1
            return None
        self.counters.stale_ticks += 1
        if not self.segment_open:
            return None
        # The gap's length in ticks is unknown: close the segment unlabelled.
        self.counters.broken_chains += 1
        self.segment_open = False
        return StepRecord(0, self.last_fresh_state, 0.0, False, StepEvent.TRUNCATED)
