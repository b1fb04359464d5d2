"""An append-only, fsynced log of danger states: each catastrophe's window is durable before anything learns from it.

Checkpoints come every N steps; danger states are too rare and too valuable to wait for the next one.
The fear node appends every catastrophe's k_r danger states here (one entry per catastrophe) before its
next fear update or checkpoint, once the records already queued are scored, and, on restart, replays the
entries its checkpoint does not already hold into D_D.

File layout: a header (``MAGIC``, a 4-byte length, then JSON with the state shape and dtype), then
entries of ``ENTRY_MAGIC``, state count (u32), CRC-32 of the payload (u32) and the payload (the
states' raw bytes). A kill in the middle of an append leaves a torn last entry; reading stops
before it and appending truncates it, so the log never serves half a state.
"""

from __future__ import annotations

import json
import os
import struct
import zlib
from pathlib import Path

import numpy as np

from fear_ros.core.checkpoint import CheckpointError, fsync_directory

MAGIC = b"FRDLOG\x00\x01"
ENTRY_MAGIC = b"DE"
_ENTRY_HEADER = struct.Struct("<2sII")  # magic, state count, CRC-32 of the payload
_LENGTH = struct.Struct("<I")

#: File name inside a run directory, next to fear.pt.
DANGER_LOG = "danger_log.bin"


class DangerLog:
    """Appends danger windows durably and reads them back; one file per run directory."""

    def __init__(self, path: str | Path, state_shape: tuple[int, ...], state_dtype: str) -> None:
        self.path = Path(path)
        self.state_shape = tuple(int(s) for s in state_shape)
        self.state_dtype = np.dtype(state_dtype)
        self.state_bytes = int(np.prod(self.state_shape, dtype=np.int64)) * self.state_dtype.itemsize
        self.entries = 0
        self.torn_bytes = 0  #: bytes of a torn last entry dropped when the log was opened
        self._stream = None

    # --- reading ---------------------------------------------------------------------------------

    def read(self) -> list[np.ndarray]:
        """Every complete entry, oldest first, each an array ``(count, *state_shape)``; [] without a file."""
        entries, _ = self._scan()
        return entries

    def _header(self) -> bytes:
        meta = json.dumps({"state_shape": list(self.state_shape), "state_dtype": self.state_dtype.str})
        return MAGIC + _LENGTH.pack(len(meta)) + meta.encode()

    def _scan(self) -> tuple[list[np.ndarray], int]:
        """Complete entries and the byte offset where the valid part of the file ends."""
        if not self.path.is_file():
            return [], 0
        data = self.path.read_bytes()
        header = self._header()
        if not data.startswith(MAGIC):
            raise CheckpointError(f"{self.path} is not a fear_ros danger log")
        if not data.startswith(header):
            raise CheckpointError(f"{self.path} holds states of another shape or dtype than {self.state_shape}")
        entries, offset = [], len(header)
        while offset + _ENTRY_HEADER.size <= len(data):
            magic, count, crc = _ENTRY_HEADER.unpack_from(data, offset)
            end = offset + _ENTRY_HEADER.size + count * self.state_bytes
            payload = data[offset + _ENTRY_HEADER.size : end]
            if magic != ENTRY_MAGIC or end > len(data) or zlib.crc32(payload) != crc:
                break  # a torn or damaged tail: everything before it is intact
            entries.append(np.frombuffer(payload, self.state_dtype).reshape(count, *self.state_shape).copy())
            offset = end
        return entries, offset

    # --- writing ---------------------------------------------------------------------------------

    def open(self, keep_existing: bool) -> list[np.ndarray]:
        """Open for appending and return the entries already there (none unless ``keep_existing``).

        Without ``keep_existing`` an existing log (a previous run's) is moved aside to ``<name>.prev``,
        never deleted. A torn last entry is cut off.
        """
        if not keep_existing and self.path.exists():
            os.replace(self.path, self.path.with_name(self.path.name + ".prev"))
        entries, valid_end = self._scan()
        self.path.parent.mkdir(parents=True, exist_ok=True)
        if not self.path.exists():
            self.path.write_bytes(self._header())
            valid_end = len(self._header())
            fsync_directory(self.path.parent)
        self.torn_bytes = self.path.stat().st_size - valid_end
        self._stream = open(self.path, "r+b")  # noqa: SIM115 - kept open for the run
        self._stream.truncate(valid_end)
        self._stream.seek(valid_end)
        self.entries = len(entries)
        return entries

    def append(self, states: list[np.ndarray] | np.ndarray) -> None:
        """Write one catastrophe's danger states and fsync before returning."""
        batch = np.ascontiguousarray(np.asarray(states, dtype=self.state_dtype).reshape(-1, *self.state_shape))
        if len(batch) == 0:
            return
        if self._stream is None:
            raise RuntimeError("DangerLog.open() must be called before append()")
        payload = batch.tobytes()
        self._stream.write(_ENTRY_HEADER.pack(ENTRY_MAGIC, len(batch), zlib.crc32(payload)) + payload)
        self._stream.flush()
        os.fsync(self._stream.fileno())
        self.entries += 1

    def close(self) -> None:
        if self._stream is not None:
            self._stream.close()
            self._stream = None
