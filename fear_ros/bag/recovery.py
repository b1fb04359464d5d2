"""Rebuild a bag whose recording was cut short (a SIGKILL, an OOM kill, a cut copy) from what its files hold.

What a crash leaves (``fear_ros.bag.storage``, "Crash safety"): the completed splits, listed in
``metadata.yaml`` (absent if none completed), and the unfinished split ``<bag>/<bag>_<k>/`` with an
MCAP file that has no summary and no footer (or a sqlite3 file and its write-ahead log), plus the
sequence runs of its last flush in ``fear_ros_sequences.json``. rosbags' readers refuse such a bag.

:func:`recover_bag` reads every storage file of the bag as a stream: an MCAP file record by record
up to the first record that is cut off or fails its checks (so every complete chunk counts, and
nothing of an incomplete one), a sqlite3 file through sqlite (which keeps exactly the committed
transactions). The messages are written, file for file, into a new bag by :class:`BagWriter`, so it
has the layout, metadata and summary of any recording, and the original files move to
``<bag>/before_recovery/``. Nothing is deleted.

Sequence numbers. The newest runs (the unfinished split's file, else ``metadata.yaml``) cover at
least every flushed message; each topic's recovered messages are the first ones it received, so
they take the first numbers of its runs. A message beyond the runs (a kill between a chunk and its
runs) is dropped and counted: without a number it could not be paired. If a damaged file is not the
last one, later numbers cannot be matched to messages, and the runs are left out (the readers then
pair by order, which refuses to guess).

Why this file is over 400 lines: it reads both storage formats (MCAP record by record, sqlite3
with its write-ahead log) and restores their sequence numbers; each part needs the others' rules.
"""

from __future__ import annotations

import os
import shutil
import sqlite3
import struct
from collections import Counter
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml
from rosbags.interfaces import Qos
from rosbags.rosbag2 import Reader
from rosbags.rosbag2.errors import ReaderError
from rosbags.rosbag2.metadata import parse_qos
from rosbags.rosbag2.storage_mcap import decompress, get_qos

from fear_ros.bag.storage import SEQUENCE_FILE, SEQUENCE_KEY, BagError, BagWriter, SequenceRanges

#: Where the original files of a recovered bag are kept.
ORIGINALS_DIR = "before_recovery"
_EXTENSIONS = {".mcap": "mcap", ".db3": "sqlite3"}
_MAGIC = b"\x89MCAP0\r\n"
_SCHEMA, _CHANNEL, _MESSAGE, _CHUNK, _FOOTER, _DATA_END = 0x03, 0x04, 0x05, 0x06, 0x02, 0x0F


@dataclass(frozen=True)
class SalvagedMessage:
    """One message read back from a storage file."""

    topic: str
    msgtype: str
    qos: list[Qos]
    stamp: int
    data: bytes


@dataclass
class StorageFile:
    """One storage file of a bag and what reading it found."""

    path: Path
    listed: bool  # in metadata.yaml (a completed split) or not (the unfinished one)
    complete: bool = False
    stopped: str = ""  # why reading stopped early
    messages: int = 0


@dataclass
class RecoveryReport:
    """What :func:`recover_bag` read, wrote and left out."""

    path: Path
    files: list[StorageFile]
    recovered: dict[str, int] = field(default_factory=dict)  # messages per topic in the rebuilt bag
    dropped: Counter = field(default_factory=Counter)  # per topic: beyond the last saved sequence runs
    skipped_topics: dict[str, str] = field(default_factory=dict)
    sequences_kept: bool = False
    originals: Path | None = None

    @property
    def message_count(self) -> int:
        return sum(self.recovered.values())


class _Fields:
    """The little-endian fields of one MCAP record, read in order (``struct.error`` when cut off)."""

    def __init__(self, data: bytes | memoryview) -> None:
        self.data, self.at = memoryview(data), 0

    def number(self, fmt: str) -> int:
        (value,) = struct.unpack_from(fmt, self.data, self.at)
        self.at += struct.calcsize(fmt)
        return value

    def sized(self, fmt: str = "<I") -> bytes:
        size = self.number(fmt)
        if self.at + size > len(self.data):
            raise struct.error("field runs past its record")
        value = bytes(self.data[self.at : self.at + size])
        self.at += size
        return value

    def string(self) -> str:
        return self.sized().decode()

    def rest(self) -> bytes:
        return bytes(self.data[self.at :])


class _McapStream:
    """The messages of one MCAP file in file order, up to its first incomplete or invalid record."""

    def __init__(self, state: StorageFile) -> None:
        self.state = state
        self.schemas: dict[int, str] = {}
        self.channels: dict[int, tuple[str, str, list[Qos]]] = {}

    def __iter__(self) -> Iterator[SalvagedMessage]:
        path = self.state.path
        size = path.stat().st_size
        with path.open("rb") as file:
            magic = file.read(len(_MAGIC))
            if magic != _MAGIC:
                if not _MAGIC.startswith(magic):
                    raise BagError(f"{path} is not an MCAP file (bad magic)")
                self.state.stopped = "nothing was flushed to it"  # the writer died before its first chunk
                return
            while True:
                offset = file.tell()
                head = file.read(9)
                if len(head) < 9:
                    self.state.stopped = f"the file ends at byte {size} without its summary"
                    return
                op, length = head[0], struct.unpack("<Q", head[1:])[0]
                if length > size - file.tell():  # also guards the read against a garbage length
                    self.state.stopped = f"the record at byte {offset} is cut off"
                    return
                body = file.read(length)
                if op in (_DATA_END, _FOOTER):
                    self.state.complete = True
                    return
                try:
                    records = self._chunk_records(body) if op == _CHUNK else [(op, body)]
                    parsed = [message for record in records if (message := self._record(*record))]
                except (struct.error, ReaderError, UnicodeDecodeError) as err:
                    self.state.stopped = f"the record at byte {offset} is damaged ({err})"
                    return
                yield from parsed  # a chunk counts whole or not at all

    def _chunk_records(self, body: bytes) -> list[tuple[int, memoryview]]:
        fields = _Fields(body)
        fields.number("<Q"), fields.number("<Q")  # message start and end time
        uncompressed_size, crc = fields.number("<Q"), fields.number("<I")
        compression = fields.string()
        content = decompress(fields.sized("<Q"), compression, uncompressed_size, crc)
        records, at, view = [], 0, memoryview(content)
        while at < len(view):
            op, length = view[at], struct.unpack_from("<Q", view, at + 1)[0]
            if at + 9 + length > len(view):
                raise struct.error("a record runs past its chunk")
            records.append((op, view[at + 9 : at + 9 + length]))
            at += 9 + length
        return records

    def _record(self, op: int, body: bytes | memoryview) -> SalvagedMessage | None:
        fields = _Fields(body)
        if op == _SCHEMA:
            schema_id = fields.number("<H")
            self.schemas[schema_id] = fields.string()
        elif op == _CHANNEL:
            channel_id, schema_id = fields.number("<H"), fields.number("<H")
            topic, _encoding = fields.string(), fields.string()
            self.channels[channel_id] = (topic, self.schemas.get(schema_id, ""), get_qos(fields.sized()))
        elif op == _MESSAGE:
            channel_id, _sequence, stamp, _publish = (fields.number(f) for f in ("<H", "<I", "<Q", "<Q"))
            if channel_id not in self.channels:
                raise ReaderError(f"message of unknown channel {channel_id}")
            topic, msgtype, qos = self.channels[channel_id]
            return SalvagedMessage(topic, msgtype, qos, stamp, fields.rest())
        return None  # indexes, statistics, metadata, attachments: rebuilt or not needed


def _sqlite_stream(state: StorageFile) -> Iterator[SalvagedMessage]:
    """The committed messages of one sqlite3 file in insertion order (sqlite replays its log on open)."""
    connection = sqlite3.connect(state.path)
    try:
        topics = {
            topic_id: (name, msgtype, parse_qos(qos) if qos else [])
            for topic_id, name, msgtype, qos in connection.execute(
                "SELECT id, name, type, offered_qos_profiles FROM topics"
            )
        }
        state.complete = connection.execute("SELECT count(*) FROM metadata").fetchone()[0] > 0
        if not state.complete:
            state.stopped = "the recording's last transaction was not committed"
        for topic_id, stamp, data in connection.execute("SELECT topic_id, timestamp, data FROM messages ORDER BY id"):
            topic, msgtype, qos = topics[topic_id]
            yield SalvagedMessage(topic, msgtype, qos, stamp, bytes(data))
    except sqlite3.DatabaseError as err:
        state.stopped = f"sqlite cannot read further: {err}"
    finally:
        connection.close()


def _stream(state: StorageFile) -> Iterator[SalvagedMessage]:
    if state.path.suffix == ".mcap":
        return iter(_McapStream(state))
    return _sqlite_stream(state)


def _metadata(path: Path) -> dict[str, Any] | None:
    file = path / "metadata.yaml"
    if not file.is_file():
        return None
    try:
        return yaml.safe_load(file.read_text())["rosbag2_bagfile_information"]
    except (yaml.YAMLError, KeyError, TypeError) as err:
        raise BagError(f"{file} is not rosbag2 metadata: {err}") from None


def unfinished_splits(path: Path) -> list[Path]:
    """The storage files of splits the recorder never finished (``<bag>/<name>_<k>/<name>_<k>.<ext>``), in order.

    ``<name>`` is the bag directory's name when it was recorded; a copied or renamed bag keeps it.
    """
    found = []
    for directory in path.iterdir() if path.is_dir() else ():
        _, _, suffix = directory.name.rpartition("_")
        if directory.is_dir() and suffix.isdigit():
            files = [directory / f"{directory.name}{ext}" for ext in _EXTENSIONS]
            found += [(int(suffix), file) for file in files if file.is_file()]
    return [file for _, file in sorted(found)]


def storage_files(path: Path) -> list[StorageFile]:
    """Every storage file of the bag: the listed ones in order, then the unfinished splits."""
    metadata = _metadata(path) or {}
    listed = [StorageFile(path / name, True) for name in metadata.get("relative_file_paths", [])]
    listed = [state for state in listed if state.path.is_file()]  # a lost file has nothing to give
    return [*listed, *(StorageFile(file, False) for file in unfinished_splits(path))]


@dataclass(frozen=True)
class BagCondition:
    """What state a bag directory is in, for the readers and :func:`recover_bag`."""

    readable: bool  # rosbags opens it as it is
    problem: str = ""  # what is wrong with it ('' when nothing is)
    recoverable: bool = False  # it holds storage files recover_bag can read


def bag_condition(path: Path) -> BagCondition:
    """Whether rosbags reads the bag at ``path`` as it is, and whether a split was left unfinished."""
    unfinished = unfinished_splits(path)
    if not (path / "metadata.yaml").is_file():
        if unfinished:
            where = unfinished[0].relative_to(path)
            return BagCondition(False, f"its recording never finished (no metadata.yaml; unfinished {where})", True)
        return BagCondition(False, "it is not a rosbag2 bag (no metadata.yaml)")
    try:
        with Reader(path):
            pass
    except ReaderError as err:
        return BagCondition(False, f"rosbags cannot open it ({err})", True)
    if unfinished:
        return BagCondition(True, f"its last split never finished ({unfinished[0].relative_to(path)})", True)
    return BagCondition(True)


def _sequence_runs(path: Path, files: list[StorageFile]) -> dict[str, list[list[int]] | None] | None:
    """The newest saved runs: the unfinished split's, else metadata.yaml's (``None``: none saved)."""
    for state in reversed(files):
        saved = state.path.parent / SEQUENCE_FILE
        if not state.listed and saved.is_file():
            return SequenceRanges.from_json(saved.read_text())
    custom = (_metadata(path) or {}).get("custom_data") or {}
    return SequenceRanges.from_json(custom[SEQUENCE_KEY]) if SEQUENCE_KEY in custom else None


class _Numbering:
    """Hands each topic's recovered messages the first numbers of its saved runs, in order."""

    def __init__(self, runs: dict[str, list[list[int]] | None] | None) -> None:
        self.runs = runs
        self.numbers: dict[str, Iterator[int]] = {}

    def next(self, topic: str) -> int | None:
        """The message's number; ``None`` when the topic has none; raises ``StopIteration`` beyond its runs."""
        if self.runs is None or not self.runs.get(topic):
            return None
        if topic not in self.numbers:
            self.numbers[topic] = SequenceRanges.expand(self.runs[topic])
        return next(self.numbers[topic])


def _storage_of(files: list[StorageFile]) -> str:
    kinds = {_EXTENSIONS.get(state.path.suffix) for state in files}
    if len(kinds) != 1 or None in kinds:
        raise BagError(f"cannot recover storage files {[state.path.name for state in files]} (one kind, .mcap or .db3)")
    return kinds.pop()


def _rebuild(report: RecoveryReport, target: Path, runs: dict[str, list[list[int]] | None] | None) -> None:
    """Write every readable message of ``report.files`` into a new bag at ``target``, file for file."""
    numbering = _Numbering(runs)
    written: Counter = Counter()
    with BagWriter(target, storage=_storage_of(report.files)) as bag:
        for position, state in enumerate(report.files):
            bag.split()
            if any(not earlier.complete for earlier in report.files[:position]):
                numbering = _Numbering(None)  # after a hole the saved numbers no longer line up with messages
                report.sequences_kept = False
            for message in _stream(state):
                state.messages += 1
                if _write(bag, message, numbering, report):
                    written[message.topic] += 1
        if report.sequences_kept:
            for topic, topic_runs in runs.items():
                if topic_runs is None and topic in bag.topics:
                    bag.sequences.runs[topic] = None  # several publishers: readers must not key it by number
        else:
            bag.sequences.runs.clear()
    report.recovered = dict(written)


def _write(bag: BagWriter, message: SalvagedMessage, numbering: _Numbering, report: RecoveryReport) -> bool:
    """Write one salvaged message with its sequence number; ``False`` if it is dropped or its topic skipped."""
    if message.topic in report.skipped_topics:
        return False
    try:
        number = numbering.next(message.topic)
    except StopIteration:
        report.dropped[message.topic] += 1
        return False
    if message.topic not in bag.topics:
        try:
            bag.add_topic(message.topic, message.msgtype, message.qos)
        except BagError as err:
            report.skipped_topics[message.topic] = str(err)
            return False
    bag.write(message.topic, message.stamp, message.data, number)
    return True


def _swap_in(path: Path, rebuilt: Path, files: list[StorageFile]) -> Path:
    """Move the bag's original files to ``before_recovery/`` (a fresh name) and the rebuilt bag in their place."""
    originals = path / ORIGINALS_DIR
    number = 1
    while originals.exists():
        number += 1
        originals = path / f"{ORIGINALS_DIR}_{number}"
    originals.mkdir()
    moving = [path / "metadata.yaml", *(state.path if state.listed else state.path.parent for state in files)]
    for item in dict.fromkeys(moving):
        if item.exists():
            os.replace(item, originals / item.name)
    for item in rebuilt.iterdir():
        os.replace(item, path / item.name)
    return originals


def recover_bag(path: str | Path) -> RecoveryReport:
    """Rebuild the bag at ``path`` from its readable messages (module docstring); raises :class:`BagError`.

    A bag rosbags reads as it is, with no unfinished split, is left alone (the report lists no files).
    """
    path = Path(path)
    if not path.is_dir():
        raise BagError(f"{path} is not a bag directory")
    condition = bag_condition(path)
    if condition.readable and not condition.problem:
        return RecoveryReport(path, [])
    if not condition.recoverable:
        raise BagError(f"{path}: {condition.problem}")
    files = storage_files(path)
    if not files:
        raise BagError(f"{path} holds no storage file (.mcap or .db3) to recover")
    runs = _sequence_runs(path, files)
    report = RecoveryReport(path, files, sequences_kept=runs is not None)
    work = path / ".recovering"
    shutil.rmtree(work, ignore_errors=True)  # left by a recovery that was itself interrupted
    try:
        _rebuild(report, work / path.name, runs)
        if not report.message_count:
            raise BagError(f"{path}: no complete chunk or committed message to recover ({_stops(files)})")
        report.originals = _swap_in(path, work / path.name, files)
    finally:
        shutil.rmtree(work, ignore_errors=True)
    return report


def _stops(files: list[StorageFile]) -> str:
    return "; ".join(f"{state.path.name}: {state.stopped or 'complete'}" for state in files)


def describe(report: RecoveryReport) -> list[str]:
    """The report as lines for a user: per-topic counts, what was left out, where the originals are."""
    if not report.files:
        return [f"{report.path} is complete; nothing to recover"]
    lines = [f"recovered {report.message_count} messages into {report.path}:"]
    lines += [f"  {topic}: {count}" for topic, count in sorted(report.recovered.items())]
    for state in report.files:
        status = "complete" if state.complete else f"stopped: {state.stopped}"
        lines.append(f"  read {state.path.relative_to(report.path)}: {state.messages} messages ({status})")
    if report.dropped:
        lines.append(f"  dropped (after the last saved sequence numbers): {dict(report.dropped)}")
    for topic, reason in report.skipped_topics.items():
        lines.append(f"  skipped {topic}: {reason}")
    if not report.sequences_kept:
        lines.append("  no sequence numbers kept: readers pair records by order")
    lines.append(f"original files kept in {report.originals}")
    return lines
