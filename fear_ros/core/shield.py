"""Run-time shield (issue 13): let a command through when its fear F(s, u) is low, else send a safer one.

Everything here is ROS-free and clock-free: the caller passes the latest state, the requested command, the
receive times (integer nanoseconds) and a batch scorer ``score(state, commands) -> dangers``; the shield
returns the command to publish and why. A shield node turns messages into these calls.

Commands are numpy values (:mod:`fear_ros.core.shield_commands`): a twist is a float array
``[linear_x, angular_z]`` (m/s, rad/s; :class:`TwistCommands`), a discrete action an ``np.int64``
index into the action set (:class:`DiscreteActions`). The scorer receives one command per row:
an ``(n, 2)`` float array or an ``(n,)`` integer array.

Escape motions stay possible next to an obstacle (collision_monitor's known failure is freezing a robot
that is already inside its stop zone): the shield judges each *command* by its own danger, never the state
alone, so a rotation or reverse the agent asks for passes when it is safe, and the candidate set always
holds rotations in place, where stop is one more candidate, scored like the others, not a privileged answer.
"""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from enum import Enum

import numpy as np

# ShieldOptions lives with every other option dataclass in fear_ros.config; the shield's users import it from here too.
from fear_ros.config import ShieldOptions, validate
from fear_ros.core.shield_commands import CommandSpace, TwistCommands, same_command

#: F(s, u) for a batch: ``score(state, commands)`` returns one danger in [0, 1] per row of ``commands``.
Scorer = Callable[[np.ndarray, np.ndarray], np.ndarray]

_NS_PER_S = 1_000_000_000


class ShieldMode(Enum):
    OBSERVE = "observe"  #: report what the shield would do; send every command unchanged
    FILTER = "filter"  #: replace a dangerous command by the nearest safe candidate
    STOP_ONLY = "stop_only"  #: replace a dangerous command by the safe command


class Reason(Enum):
    """Why the shield chose a command (a node can publish ``reason.value``)."""

    PASS = "pass"  #: the request, unchanged
    REPLACED = "replaced"  #: the candidate nearest the request among the safe ones
    FALLBACK_LEAST_DANGEROUS = "fallback_least_dangerous"  #: nothing was safe: the least dangerous command
    STOP = "stop"  #: stop_only mode: the safe command instead of a dangerous request
    FAIL_SAFE_COMMAND_TIMEOUT = "fail_safe_command_timeout"  #: no request, or none for cmd_timeout_s
    FAIL_SAFE_NO_MODEL = "fail_safe_no_model"  #: no fear model to score with yet
    FAIL_SAFE_MISSING_STATE = "fail_safe_missing_state"  #: no state has arrived
    FAIL_SAFE_STALE_STATE = "fail_safe_stale_state"  #: the state is older than max_state_age_s
    FAIL_SAFE_NAN_SCORE = "fail_safe_nan_score"  #: F(s, u) of the request is NaN or infinite

    @property
    def is_fail_safe(self) -> bool:
        return self.value.startswith("fail_safe")


def twist_commands(options: ShieldOptions) -> TwistCommands:
    """The twist command space the options describe (limits, scale factors or fixed twists, steer rates, escapes)."""
    return TwistCommands(
        options.max_linear_x,
        options.max_angular_z,
        options.scale_factors,
        options.rotation_speed,
        options.reverse_speed,
        options.steer_rates,
        options.fixed_twists(),
    )


@dataclass(frozen=True)
class ScoredCommands:
    """The request (row 0) and its candidates, with F(s, u) of each and its distance to the request."""

    commands: np.ndarray
    dangers: np.ndarray
    distances: np.ndarray


@dataclass(frozen=True)
class Decision:
    """The command the rule chose, why, and its danger (NaN where it was not scored)."""

    command: np.ndarray
    reason: Reason
    danger: float


def choose_candidate(
    scored: ScoredCommands,
    safe_threshold: float,
    avoid: np.ndarray | None = None,
    escape_rows: Sequence[int] = (),
) -> tuple[int, Reason]:
    """The row of the nearest candidate with danger at or under ``safe_threshold``, else the least dangerous.

    The request (row 0) never replaces itself, but it takes part in the fallback: the shield never sends
    something more dangerous than what was asked. Ties among safe candidates: the less dangerous, then the
    earlier row; in the fallback: the nearer, then the earlier row. A non-finite danger counts as +inf:
    never safe, last in the fallback. ``avoid`` (stop, when the robot has stood long enough) is chosen
    only when no other candidate is safe. ``escape_rows`` (the rotations in place and reverses among the
    candidates, given with ``avoid``): when nothing that moves is safe, the least dangerous of them is sent
    instead of stop, safe or not, provided it is no more dangerous than the request. Otherwise a robot whose
    every motion scores above the threshold would stand beside the obstacle for ever, collision_monitor's
    known failure (a 3,900-tick freeze in bench/shield.py, BENCHMARKS.md). A rotation in place cannot hit
    anything with a round base; a reverse can, and is chosen only when it scores lower.
    """
    # Plain Python over the few rows: after an idle gap each numpy call costs tens of microseconds.
    dangers = [danger if math.isfinite(danger) else math.inf for danger in scored.dangers.tolist()]
    distances = scored.distances.tolist()
    safe = [row for row in range(1, len(dangers)) if dangers[row] <= safe_threshold]
    if avoid is not None:
        avoided, commands = avoid.tolist(), scored.commands.tolist()
        moving = [row for row in safe if commands[row] != avoided]
        if moving:
            safe = moving
        elif escape_rows:
            way_out = min(escape_rows, key=lambda row: (dangers[row], distances[row], row))
            if dangers[way_out] <= dangers[0]:
                return way_out, Reason.FALLBACK_LEAST_DANGEROUS
    if safe:
        return min(safe, key=lambda row: (distances[row], dangers[row], row)), Reason.REPLACED
    least = min(range(len(dangers)), key=lambda row: (dangers[row], distances[row], row))
    return least, Reason.FALLBACK_LEAST_DANGEROUS


def decide(
    scored: ScoredCommands,
    intervene: bool,
    mode: ShieldMode,
    safe_threshold: float,
    safe_command: np.ndarray,
    escape: bool = False,
    escape_rows: Sequence[int] = (),
) -> Decision:
    """The shield's rule for one scored request. Observe mode decides as filter does: what it *would* send.

    ``escape``: the robot has been stopped long enough; any safe moving candidate beats stopping again.
    A controller that ignores obstacles keeps asking for the blocked command, and "stop" is nearer
    to it than any rotation: without this, the robot stands until the controller happens to turn.
    ``escape_rows``: the candidates' rotations and reverses, for the case where nothing moving is safe
    (:func:`choose_candidate`).
    """
    if not intervene:
        return Decision(scored.commands[0], Reason.PASS, float(scored.dangers[0]))
    if mode is ShieldMode.STOP_ONLY:
        stop_rows = [i for i, command in enumerate(scored.commands) if same_command(command, safe_command)]
        return Decision(safe_command, Reason.STOP, float(scored.dangers[stop_rows[0]]) if stop_rows else math.nan)
    row, reason = choose_candidate(
        scored, safe_threshold, safe_command if escape else None, escape_rows if escape else ()
    )
    return Decision(scored.commands[row], reason, float(scored.dangers[row]))


def hysteresis_engaged(
    was_engaged: bool, danger: float, on_threshold: float, off_threshold: float, hold_done: bool
) -> bool:
    """Start intervening above ``on_threshold``; once on, stay on until at or under ``off_threshold`` and held.

    Noise between the two thresholds changes nothing, so the output does not chatter.
    """
    if not was_engaged:
        return danger > on_threshold
    return danger > off_threshold or not hold_done


@dataclass
class ShieldCounters:
    """What the shield decided so far; in observe mode, what it would have decided."""

    ticks: int = 0
    passes: int = 0
    #: Requests the rule did not pass: replaced + fallbacks + stops.
    interventions: int = 0
    replaced: int = 0
    fallbacks: int = 0
    stops: int = 0
    #: Times the hysteresis switched on.
    engagements: int = 0
    fail_safe_ticks: Counter[Reason] = field(default_factory=Counter)
    #: Runs of consecutive fail-safe ticks with the same cause (each warned once).
    fail_safe_episodes: Counter[Reason] = field(default_factory=Counter)


_COUNTER_OF = {
    Reason.PASS: "passes",
    Reason.REPLACED: "replaced",
    Reason.FALLBACK_LEAST_DANGEROUS: "fallbacks",
    Reason.STOP: "stops",
}


@dataclass(frozen=True)
class ShieldOutcome:
    """What to publish, and the rule's decision (which differs from ``command`` only in observe mode)."""

    command: np.ndarray
    decision: Decision
    #: F(s, u) of the request; NaN when it was not scored.
    requested_danger: float
    engaged: bool
    #: A line to log: set on the first tick of each fail-safe episode, None otherwise.
    warning: str | None = None


class Shield:
    """The decision rule with hysteresis, modes, fail-safes and counters around it.

    Fail-safes, checked in this order, each send ``space.safe_command`` (observe mode still passes the
    request, except on a command timeout, where there is nothing fresh to pass): no request or one older than
    ``cmd_timeout_s``; no model; no state; a state older than ``max_state_age_s`` (a stamp in the future is
    fresh); a non-finite F(s, u) of the request (the model is broken for this state; a non-finite candidate
    is merely never chosen). Fail-safe ticks leave the hysteresis as it was.
    """

    def __init__(self, options: ShieldOptions, space: CommandSpace) -> None:
        validate(options)
        self.options = options
        self.space = space
        self.mode = ShieldMode(options.mode)
        self.counters = ShieldCounters()
        self.engaged = False
        self._engaged_since_ns = 0
        self._engaged_ticks = 0
        self._min_hold_ns = round(options.min_hold_s * _NS_PER_S)
        self._fail_safe_cause: Reason | None = None
        #: Stops sent (or, observing, that would be) since a request last passed.
        self._stops_in_row = 0

    def step(
        self,
        now_ns: int,
        command: object | None,
        command_stamp_ns: int | None,
        state: np.ndarray | None,
        state_stamp_ns: int | None,
        score: Scorer | None,
    ) -> ShieldOutcome:
        """Decide what to publish for the latest request (called per request and on a timer)."""
        self.counters.ticks += 1
        requested = None if command is None else self.space.as_command(command)
        failure = self._fail_safe_check(now_ns, requested, command_stamp_ns, state, state_stamp_ns, score)
        if failure is not None:
            return self._fail_safe(*failure, requested, requested_danger=math.nan)
        assert requested is not None and state is not None and score is not None  # the checks above
        scored = self._score(state, requested, score)
        requested_danger = float(scored.dangers[0])
        if not math.isfinite(requested_danger):
            return self._fail_safe(
                Reason.FAIL_SAFE_NAN_SCORE, f"F(s, u) = {requested_danger}", requested, requested_danger
            )
        self._fail_safe_cause = None
        intervene = self._update_hysteresis(requested_danger, now_ns)
        escape = 0 < self.options.escape_after_stops <= self._stops_in_row
        escape_rows = self.space.escape_rows(scored.commands) if escape else ()
        decision = decide(
            scored, intervene, self.mode, self.options.off_threshold, self.space.safe_command, escape, escape_rows
        )
        # Escaping lasts until a request passes again: back at stop after one turn, the robot would only twitch.
        if decision.reason is Reason.PASS:
            self._stops_in_row = 0
        elif same_command(decision.command, self.space.safe_command):
            self._stops_in_row += 1
        self._count(decision.reason)
        sent = requested if self.mode is ShieldMode.OBSERVE else decision.command
        return ShieldOutcome(sent, decision, requested_danger, intervene)

    def _fail_safe_check(
        self,
        now_ns: int,
        requested: np.ndarray | None,
        command_stamp_ns: int | None,
        state: np.ndarray | None,
        state_stamp_ns: int | None,
        score: Scorer | None,
    ) -> tuple[Reason, str] | None:
        """The first fail-safe cause that holds, with a detail for the warning, or None."""
        options = self.options
        if requested is None or command_stamp_ns is None:
            return Reason.FAIL_SAFE_COMMAND_TIMEOUT, "no command received yet"
        command_age_s = (now_ns - command_stamp_ns) / _NS_PER_S
        if command_age_s > options.cmd_timeout_s:
            return Reason.FAIL_SAFE_COMMAND_TIMEOUT, f"last command {command_age_s:.3f} s old > {options.cmd_timeout_s}"
        if score is None:
            return Reason.FAIL_SAFE_NO_MODEL, "no fear model yet"
        if state is None or state_stamp_ns is None:
            return Reason.FAIL_SAFE_MISSING_STATE, "no state received yet"
        state_age_s = (now_ns - state_stamp_ns) / _NS_PER_S
        if state_age_s > options.max_state_age_s:
            return Reason.FAIL_SAFE_STALE_STATE, f"state {state_age_s:.3f} s old > {options.max_state_age_s}"
        return None

    def _fail_safe(
        self, cause: Reason, detail: str, requested: np.ndarray | None, requested_danger: float
    ) -> ShieldOutcome:
        """Count the fail-safe, warn on the first tick of its episode, send the safe command."""
        self.counters.fail_safe_ticks[cause] += 1
        # Observe mode passes the request through, unless there is no fresh one (a command timeout).
        sent = self.space.safe_command
        if self.mode is ShieldMode.OBSERVE and requested is not None and cause is not Reason.FAIL_SAFE_COMMAND_TIMEOUT:
            sent = requested
        warning = None
        if cause is not self._fail_safe_cause:
            self.counters.fail_safe_episodes[cause] += 1
            action = "sending the safe command" if sent is self.space.safe_command else "passing commands (observe)"
            warning = f"shield {cause.value}: {detail}; {action} until it clears"
        self._fail_safe_cause = cause
        decision = Decision(self.space.safe_command, cause, math.nan)
        return ShieldOutcome(sent, decision, requested_danger, self.engaged, warning)

    def _score(self, state: np.ndarray, requested: np.ndarray, score: Scorer) -> ScoredCommands:
        """One batch call: the request first, then its candidates."""
        commands, distances = self.space.scored_rows(requested)
        dangers = np.asarray(score(state, commands), np.float64)
        if dangers.shape != (len(commands),):
            raise ValueError(f"score returned shape {dangers.shape} for {len(commands)} commands")
        return ScoredCommands(commands, dangers, distances)

    def _update_hysteresis(self, danger: float, now_ns: int) -> bool:
        options = self.options
        hold_done = (
            self._engaged_ticks >= options.min_hold_ticks and now_ns - self._engaged_since_ns >= self._min_hold_ns
        )
        engaged = hysteresis_engaged(self.engaged, danger, options.on_threshold, options.off_threshold, hold_done)
        if engaged and not self.engaged:
            self.counters.engagements += 1
            self._engaged_since_ns = now_ns
            self._engaged_ticks = 0
        self._engaged_ticks += engaged
        self.engaged = engaged
        return engaged

    def _count(self, reason: Reason) -> None:
        name = _COUNTER_OF[reason]
        setattr(self.counters, name, getattr(self.counters, name) + 1)
        self.counters.interventions += reason is not Reason.PASS
