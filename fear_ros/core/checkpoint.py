"""Atomic, checksummed checkpoint files, read back without unpickling arbitrary objects.

File layout: ``MAGIC`` (8 bytes, the container version in its last byte), the SHA-256 of the body
(32 bytes), then the body, a ``torch.save`` archive of plain tensors, numbers, strings and dicts.
A file is written to a temporary name, fsynced and renamed, and its directory fsynced, so a crash
leaves either the previous checkpoint or the new one, never half of one.

The body streams both ways: ``torch.save`` writes it to the file through a hash, and ``torch.load``
reads it from the file once a first pass has checked its hash. A checkpoint is never held in memory
as bytes. A full Atari replay is 2.7 GiB of frames, and holding it as bytes cost 2x that on save and
3x on load (BENCHMARKS.md, Atari buffers).
"""

from __future__ import annotations

import contextlib
import hashlib
import io
import os
import tempfile
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any, BinaryIO

#: First bytes of every fear_ros checkpoint; the last byte is the container version.
MAGIC = b"FEARROS\x01"
_DIGEST_SIZE = hashlib.sha256().digest_size
_HEADER_SIZE = len(MAGIC) + _DIGEST_SIZE
#: Bytes per read while a checkpoint's hash is checked.
_HASH_CHUNK = 1 << 20


class CheckpointError(RuntimeError):
    """A checkpoint is missing, truncated, corrupt or from an incompatible configuration."""


def write_durably(path: str | Path, write: Callable[[BinaryIO], None]) -> Path:
    """Replace ``path`` by what ``write`` writes to the stream it is given, atomically (temporary file, fsync,
    rename, fsync of the directory)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    # A writer killed mid-write (SIGKILL, power cut) leaves its temporary behind; one process writes
    # a given file, so any earlier one is garbage, and removing it keeps kills from piling them up.
    for stale in path.parent.glob(f".{path.name}.*.tmp"):
        stale.unlink(missing_ok=True)
    handle, temporary = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        # mkstemp makes the file 0600; a checkpoint gets the mode of any other new file (a shield run by another
        # user account loads the fear.pt that training wrote).
        os.chmod(temporary, _new_file_mode())
        with os.fdopen(handle, "wb") as stream:
            write(stream)
            stream.flush()
            os.fsync(stream.fileno())
        os.replace(temporary, path)
    except BaseException:
        Path(temporary).unlink(missing_ok=True)
        raise
    fsync_directory(path.parent)
    return path


def _new_file_mode() -> int:
    """The mode ``open`` gives a new file here (0o666 less the umask), read without setting the umask (Linux)."""
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("Umask:"):
                return 0o666 & ~int(line.split()[1], 8)
    except OSError:
        pass
    return 0o644


def fsync_directory(directory: Path) -> None:
    """Make a rename or a new file in ``directory`` survive a power cut."""
    descriptor = os.open(directory, os.O_RDONLY)
    try:
        os.fsync(descriptor)
    finally:
        os.close(descriptor)


class _HashingWriter:
    """A stream's ``write`` that also hashes what passes: ``torch.save`` writes the body through it."""

    def __init__(self, stream: BinaryIO) -> None:
        self.stream = stream
        self.hash = hashlib.sha256()

    def write(self, data: bytes | memoryview) -> int:
        self.hash.update(data)  # torch hands each tensor's memory over as a memoryview: no copy here either
        return self.stream.write(data)

    def flush(self) -> None:
        self.stream.flush()


class _BodyReader:
    """The body of an open checkpoint as a file of its own: ``torch.load`` reads the archive's offsets from its
    first byte, which comes after the header here."""

    def __init__(self, stream: BinaryIO, start: int) -> None:
        self.stream = stream
        self.start = start

    def seek(self, offset: int, whence: int = io.SEEK_SET) -> int:
        if whence == io.SEEK_SET:
            offset += self.start
        return self.stream.seek(offset, whence) - self.start

    def tell(self) -> int:
        return self.stream.tell() - self.start

    def read(self, size: int = -1) -> bytes:
        return self.stream.read(size)

    def readinto(self, buffer: bytearray | memoryview) -> int:
        return self.stream.readinto(buffer)  # torch reads each tensor straight into its storage


def save_checkpoint(path: str | Path, payload: dict[str, Any]) -> Path:
    """Write ``payload`` to ``path`` atomically: a crash mid-write never destroys the previous checkpoint."""
    import torch  # here, not at the top: env_node imports CheckpointError and needs no torch

    def write(stream: BinaryIO) -> None:
        stream.write(MAGIC + bytes(_DIGEST_SIZE))  # the digest is known once the body is written
        body = _HashingWriter(stream)
        torch.save(payload, body)
        stream.seek(len(MAGIC))
        stream.write(body.hash.digest())

    return write_durably(path, write)


def _digest_of_rest(stream: BinaryIO) -> bytes:
    """SHA-256 of the stream from where it is to its end, read a chunk at a time."""
    digest, chunk = hashlib.sha256(), bytearray(_HASH_CHUNK)
    view = memoryview(chunk)
    while size := stream.readinto(chunk):
        digest.update(view[:size])
    return digest.digest()


def load_checkpoint(path: str | Path, expected_format: str | None = None) -> dict[str, Any]:
    """Read and verify a checkpoint; any failure becomes a clear :class:`CheckpointError`.

    Checks the container version, the checksum, loads with ``weights_only=True`` (no code runs from
    a foreign file) and, with ``expected_format``, the payload's ``format`` (agent vs fear file).
    """
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"no checkpoint at {path}")
    # One open file for both passes: a checkpoint renamed over this one meanwhile cannot mix into what is read.
    with path.open("rb") as stream:
        header = stream.read(_HEADER_SIZE)
        if header[: len(MAGIC) - 1] != MAGIC[:-1]:
            raise CheckpointError(f"checkpoint {path} is unreadable (not a fear_ros checkpoint)")
        if header[: len(MAGIC)] != MAGIC:
            raise CheckpointError(
                f"checkpoint {path} has container version {header[len(MAGIC) - 1]}, this fear_ros reads {MAGIC[-1]}"
            )
        if len(header) < _HEADER_SIZE or _digest_of_rest(stream) != header[len(MAGIC) :]:
            raise CheckpointError(f"checkpoint {path} is unreadable (checksum mismatch: truncated or corrupt)")
        import torch

        stream.seek(_HEADER_SIZE)
        try:
            payload = torch.load(_BodyReader(stream, _HEADER_SIZE), map_location="cpu", weights_only=True)
        except Exception as err:  # torch raises many types for foreign content
            raise CheckpointError(f"checkpoint {path} is unreadable ({type(err).__name__}: {err})") from None
    if not isinstance(payload, dict):
        raise CheckpointError(f"checkpoint {path} does not hold a dict")
    if expected_format is not None and payload.get("format") != expected_format:
        raise CheckpointError(f"checkpoint {path} holds {payload.get('format')!r}, expected {expected_format!r}")
    return payload


@contextlib.contextmanager
def restoring_from(path: str | Path) -> Iterator[None]:
    """Wrap the ``load_state_dict`` calls that apply a checkpoint: a mismatch is a clear CheckpointError.

    A checkpoint from another configuration (other observation shape, network size, capacities) makes
    torch and numpy raise shape or key errors; they are reported as the file not fitting this run.
    """
    try:
        yield
    except (RuntimeError, KeyError, ValueError, TypeError, IndexError) as err:
        message = str(err).splitlines()[0] if str(err) else type(err).__name__
        raise CheckpointError(f"checkpoint {path} does not fit this configuration: {message}") from None


#: File names inside a run directory. The trainer and the ROS nodes write the same two files, so a
#: run started in-process can be resumed by the pipeline and the other way round.
AGENT_CHECKPOINT = "agent.pt"
FEAR_CHECKPOINT = "fear.pt"

#: Payload formats of the two files (checked on load by whoever needs to tell them apart).
AGENT_FORMAT = "fear_ros.agent/1"
FEAR_FORMAT = "fear_ros.fear/1"


#: Key of fear.pt that holds F(s, u)'s learner (``CommandFearLearner.state_dict``) when ``command_fear`` is on.
COMMAND_FEAR_KEY = "command_fear"


def save_fear_checkpoint(
    run_dir: str | Path,
    step: int,
    fear_state: dict,
    config_document: dict,
    danger_log_entries: int = 0,
    command_fear_state: dict | None = None,
) -> Path:
    """``run_dir/fear.pt``: the danger and safe buffers and the fear model after env step ``step``.

    ``danger_log_entries``: how many entries of the run's danger log the buffers already hold, so a
    restart replays only the newer ones. ``command_fear_state``: F(s, u)'s learner, stored under
    :data:`COMMAND_FEAR_KEY` (absent when None, so files without it read as before).
    """
    payload = {
        "format": FEAR_FORMAT,
        "step": step,
        "fear": fear_state,
        "config": config_document,
        "danger_log_entries": danger_log_entries,
    }
    if command_fear_state is not None:
        payload[COMMAND_FEAR_KEY] = command_fear_state
    return save_checkpoint(Path(run_dir) / FEAR_CHECKPOINT, payload)


def save_agent_checkpoint(
    run_dir: str | Path,
    step: int,
    agent_state: dict,
    replica_network_state: dict,
    recorder_state: dict,
    config_document: dict,
    counts: dict[str, int] | None = None,
) -> Path:
    """``run_dir/agent.pt``: Q-networks, optimiser, replay, the fear replica and the episode metrics.

    ``counts`` are the run's counters so far (agent_node's lost records, rejections, stale syncs, …),
    so that a resumed agent keeps counting from them.
    """
    payload = {
        "format": AGENT_FORMAT,
        "step": step,
        "agent": agent_state,
        "fear_replica": replica_network_state,
        "recorder": recorder_state,
        "config": config_document,
        "counts": dict(counts or {}),
    }
    return save_checkpoint(Path(run_dir) / AGENT_CHECKPOINT, payload)


def checkpoint_counts(payload: dict[str, Any], path: str | Path) -> dict[str, int]:
    """The ``counts`` of an agent checkpoint (``{}`` in files written before they were saved)."""
    counts = payload.get("counts", {})
    if not isinstance(counts, dict) or not all(
        isinstance(k, str) and isinstance(v, int) and not isinstance(v, bool) and v >= 0 for k, v in counts.items()
    ):
        raise CheckpointError(f"{path}: 'counts' must map counter names to non-negative integers")
    return dict(counts)
