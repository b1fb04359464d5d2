"""Write a rosbag2 bag message by message: MCAP (default) or sqlite3, optionally split, sequence numbers kept.

Layout (what ``ros2 bag record`` writes, readable by ``ros2 bag info`` / ``ros2 bag play`` and by
``rosbags``' ``AnyReader``)::

    <bag>/metadata.yaml           rosbag2 version 9, every storage file listed in order
    <bag>/<bag>_0.mcap            the first storage file (``.db3`` for sqlite3)
    <bag>/<bag>_1.mcap            the next one, when a split limit was reached

Each storage file is written by ``rosbags.rosbag2.Writer`` into ``<bag>/<bag>_<k>/`` and moved up
when it is complete; ``metadata.yaml`` is rewritten (atomically) after every completed file. SIGINT
and SIGTERM reach :meth:`BagWriter.close` and leave the whole recording. ``rosbags`` has no split
mechanism of its own; this is the same multi-file layout rosbag2 uses.

Crash safety. A process killed outright (SIGKILL, an OOM kill) leaves every completed split readable
and the current one unfinished: ``<bag>/<bag>_<k>/<bag>_<k>.mcap`` without its summary, or a
``.db3`` with its write-ahead log. :meth:`BagWriter.flush` bounds what that costs: it closes the
pending MCAP chunk (the sqlite3 writer: commits its transaction) and hands it to the OS, once
``chunk_bytes`` of messages (default 512 KiB) are pending or ``flush_interval_s`` (default 1 s) has
passed since the last flush. A SIGKILL therefore loses at most the pending chunk: at most
``chunk_bytes`` of message data and ``flush_interval_s`` of recording. ``fear_ros.bag.recovery``
(``fear-ros bag-recover``) rebuilds the bag from what was flushed. Nothing is fsync'ed: after a
power loss the OS may have lost more. Before each flush the sequence runs so far are saved in
``<bag>/<bag>_<k>/fear_ros_sequences.json`` (atomically), so a recovered bag keeps them.
``rosbags`` offers no chunk size, flush or commit option (its MCAP writer closes a chunk above 1 MiB,
its sqlite3 writer commits once, at close), so :func:`_persist` calls into its storage writers
(``rosbags`` is pinned in requirements.txt; tests/test_bag_recovery.py checks the bound).

Memory is bounded: the MCAP writer holds at most one chunk plus a small index entry per chunk; the
sqlite3 writer leaves caching to sqlite.

Sequence numbers. The bag keeps, per topic, the DDS publication sequence numbers of the messages
it holds, as runs ``[first, count]`` under ``custom_data['fear_ros.sequence_ranges']`` (JSON). A
complete recording of one publisher is a single run per topic. Readers use them to re-pair the
env's per-step topics exactly as the live subscribers do (``fear_ros.bag.records``).

Log times. A message's timestamp is its receive time (ns since the epoch). Within a topic the
writer makes timestamps strictly increasing (a tie is moved 1 ns later), so reading a topic in
timestamp order always gives the order in which it was received.
"""

from __future__ import annotations

import json
import os
import shutil
import time
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

import yaml
from rosbags.interfaces import Connection, Qos, QosDurability, QosHistory, QosLiveliness, QosReliability, QosTime
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.typesys.store import Typestore

from fear_ros.config import BAG_CHUNK_BYTES, BAG_FLUSH_INTERVAL_S, BAG_STORAGES
from msg_adapters.serialized import jazzy_typestore

#: ``custom_data`` key of the per-topic publication sequence runs.
SEQUENCE_KEY = "fear_ros.sequence_ranges"
#: Per-split file holding the sequence runs at the last flush (an unfinished split has no metadata yet).
SEQUENCE_FILE = "fear_ros_sequences.json"
#: Message bytes pending in the current chunk that trigger a flush (rosbags itself closes one above 1 MiB).
CHUNK_BYTES = BAG_CHUNK_BYTES
#: Bytes an MCAP message record adds to the message (opcode, length, channel, sequence, two times):
#: counted so that ``chunk_bytes`` of small messages is ``chunk_bytes`` of file.
_MESSAGE_RECORD_OVERHEAD = 31
#: Seconds after which pending messages are flushed, however few.
FLUSH_INTERVAL_S = BAG_FLUSH_INTERVAL_S
#: Storage plugins by the names users type (RecorderOptions' choices).
STORAGES = {"mcap": StoragePlugin.MCAP, "sqlite3": StoragePlugin.SQLITE3}
assert tuple(STORAGES) == BAG_STORAGES
_EXTENSIONS = {"mcap": "mcap", "sqlite3": "db3"}


class BagError(RuntimeError):
    """A bag cannot be created, written or read as asked."""


class SequenceRanges:
    """Publication sequence numbers per topic as runs ``[first, count]``.

    A topic whose numbers go back (several publishers interleaving, e.g. ``diagnostics``) or whose
    runs exceed ``max_runs`` is marked ``None``: its messages cannot be keyed by sequence number,
    and keeping them would grow without bound.
    """

    def __init__(self, max_runs: int = 1_000) -> None:
        self.max_runs = max_runs
        self.runs: dict[str, list[list[int]] | None] = {}

    def add(self, topic: str, sequence_number: int) -> None:
        """Append one message's sequence number to its topic's runs."""
        runs = self.runs.setdefault(topic, [])
        if runs is None:
            return
        if runs and sequence_number == runs[-1][0] + runs[-1][1]:
            runs[-1][1] += 1
        elif len(runs) >= self.max_runs or (runs and sequence_number < runs[-1][0] + runs[-1][1]):
            self.runs[topic] = None
        else:
            runs.append([int(sequence_number), 1])

    def to_json(self) -> str:
        return json.dumps(self.runs, separators=(",", ":"))

    @staticmethod
    def from_json(text: str) -> dict[str, list[list[int]] | None]:
        """Parse :meth:`to_json` output; raises :class:`BagError` on anything else."""
        try:
            data = json.loads(text)
            if not isinstance(data, dict):
                raise TypeError("not an object")
            for runs in data.values():
                if runs is not None and not all(len(run) == 2 and run[1] >= 1 for run in runs):
                    raise ValueError(f"bad runs {runs!r}")
        except (ValueError, TypeError) as err:
            raise BagError(f"custom_data {SEQUENCE_KEY!r} is not a sequence-run object: {err}") from None
        return data

    @staticmethod
    def expand(runs: Sequence[Sequence[int]]) -> Iterator[int]:
        """The sequence numbers the runs describe, in bag order."""
        for first, count in runs:
            yield from range(first, first + count)


class BagWriter:
    """A rosbag2 bag written one message at a time (see the module docstring for the layout).

    Args:
        path: Bag directory to create; it must not exist yet (a bag is never overwritten).
        storage: ``"mcap"`` (Jazzy's default) or ``"sqlite3"``.
        split_bytes: Start a new storage file once this many bytes of message data are in the
            current one (0: never).
        split_duration_ns: Start a new storage file once a message is this much later than the
            first one of the current file (0: never).
        typestore: Message definitions for the connections (default: ROS 2 Jazzy's).
        chunk_bytes: Flush once this many bytes of messages are pending (at most what a SIGKILL loses).
        flush_interval_s: Flush pending messages this long after the last flush (checked on every
            write and by :meth:`flush_if_due`).
    """

    def __init__(
        self,
        path: str | Path,
        storage: str = "mcap",
        split_bytes: int = 0,
        split_duration_ns: int = 0,
        typestore: Typestore | None = None,
        chunk_bytes: int = CHUNK_BYTES,
        flush_interval_s: float = FLUSH_INTERVAL_S,
    ) -> None:
        if storage not in STORAGES:
            raise BagError(f"unknown storage {storage!r}; use one of {sorted(STORAGES)}")
        if split_bytes < 0 or split_duration_ns < 0:
            raise BagError("split limits must be >= 0")
        if chunk_bytes < 1 or flush_interval_s <= 0:
            raise BagError("chunk_bytes must be >= 1 and flush_interval_s > 0")
        self.path = Path(path)
        if self.path.exists():
            raise BagError(f"{self.path} exists already; a bag is never overwritten")
        self.storage = storage
        self.split_bytes = int(split_bytes)
        self.split_duration_ns = int(split_duration_ns)
        self.chunk_bytes = int(chunk_bytes)
        self.flush_interval_s = float(flush_interval_s)
        self.typestore = typestore or jazzy_typestore()
        self.sequences = SequenceRanges()
        self.topics: dict[str, tuple[str, list[Qos]]] = {}
        self.files: list[str] = []
        self.message_count = 0
        self._merged: dict[str, Any] | None = None
        self._writer: Writer | None = None
        self._connections: dict[str, Connection] = {}
        self._last_stamp: dict[str, int] = {}
        self._split_bytes_written = 0
        self._split_first_stamp: int | None = None
        self._unflushed_bytes = 0
        self._flushed_at = time.monotonic()
        self._closed = False
        self.path.mkdir(parents=True)
        self._open_split()

    # -- topics and messages -------------------------------------------------------------------

    def add_topic(self, topic: str, msgtype: str, qos: Sequence[Qos] = ()) -> None:
        """Register ``topic`` (absolute name) with type ``msgtype`` (``pkg/msg/Name``) and its offered QoS."""
        if topic in self.topics:
            if self.topics[topic][0] != msgtype:
                raise BagError(f"topic {topic} is already recorded as {self.topics[topic][0]}, not {msgtype}")
            return
        if msgtype not in self.typestore.fielddefs:
            raise BagError(f"message type {msgtype} has no definition in the ROS 2 Jazzy typestore")
        self.topics[topic] = (msgtype, list(qos))
        self._connect(topic)

    def write(self, topic: str, timestamp_ns: int, data: bytes | memoryview, sequence_number: int | None = None) -> int:
        """Write one serialized (CDR) message; returns the log time used (strictly increasing per topic)."""
        if self._writer is None:
            raise BagError(f"bag {self.path} is closed")
        if topic not in self._connections:
            raise BagError(f"topic {topic} was not added to bag {self.path}")
        stamp = max(int(timestamp_ns), self._last_stamp.get(topic, -1) + 1)
        if self._split_due(stamp, len(data)):
            self._close_split()
            self._open_split()
        self._writer.write(self._connections[topic], stamp, data)
        self._last_stamp[topic] = stamp
        self._split_bytes_written += len(data)
        if self._split_first_stamp is None:
            self._split_first_stamp = stamp
        if sequence_number is not None:
            self.sequences.add(topic, sequence_number)
        self.message_count += 1
        self._unflushed_bytes += len(data) + _MESSAGE_RECORD_OVERHEAD
        self.flush_if_due()
        return stamp

    def flush_if_due(self) -> None:
        """:meth:`flush` once ``chunk_bytes`` are pending or ``flush_interval_s`` has passed (call it when idle)."""
        if self._unflushed_bytes and (
            self._unflushed_bytes >= self.chunk_bytes or time.monotonic() - self._flushed_at >= self.flush_interval_s
        ):
            self.flush()

    def flush(self) -> None:
        """Put every message written so far where a SIGKILL of this process cannot take it."""
        if self._writer is None or not self._unflushed_bytes:
            return
        # Runs first: if the kill falls in between, they cover more messages than the file holds, which
        # recovery handles (it numbers the messages it finds); fewer would leave messages unnumbered.
        save_sequence_file(self._split_dir(), self.sequences)
        _persist(self._writer, self.storage)
        self._unflushed_bytes = 0
        self._flushed_at = time.monotonic()

    def split(self) -> None:
        """Finish the current storage file and start the next one (no-op while it is empty)."""
        if self._writer is not None and self._split_first_stamp is not None:
            self._close_split()
            self._open_split()

    def close(self) -> None:
        """Finish the current storage file and write the final ``metadata.yaml`` (idempotent)."""
        if self._closed:
            return
        self._closed = True
        self._close_split()

    def __enter__(self) -> BagWriter:
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.close()

    # -- splits ---------------------------------------------------------------------------------

    def _split_due(self, stamp: int, size: int) -> bool:
        if self._split_first_stamp is None:
            return False  # never leave a storage file empty
        by_size = self.split_bytes and self._split_bytes_written + size > self.split_bytes
        by_time = self.split_duration_ns and stamp - self._split_first_stamp >= self.split_duration_ns
        return bool(by_size or by_time)

    def _split_dir(self) -> Path:
        return self.path / f"{self.path.name}_{len(self.files)}"

    def _open_split(self) -> None:
        writer = Writer(self._split_dir(), version=9, storage_plugin=STORAGES[self.storage])
        writer.open()
        if self.storage == "sqlite3":
            # A write-ahead log: each flush commits cheaply, and a killed writer's commits survive in it.
            writer.storage.conn.execute("PRAGMA journal_mode=WAL")
            writer.storage.conn.execute("PRAGMA synchronous=NORMAL")
        self._writer = writer
        self._connections = {}
        for topic in self.topics:
            self._connect(topic)
        self._split_bytes_written = 0
        self._split_first_stamp = None
        self._unflushed_bytes = 0

    def _connect(self, topic: str) -> None:
        msgtype, qos = self.topics[topic]
        self._connections[topic] = self._writer.add_connection(
            topic, msgtype, typestore=self.typestore, offered_qos_profiles=qos
        )

    def _close_split(self) -> None:
        writer, self._writer = self._writer, None
        if writer is None:
            return
        writer.set_custom_data(SEQUENCE_KEY, self.sequences.to_json())
        if self.storage == "sqlite3":  # a finished file is a plain rollback-journal database again
            writer.storage.conn.commit()
            writer.storage.conn.execute("PRAGMA journal_mode=DELETE")
        writer.close()
        split_dir = self._split_dir()
        name = f"{split_dir.name}.{_EXTENSIONS[self.storage]}"
        os.replace(split_dir / name, self.path / name)
        split_info = yaml.safe_load((split_dir / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
        shutil.rmtree(split_dir)
        self.files.append(name)
        self._merged = merge_split_metadata(self._merged, split_info)
        write_metadata(self.path, self._merged)


def _persist(writer: Writer, storage: str) -> None:
    """Close the pending MCAP chunk (or commit the sqlite3 transaction) and hand it to the OS.

    rosbags' storage writers have no public flush, so this uses their parts (rosbags 0.11).
    """
    if storage == "mcap":
        mcap = writer.storage
        if mcap.chunk.bio.tell():  # rosbags closed it itself when it grew past 1 MiB
            mcap.close_chunk()
        mcap.bio.flush()
    else:
        writer.storage.conn.commit()


def save_sequence_file(split_dir: Path, sequences: SequenceRanges) -> None:
    """Write the runs so far to ``split_dir/SEQUENCE_FILE`` atomically (a crash leaves the old or the new one)."""
    temporary = split_dir / f"{SEQUENCE_FILE}.tmp"
    temporary.write_text(sequences.to_json())
    os.replace(temporary, split_dir / SEQUENCE_FILE)


def merge_split_metadata(merged: dict[str, Any] | None, split: dict[str, Any]) -> dict[str, Any]:
    """Fold one storage file's ``rosbag2_bagfile_information`` into the bag's (files in order)."""
    if merged is None:
        return split
    merged = dict(merged)
    merged["relative_file_paths"] = [*merged["relative_file_paths"], *split["relative_file_paths"]]
    merged["files"] = [*merged["files"], *split["files"]]
    merged["message_count"] += split["message_count"]
    counted = [entry for entry in (merged, split) if entry["message_count"]]
    if counted:
        start = min(entry["starting_time"]["nanoseconds_since_epoch"] for entry in counted)
        end = max(
            entry["starting_time"]["nanoseconds_since_epoch"] + entry["duration"]["nanoseconds"] for entry in counted
        )
        merged["starting_time"] = {"nanoseconds_since_epoch": start}
        merged["duration"] = {"nanoseconds": end - start}
    topics = {
        (t["topic_metadata"]["name"], t["topic_metadata"]["type"]): dict(t) for t in merged["topics_with_message_count"]
    }
    for entry in split["topics_with_message_count"]:
        key = (entry["topic_metadata"]["name"], entry["topic_metadata"]["type"])
        if key in topics:
            topics[key]["message_count"] += entry["message_count"]
        else:
            topics[key] = dict(entry)
    merged["topics_with_message_count"] = list(topics.values())
    merged["custom_data"] = split.get("custom_data")  # sequence runs are cumulative
    return merged


def write_metadata(path: Path, information: dict[str, Any]) -> None:
    """Write ``<path>/metadata.yaml`` atomically (a reader never sees half a file)."""
    temporary = path / "metadata.yaml.tmp"
    temporary.write_text(yaml.safe_dump({"rosbag2_bagfile_information": information}, sort_keys=False))
    os.replace(temporary, path / "metadata.yaml")


def qos_to_rosbags(profile: Any) -> Qos:
    """An ``rclpy.qos.QoSProfile`` (or a discovered endpoint's profile) as the Qos a bag connection offers.

    Duck-typed, so this module needs no rclpy; enum values are rmw's, which rosbags shares.
    """

    def duration(value: Any) -> QosTime:
        sec, nsec = divmod(int(value.nanoseconds), 10**9)
        return QosTime(sec, nsec)

    return Qos(
        history=QosHistory(int(profile.history)),
        depth=int(profile.depth),
        reliability=QosReliability(int(profile.reliability)),
        durability=QosDurability(int(profile.durability)),
        deadline=duration(profile.deadline),
        lifespan=duration(profile.lifespan),
        liveliness=QosLiveliness(int(profile.liveliness)),
        liveliness_lease_duration=duration(profile.liveliness_lease_duration),
        avoid_ros_namespace_conventions=bool(profile.avoid_ros_namespace_conventions),
    )
