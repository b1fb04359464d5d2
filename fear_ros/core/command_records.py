"""F(s, u) from a stream of step records: pair each record's executed command with the state it was executed at.

A record carries the command executed from the *previous* record's observation to this one
(``StepRecord.command``: the env node's action, agent_node's action and twist, an observed robot's
twist). :class:`CommandRecordPairing` keeps, per source, the observation a command may follow and
hands ``(previous observation, command, this record's flags)`` to the
:class:`~fear_ros.core.command_fear.CommandFearLearner`, so F(s, u)'s windows are cut exactly where
F(s)'s are. A pair that cannot be formed (a lost record, a record without the command the encoding
needs, a command the encoding refuses) leaves the open window unlabelled, as a lost record does for F(s):
a label is never guessed.
"""

from __future__ import annotations

from collections.abc import Hashable
from dataclasses import dataclass
from typing import Any

import numpy as np

from fear_ros.core.command_fear import DISCRETE, CommandFearLearner
from fear_ros.records import ExecutedCommand, StepEvent, StepRecord


@dataclass
class PairingCounts:
    """Diagnostics of the pairing."""

    pairs: int = 0
    #: Records after a state that carried no command of the encoding's kind (an old publisher, a bag).
    unpaired: int = 0
    #: Commands the encoding refused (an action out of range, a non-finite twist).
    bad_commands: int = 0


class CommandRecordPairing:
    """Feeds a :class:`CommandFearLearner` from records, one source (robot) at a time."""

    def __init__(self, learner: CommandFearLearner) -> None:
        self.learner = learner
        self.counts = PairingCounts()
        #: Per source: the observation the next record's command was executed at (None after an episode end).
        self.previous: dict[Hashable, np.ndarray | None] = {}

    def record(self, source: Hashable, record: StepRecord) -> list[np.ndarray]:
        """Learn from one record; returns the input rows it labelled dangerous (for a durable log)."""
        previous = self.previous.get(source)
        dangerous: list[np.ndarray] = []
        if record.gap_before or record.event == StepEvent.RESET:
            if previous is not None:
                self.learner.interrupt(source)  # the open window cannot be labelled any more
        elif previous is not None:
            dangerous = self._pair(source, previous, record)
        self.previous[source] = None if record.event.ends_episode else record.observation
        return dangerous

    def _pair(self, source: Hashable, previous: np.ndarray, record: StepRecord) -> list[np.ndarray]:
        command = self._command(record.command)
        if command is None:
            self.counts.unpaired += 1
            self.learner.interrupt(source)
            return []
        terminated = record.event == StepEvent.TERMINATED
        truncated = record.event == StepEvent.TRUNCATED
        try:
            dangerous = self.learner.observe(
                previous, command, record.catastrophe, terminated, truncated, source, record.command.replaced
            )
        except ValueError:
            self.counts.bad_commands += 1
            self.learner.interrupt(source)
            return []
        self.counts.pairs += 1
        return dangerous

    def _command(self, command: ExecutedCommand | None) -> Any:
        """The part of ``command`` the encoding reads (an action index or a twist), None if it is missing."""
        if command is None:
            return None
        if self.learner.encoding.kind == DISCRETE:
            return command.action
        return command.twist
