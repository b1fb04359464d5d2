"""Exact lockstep pairing of a record's parts, keyed by record index.

A record is one observation with its reward, catastrophe flag and episode event. Live, fear_node
and agent_node take it packed in one ``step_record`` message that carries its index, so all parts
arrive at once; in a bag (and for any consumer of the four plain topics) the parts are separate
messages, and since standard ``std_msgs`` types carry no header the key that ties them together
is the DDS publication sequence number: the env node publishes exactly one message per topic per
record, so the n-th message of every topic belongs to record n. This module is the pure part: it
assembles records from parts arriving in any cross-topic order, drops duplicates, and detects lost
records. Reliable DDS keeps each topic in order, so once a later record is complete, any earlier
incomplete one is lost.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

from fear_ros.records import StepRecord

RECORD_PARTS = ("observation", "reward", "catastrophe", "event")
#: Parts a packed record may also carry (step_record version 2); the plain topics never do.
OPTIONAL_PARTS = ("stamp_ns", "command")


@dataclass
class AssemblerStats:
    """Counters a node reports in its diagnostics."""

    released: int = 0
    duplicates: int = 0
    lost: int = 0
    first_index: int | None = None
    restarts: int = 0  #: times the publisher came back (restarted) and numbered its records from 1 again


@dataclass
class StepAssembler:
    """Assembles :class:`StepRecord` from parts keyed by record index."""

    parts: tuple[str, ...] = RECORD_PARTS
    max_pending: int = 256
    pending: dict[int, dict[str, Any]] = field(default_factory=dict)
    last_released: int | None = None
    stats: AssemblerStats = field(default_factory=AssemblerStats)
    #: parts dropped as already released, kept briefly: after a restart they may be the new publisher's
    recent_drops: deque[tuple[int, dict[str, Any]]] = field(default_factory=lambda: deque(maxlen=64))
    _restarted: bool = False

    def add(self, part: str, index: int, value: Any) -> list[StepRecord]:
        """Add one part; return the records this completes, oldest first."""
        if part not in self.parts:
            raise ValueError(f"unknown record part {part!r}")
        return self._add(index, {part: value})

    def add_record(self, index: int, parts: Mapping[str, Any]) -> list[StepRecord]:
        """Add every part of one record at once (a packed record); a repeated one counts as one duplicate.

        Besides :data:`RECORD_PARTS` it may hold :data:`OPTIONAL_PARTS`, released with it.
        """
        if not set(self.parts) <= set(parts) <= {*self.parts, *OPTIONAL_PARTS}:
            raise ValueError(
                f"a whole record has the parts {self.parts} (and optionally {OPTIONAL_PARTS}), got {sorted(parts)}"
            )
        return self._add(index, dict(parts))

    def _add(self, index: int, parts: dict[str, Any]) -> list[StepRecord]:
        if self.last_released is not None and index <= self.last_released:
            self.stats.duplicates += 1
            self.recent_drops.append((index, parts))
            return []
        slot = self.pending.setdefault(index, {})
        if slot.keys() & parts.keys():
            self.stats.duplicates += 1
            return []
        slot.update(parts)
        if not all(part in slot for part in self.parts):
            self._bound_pending()
            return []
        return self._release_through(index)

    def restart(self) -> list[StepRecord]:
        """The publisher restarted and numbers its records from 1 again (its env_info came anew).

        Its first parts may have arrived before the news and been dropped as duplicates; those with
        small indices are replayed. The next record released is marked ``gap_before``, so no
        transition or fear segment spans the two incarnations.
        """
        replay = [(index, parts) for index, parts in self.recent_drops if index <= self.recent_drops.maxlen]
        self.recent_drops.clear()
        self.pending.clear()
        self.last_released = None
        self.stats.restarts += 1
        self.stats.duplicates -= len(replay)
        self._restarted = True
        released = []
        for index, parts in replay:
            released.extend(self._add(index, parts))
        return released

    def _release_through(self, index: int) -> list[StepRecord]:
        released = []
        for earlier in sorted(i for i in self.pending if i < index):
            del self.pending[earlier]  # incomplete while a later record is complete: lost
        gap = (
            self._restarted
            or self.last_released is None
            and index != 1
            or (self.last_released is not None and index != self.last_released + 1)
        )
        self._restarted = False
        if self.last_released is not None:
            self.stats.lost += index - self.last_released - 1
        else:
            self.stats.first_index = index
        parts = self.pending.pop(index)
        released.append(
            StepRecord(
                index,
                parts["observation"],
                parts["reward"],
                parts["catastrophe"],
                parts["event"],
                gap,
                parts.get("stamp_ns", 0),
                parts.get("command"),
            )
        )
        self.last_released = index
        self.stats.released += 1
        return released

    def _bound_pending(self) -> None:
        """A subscriber that keeps receiving parts of records that never complete must not grow forever."""
        while len(self.pending) > self.max_pending:
            del self.pending[min(self.pending)]
