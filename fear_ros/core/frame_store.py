"""Image stacks with each frame stored once: a reference-counted frame pool and arrays of stacks that index it.

An Atari observation is a stack of the last K = 4 frames (``FrameStackObservation``, shape ``(K, H, W)``),
so consecutive observations of an episode share K - 1 frames, and a transition's s' is the next one's s.
Storing the stacks as arrays writes every frame up to 2K = 8 times in the replay. Here a stack is K slot
indices into a :class:`FrameStore`, and a frame equal, byte for byte, to one stored recently is not
stored again. Sharing is found by content, never assumed: a reset stack (the first frame repeated, as
gymnasium pads) costs one frame, a stack that shares nothing (a restarted env, another env's
interleaved stream) is stored whole, and every stack reads back exactly as it was added.
"""

from __future__ import annotations

import zlib
from collections import deque

import numpy as np

#: How many of the newest stored frames a new frame is compared with (by checksum, then byte for byte).
#: A stack reuses frames of stacks added at most K steps of its stream earlier; 1024 covers that for
#: hundreds of interleaved streams (vector envs, robots) at no cost for one.
RECENT_FRAMES = 1024


class FrameStoreFull(RuntimeError):
    """Every slot of a :class:`FrameStore` holds a frame that some stack still uses."""


class FrameStore:
    """A pool of ``capacity`` frames, each counted by the stacks that use it and freed when none does.

    The pool is allocated lazily by the OS (``np.zeros``) and freed slots are reused first, so the
    resident memory follows the most frames ever held at once, not ``capacity``.
    """

    def __init__(self, capacity: int, frame_shape: tuple[int, ...], dtype: str) -> None:
        self.frames = np.zeros((capacity, *frame_shape), dtype=dtype)
        self.references = np.zeros(capacity, dtype=np.int32)
        self.high_water = 0  # slots from here on were never used
        self._free = np.zeros(capacity, dtype=np.int32)  # a stack of freed slots, newest on top
        self._free_count = 0
        self._checksums = np.zeros(capacity, dtype=np.uint32)
        self._recent: dict[int, int] = {}  # checksum -> slot of a recently stored frame
        self._recent_order: deque[tuple[int, int]] = deque()
        self._last: list[int] = []  # slots of the stack put last

    @property
    def capacity(self) -> int:
        return len(self.frames)

    @property
    def frame_shape(self) -> tuple[int, ...]:
        return self.frames.shape[1:]

    def available(self) -> int:
        """Slots a new frame can take now."""
        return self._free_count + self.capacity - self.high_water

    def in_use(self) -> int:
        """Distinct frames some stack uses."""
        return self.high_water - self._free_count

    def put(self, stack: np.ndarray) -> np.ndarray:
        """Store a stack (K frames, C-contiguous); returns its K slots, one reference each."""
        slots: list[int] = []
        for k, frame in enumerate(stack):
            data = frame.tobytes()
            slot = self._same_as_neighbour(data, k, slots)
            if slot is None:
                slot = self._put_frame(frame, data)
            self.references[slot] += 1
            slots.append(slot)
        self._last = slots
        return np.array(slots, dtype=np.int32)

    def _same_as_neighbour(self, data: bytes, k: int, slots: list[int]) -> int | None:
        """The slot of frame ``k``'s likely twin, if its bytes are ``data``: no checksum needed.

        In one stream, frame k of a stack is frame k + 1 of the stack put before (s' after s, the next
        state of a window) or frame k of it (the next s after s'); a reset stack repeats its frame.
        """
        last = self._last
        for candidate in (
            last[k + 1] if k + 1 < len(last) else None,
            last[k] if k < len(last) else None,
            slots[k - 1] if k else None,
        ):
            if candidate is not None and self.references[candidate] > 0 and self.frames[candidate].tobytes() == data:
                return candidate
        return None

    def _put_frame(self, frame: np.ndarray, data: bytes) -> int:
        """The slot of a recently stored frame equal to ``frame`` (by checksum, then bytes), or a new one."""
        checksum = zlib.crc32(data)
        slot = self._recent.get(checksum)
        # The checksum only finds a candidate; the bytes decide, so a collision never mixes frames.
        if slot is None or self.frames[slot].tobytes() != data:
            slot = self._allocate()
            self.frames[slot] = frame
            self._remember(checksum, slot)
        return slot

    def _allocate(self) -> int:
        if self._free_count:
            self._free_count -= 1
            return int(self._free[self._free_count])
        if self.high_water == self.capacity:
            raise FrameStoreFull(f"all {self.capacity} frame slots are in use")
        self.high_water += 1
        return self.high_water - 1

    def _remember(self, checksum: int, slot: int) -> None:
        self._recent[checksum] = slot
        self._checksums[slot] = checksum
        self._recent_order.append((checksum, slot))
        if len(self._recent_order) > RECENT_FRAMES:
            old_checksum, old_slot = self._recent_order.popleft()
            if self._recent.get(old_checksum) == old_slot:
                del self._recent[old_checksum]

    def release(self, slots: np.ndarray) -> None:
        """Drop one reference to each slot; a slot nobody uses any more is free (and never matched again)."""
        for slot in slots.tolist():
            self.references[slot] -= 1
            if self.references[slot] == 0:
                checksum = int(self._checksums[slot])
                if self._recent.get(checksum) == slot:
                    del self._recent[checksum]
                self._free[self._free_count] = slot
                self._free_count += 1

    def restore(self, frames: np.ndarray, stacks: list[np.ndarray]) -> None:
        """Replace the contents by ``frames`` (slots 0..n-1) used by the slot arrays ``stacks`` (a checkpoint).

        Reference counts are recounted from ``stacks``; the newest stack of each array is remembered,
        so the stream that continues after a restart shares frames with it again.
        """
        if len(frames) > self.capacity:
            raise ValueError(f"checkpoint holds {len(frames)} frames, this store has room for {self.capacity}")
        used = [np.asarray(slots, dtype=np.int64).ravel() for slots in stacks]
        if any(len(slots) and (slots.min() < 0 or slots.max() >= len(frames)) for slots in used):
            raise ValueError(f"checkpoint stacks refer to frames outside the {len(frames)} stored")
        self.frames[: len(frames)] = frames
        self.high_water = len(frames)
        counts = np.bincount(np.concatenate(used), minlength=self.capacity) if used else np.zeros(self.capacity)
        self.references[:] = counts
        free = np.flatnonzero(self.references[: self.high_water] == 0)[::-1]  # lowest slot reused first
        self._free[: len(free)] = free
        self._free_count = len(free)
        self._recent.clear()
        self._recent_order.clear()
        self._last = []
        for slots in stacks:
            if len(slots):
                for slot in dict.fromkeys(np.asarray(slots[-1]).tolist()):
                    self._remember(zlib.crc32(self.frames[slot]), slot)


class FrameStacks:
    """``capacity`` rows of ``(K, *frame_shape)`` stacks kept as slots into a :class:`FrameStore`.

    Indexed like the array it replaces: ``stacks[i] = stack`` stores a row (releasing what the row held),
    ``stacks[rows]`` returns the stacks (a copy, rebuilt from the frames), ``shape`` is the array's shape.
    """

    def __init__(self, capacity: int, stack_shape: tuple[int, ...], dtype: str, store: FrameStore) -> None:
        if len(stack_shape) < 2 or tuple(stack_shape[1:]) != store.frame_shape:
            raise ValueError(f"stacks of shape {stack_shape} do not hold frames of shape {store.frame_shape}")
        self.store = store
        self.stack_shape = tuple(stack_shape)
        self.dtype = np.dtype(dtype)
        self.slots = np.zeros((capacity, stack_shape[0]), dtype=np.int32)
        self.occupied = np.zeros(capacity, dtype=bool)

    @property
    def shape(self) -> tuple[int, ...]:
        return (len(self.slots), *self.stack_shape)

    def __len__(self) -> int:
        return len(self.slots)

    def __getitem__(self, rows: int | slice | np.ndarray) -> np.ndarray:
        return self.store.frames[self.slots[rows]]

    def __setitem__(self, rows: int | slice | np.ndarray, stacks: np.ndarray) -> None:
        if isinstance(rows, (int, np.integer)):
            self._set_row(int(rows), stacks)
            return
        indices = np.arange(len(self.slots))[rows]
        stacks = np.broadcast_to(np.asarray(stacks, dtype=self.dtype), (len(indices), *self.stack_shape))
        for row, stack in zip(indices.tolist(), stacks, strict=True):
            self._set_row(row, stack)

    def _set_row(self, row: int, stack: np.ndarray) -> None:
        if not (isinstance(stack, np.ndarray) and stack.shape == self.stack_shape and stack.dtype == self.dtype):
            # Broadcast and cast as an array assignment would.
            stack = np.broadcast_to(np.asarray(stack, dtype=self.dtype), self.stack_shape)
        stack = np.ascontiguousarray(stack)  # frames as contiguous bytes for the checksum
        self.release(row)
        self.slots[row] = self.store.put(stack)
        self.occupied[row] = True

    def release(self, row: int) -> None:
        """Empty a row (its frames lose one reference each)."""
        if self.occupied[row]:
            self.store.release(self.slots[row])
            self.occupied[row] = False

    def release_all(self) -> None:
        """Empty every row."""
        for row in np.flatnonzero(self.occupied).tolist():
            self.release(row)
