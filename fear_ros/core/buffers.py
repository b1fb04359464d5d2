"""Replay buffer D, the danger and safe state buffers D_D / D_S, and the labelling that fills them.

Labelling rule (Algorithm 1, resolved in docs/algorithm.md). A *segment* is an episode, or one life in Atari.
When a catastrophe follows state s_t, the danger window is the ``fear_radius`` (k_r) states
s_{t-k_r+1} … s_t. The paper's pseudo-code says s_{t-k_r} … s_t (k_r + 1 states) while its text
says "the preceding k_r states"; we follow the text, so k_r counts exactly the dangerous states.
A state becomes safe as soon as it falls out of every possible future window (k_r newer states
exist in its segment), so at a catastrophe all earlier states are already in D_S. A segment shorter
than k_r sends all its states to D_D. At a truncation (time limit) the last k_r states are
unlabelled and dropped: nobody knows whether they were dangerous. A segment that terminates
without catastrophe (a goal) sends its tail to D_S: no catastrophe followed it.

Why this file is over 400 lines: the replay, the two state buffers, the labeller that fills them and
their checkpoint state are one storage layer, and each buffer holds either plain arrays (vector
observations, unchanged) or slots into :mod:`fear_ros.core.frame_store` (Atari stacks, each frame
once), side by side, so that sampling and checkpoints read the same for both.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Hashable
from dataclasses import dataclass

import numpy as np
import torch

from fear_ros.core.frame_store import FrameStacks, FrameStore
from fear_ros.core.spaces import is_image_observation
from fear_ros.records import Transition

#: The per-transition fields besides the two observations (what every replay layout stores the same way).
_TRANSITION_FIELDS = ("actions", "rewards", "terminated", "truncated", "catastrophes")


def shares_frames(observation_shape: tuple[int, ...], observation_dtype: str, share_frames: bool | None) -> bool:
    """Whether a buffer keeps each frame of its stacks once: ``share_frames``, or by default for image stacks."""
    if share_frames is None:
        return is_image_observation(observation_shape, observation_dtype)
    if share_frames and len(observation_shape) < 2:
        raise ValueError(f"observations of shape {observation_shape} are not stacks of frames")
    return share_frames


@dataclass
class TransitionBatch:
    """A minibatch of transitions: tensors on the learner's device, or numpy arrays (``sample_arrays``)."""

    observations: torch.Tensor | np.ndarray
    actions: torch.Tensor | np.ndarray
    rewards: torch.Tensor | np.ndarray
    next_observations: torch.Tensor | np.ndarray
    terminated: torch.Tensor | np.ndarray
    truncated: torch.Tensor | np.ndarray
    catastrophes: torch.Tensor | np.ndarray


class ReplayBuffer:
    """Circular buffer of transitions (s, a, r, s', terminated, truncated, catastrophe).

    Arrays are allocated lazily by the OS (``np.zeros``), so a large Atari capacity costs memory
    only as it fills. Image stacks (``share_frames``; by default uint8 ``(K, H, W)``) keep each frame
    once (:mod:`fear_ros.core.frame_store`): about one frame per transition instead of 2K, and the
    same sampled batches. Their frame store has room for K distinct frames per transition (each s' a
    stack sharing nothing with its s, each s the previous s'); a stream that shares even less drops
    its oldest transitions early instead of outgrowing it.
    """

    def __init__(
        self,
        capacity: int,
        observation_shape: tuple[int, ...],
        observation_dtype: str,
        seed: int,
        share_frames: bool | None = None,
    ) -> None:
        self.capacity = capacity
        self.frame_store: FrameStore | None = None
        self.observations: np.ndarray | FrameStacks
        self.next_observations: np.ndarray | FrameStacks
        if shares_frames(observation_shape, observation_dtype, share_frames):
            stack = observation_shape[0]
            # K per row for its s' (its s is the row before's s'), K for the oldest row's s, and K for a
            # stack written before the one it replaces is freed.
            store = FrameStore(capacity * stack + 2 * stack, tuple(observation_shape[1:]), observation_dtype)
            self.frame_store = store
            self.observations = FrameStacks(capacity, observation_shape, observation_dtype, store)
            self.next_observations = FrameStacks(capacity, observation_shape, observation_dtype, store)
        else:
            self.observations = np.zeros((capacity, *observation_shape), dtype=observation_dtype)
            self.next_observations = np.zeros((capacity, *observation_shape), dtype=observation_dtype)
        self.actions = np.zeros(capacity, dtype=np.int64)
        self.rewards = np.zeros(capacity, dtype=np.float32)
        self.terminated = np.zeros(capacity, dtype=bool)
        self.truncated = np.zeros(capacity, dtype=bool)
        self.catastrophes = np.zeros(capacity, dtype=bool)
        self.position = 0
        self.size = 0
        self.rng = np.random.default_rng(seed)

    def __len__(self) -> int:
        return self.size

    def add(self, transition: Transition) -> None:
        """Store one transition, overwriting the oldest when full."""
        if self.frame_store is not None:
            self._make_room(2 * self.observations.stack_shape[0])
        i = self.position
        self.observations[i] = transition.observation
        self.next_observations[i] = transition.next_observation
        self.actions[i] = transition.action
        self.rewards[i] = transition.reward
        self.terminated[i] = transition.terminated
        self.truncated[i] = transition.truncated
        self.catastrophes[i] = transition.catastrophe
        self.position = (i + 1) % self.capacity
        self.size = min(self.size + 1, self.capacity)

    def _make_room(self, frames: int) -> None:
        """Drop the oldest transitions until ``frames`` new frames fit (only a stream that shares few frames)."""
        while self.frame_store.available() < frames and self.size > 0:
            oldest = (self.position - self.size) % self.capacity
            self.observations.release(oldest)
            self.next_observations.release(oldest)
            self.size -= 1

    def _live_rows(self) -> np.ndarray:
        """The rows that hold transitions, oldest first."""
        return (self.position - self.size + np.arange(self.size)) % self.capacity

    def sample(self, batch_size: int, device: torch.device) -> TransitionBatch:
        """Uniform minibatch with replacement, as tensors on ``device``."""
        arrays = self.sample_arrays(batch_size)
        on_cpu = device.type == "cpu"

        def tensor(values: np.ndarray) -> torch.Tensor:
            values = torch.from_numpy(values)
            return values if on_cpu else values.to(device)

        return TransitionBatch(
            observations=tensor(arrays.observations),
            actions=tensor(arrays.actions),
            rewards=tensor(arrays.rewards),
            next_observations=tensor(arrays.next_observations),
            terminated=tensor(arrays.terminated),
            truncated=tensor(arrays.truncated),
            catastrophes=tensor(arrays.catastrophes),
        )

    def sample_arrays(self, batch_size: int) -> TransitionBatch:
        """:meth:`sample`'s minibatch (the same draws) as numpy arrays, for the numpy MLP update."""
        if self.size == 0:
            raise ValueError("cannot sample from an empty replay buffer")
        idx = self.rng.integers(0, self.size, size=batch_size)
        if self.frame_store is not None and self.size < self.capacity:
            # The rows end at ``position``: they start at row 0 until the buffer first fills (this
            # changes nothing then), later only after old transitions made room for frames.
            idx = (self.position - self.size + idx) % self.capacity
        return TransitionBatch(
            observations=self.observations[idx],
            actions=self.actions[idx],
            rewards=self.rewards[idx],
            next_observations=self.next_observations[idx],
            terminated=self.terminated[idx],
            truncated=self.truncated[idx],
            catastrophes=self.catastrophes[idx],
        )

    def filled_bytes(self) -> int:
        """Bytes the stored transitions occupy (what a checkpoint of this buffer would write)."""
        if self.frame_store is None:
            per_item = self.observations[0].nbytes * 2 + 11
            return per_item * self.size
        frame_bytes = self.frame_store.frames[0].nbytes * self.frame_store.high_water
        per_item = self.observations.slots[0].nbytes * 2 + sum(
            getattr(self, name).itemsize for name in _TRANSITION_FIELDS
        )
        return frame_bytes + per_item * self.size

    def state_dict(self) -> dict:
        """The filled part as tensors (loadable with ``torch.load(weights_only=True)``).

        Frame stacks are saved compactly: the frame store's frames (sharing memory with the buffer, as
        ``nn.Module.state_dict`` shares parameters: save before the next :meth:`add`) and each
        transition's frame slots, oldest transition first.
        """
        if self.frame_store is not None:
            return self._frame_state_dict()
        n = self.size
        arrays = ("observations", "next_observations", *_TRANSITION_FIELDS)
        state = {name: torch.from_numpy(getattr(self, name)[:n].copy()) for name in arrays}
        state.update(position=self.position, size=n, rng=self.rng.bit_generator.state)
        return state

    def _frame_state_dict(self) -> dict:
        rows = self._live_rows()
        state = {name: torch.from_numpy(getattr(self, name)[rows]) for name in _TRANSITION_FIELDS}
        state.update(
            frames=torch.from_numpy(self.frame_store.frames[: self.frame_store.high_water]),
            observation_frames=torch.from_numpy(self.observations.slots[rows]),
            next_observation_frames=torch.from_numpy(self.next_observations.slots[rows]),
            capacity=self.capacity,
            position=self.position,
            size=self.size,
            rng=self.rng.bit_generator.state,
        )
        return state

    def load_state_dict(self, state: dict) -> None:
        """Restore :meth:`state_dict` output; a frame-stack buffer also loads the stacked form (older checkpoints)."""
        n = int(state["size"])
        if n > self.capacity:
            raise ValueError(f"checkpoint replay holds {n} transitions, capacity is {self.capacity}")
        if "frames" in state:
            self._load_frames(state, n)
        else:
            self._load_stacked(state, n)
        self.rng.bit_generator.state = state["rng"]

    def _load_stacked(self, state: dict, n: int) -> None:
        for name in ("observations", "next_observations", *_TRANSITION_FIELDS):
            target = getattr(self, name)
            values = state[name].numpy()
            if values.shape[1:] != target.shape[1:]:
                raise ValueError(
                    f"checkpoint replay field '{name}' has shape {values.shape[1:]}, expected {target.shape[1:]}"
                )
            if isinstance(target, FrameStacks):
                continue
            target[:n] = values
        if self.frame_store is not None:
            # Row by row, s then s', so that each stack shares the frames of the one before.
            observations, next_observations = state["observations"].numpy(), state["next_observations"].numpy()
            self.observations.release_all()
            self.next_observations.release_all()
            for row in range(n):
                self.observations[row] = observations[row]
                self.next_observations[row] = next_observations[row]
        self.position, self.size = int(state["position"]), n

    def _load_frames(self, state: dict, n: int) -> None:
        if self.frame_store is None:
            raise ValueError("checkpoint replay stores frame stacks; this replay stores whole observations")
        frames = state["frames"].numpy()
        stacks = [state[name].numpy() for name in ("observation_frames", "next_observation_frames")]
        if frames.shape[1:] != self.frame_store.frame_shape or stacks[0].shape[1:] != self.observations.slots.shape[1:]:
            raise ValueError(
                f"checkpoint replay holds stacks of {stacks[0].shape[1:]} frames of shape {frames.shape[1:]}, "
                f"expected {self.observations.stack_shape}"
            )
        same_rows = int(state["capacity"]) == self.capacity
        # The same capacity keeps every transition in its row, so sampling continues exactly; another
        # capacity puts them in rows 0..n-1.
        self.position = int(state["position"]) if same_rows else n % self.capacity
        self.size = n
        rows = self._live_rows()
        for name in _TRANSITION_FIELDS:
            getattr(self, name)[rows] = state[name].numpy()
        for table, slots in zip((self.observations, self.next_observations), stacks, strict=True):
            table.occupied[:] = False
            table.occupied[rows] = True
            table.slots[rows] = slots
        self.frame_store.restore(frames, stacks)


class StateBuffer:
    """Bounded set of states (D_D or D_S): FIFO overwrites the oldest, reservoir keeps a uniform sample.

    Image stacks (``share_frames``; by default uint8 ``(K, H, W)``) keep each frame once: a window of
    consecutive states costs about one frame per state (its store has room for K per state, the most
    a reservoir of unrelated states can need).
    """

    def __init__(
        self,
        capacity: int,
        state_shape: tuple[int, ...],
        state_dtype: str,
        policy: str,
        seed: int,
        share_frames: bool | None = None,
    ) -> None:
        if policy not in ("fifo", "reservoir"):
            raise ValueError(f"unknown buffer policy {policy!r}; use 'fifo' or 'reservoir'")
        self.capacity = capacity
        self.policy = policy
        self.states: np.ndarray | FrameStacks
        if shares_frames(state_shape, state_dtype, share_frames):
            store = FrameStore(capacity * state_shape[0], tuple(state_shape[1:]), state_dtype)
            self.states = FrameStacks(capacity, state_shape, state_dtype, store)
        else:
            self.states = np.zeros((capacity, *state_shape), dtype=state_dtype)
        self.size = 0
        self.seen = 0
        self.position = 0
        self.rng = np.random.default_rng(seed)

    def __len__(self) -> int:
        return self.size

    def add(self, state: np.ndarray) -> None:
        """Insert one state according to the buffer policy."""
        self.seen += 1
        if self.size < self.capacity:
            slot = self.size
            self.size += 1
        elif self.policy == "fifo":
            slot = self.position
        else:
            slot = int(self.rng.integers(0, self.seen))
            if slot >= self.capacity:
                return
        self.states[slot] = state
        if self.policy == "fifo":
            self.position = (slot + 1) % self.capacity

    def sample(self, count: int, rng: np.random.Generator) -> np.ndarray:
        """``count`` states drawn uniformly with replacement (a copy)."""
        if self.size == 0:
            raise ValueError("cannot sample from an empty state buffer")
        return self.states[rng.integers(0, self.size, size=count)]

    def contents(self) -> np.ndarray:
        """The stored states (a view; a copy for frame stacks, rebuilt from their frames)."""
        return self.states[: self.size]

    def state_dict(self) -> dict:
        """The stored states, counters and RNG. Arrays as ``states``; frame stacks compactly, as the frame store's
        ``frames`` (sharing memory with the buffer, as the replay's do: save before the next :meth:`add`) and each
        state's ``state_frames`` slots. Readers that want the stacks call :func:`stored_states`."""
        state: dict = {
            "size": self.size,
            "seen": self.seen,
            "position": self.position,
            "policy": self.policy,
            "rng": self.rng.bit_generator.state,
        }
        if isinstance(self.states, FrameStacks):
            store = self.states.store
            state["frames"] = torch.from_numpy(store.frames[: store.high_water])
            state["state_frames"] = torch.from_numpy(self.states.slots[: self.size].copy())
            state["capacity"] = self.capacity
        else:
            state["states"] = torch.from_numpy(self.states[: self.size].copy())
        return state

    def load_state_dict(self, state: dict) -> None:
        """Restore :meth:`state_dict` output, in either form (stacked fear.pt files of earlier versions too)."""
        compact = "frames" in state and isinstance(self.states, FrameStacks) and int(state["capacity"]) == self.capacity
        if compact:
            keep = self._load_frames(state["frames"].numpy(), state["state_frames"].numpy())
        else:
            keep = self._load_stacked(stored_states(state))
        self.size = keep
        self.seen = int(state["seen"])
        self.position = int(state["position"]) % self.capacity if keep == self.capacity else keep % self.capacity
        self.rng.bit_generator.state = state["rng"]

    def _load_stacked(self, states: np.ndarray) -> int:
        if states.shape[1:] != self.states.shape[1:]:
            raise ValueError(f"checkpoint states have shape {states.shape[1:]}, expected {self.states.shape[1:]}")
        # A smaller capacity keeps the newest states (never fails a restart over a config change).
        keep = min(len(states), self.capacity)
        if isinstance(self.states, FrameStacks):
            self.states.release_all()
        self.states[:keep] = states[len(states) - keep :]
        return keep

    def _load_frames(self, frames: np.ndarray, slots: np.ndarray) -> int:
        """The same capacity: every state back in its row, its frames into the store as they were."""
        assert isinstance(self.states, FrameStacks)
        stacks = self.states
        if frames.shape[1:] != stacks.stack_shape[1:] or slots.shape[1:] != stacks.slots.shape[1:]:
            raise ValueError(
                f"checkpoint states are stacks of {slots.shape[1:]} frames of shape {frames.shape[1:]}, "
                f"expected {stacks.stack_shape}"
            )
        if len(slots) > self.capacity:
            raise ValueError(f"checkpoint holds {len(slots)} states, capacity is {self.capacity}")
        stacks.occupied[:] = False
        stacks.occupied[: len(slots)] = True
        stacks.slots[: len(slots)] = slots
        stacks.store.restore(frames, [slots])
        return len(slots)


def stored_states(state: dict) -> np.ndarray:
    """The states of a :meth:`StateBuffer.state_dict` (a fear.pt buffer) as one array, whichever form it was saved in:
    ``states`` as they are, frame stacks rebuilt from their ``frames`` and ``state_frames``."""
    if "frames" in state:
        return state["frames"].numpy()[state["state_frames"].numpy()]
    return state["states"].numpy()


class SegmentLabeller:
    """Streams the states of one segment and decides which are dangerous, safe or unlabelled."""

    def __init__(self, fear_radius: int) -> None:
        self.fear_radius = fear_radius
        self.window: deque[np.ndarray] = deque()
        #: How many of the window's oldest states may still be labelled dangerous but never safe.
        self.withheld = 0

    def observe(self, state: np.ndarray) -> tuple[np.ndarray | None, bool]:
        """Add the newest state; return the state that just left every possible danger window, if any, and
        whether it may be labelled safe (False: withheld)."""
        self.window.append(state)
        if len(self.window) <= self.fear_radius:
            return None, False
        if self.withheld:
            self.withheld -= 1
            return self.window.popleft(), False
        return self.window.popleft(), True

    def withhold_safe(self) -> None:
        """No state now in the window may be labelled safe (a shield stepped in after each of them)."""
        self.withheld = len(self.window)

    def flush(self) -> tuple[list[np.ndarray], int]:
        """Empty the window: the states it held (the last k_r, oldest first) and how many of the oldest are withheld."""
        states, withheld = list(self.window), self.withheld
        self.window.clear()
        self.withheld = 0
        return states, withheld


@dataclass
class LabelCounts:
    """How many states went where (diagnostics and tests)."""

    danger: int = 0
    safe: int = 0
    unlabelled: int = 0
    catastrophes: int = 0
    interrupted_segments: int = 0
    #: States not labelled safe because a shield replaced a command within k_r steps after them.
    withheld: int = 0


class FearBuffers:
    """D_D and D_S with the k_r labelling, fed record by record; one segment per ``source`` key.

    A record is one observation the environment produced (the reset observation or the result of a
    step) with the flags that came with it. Keys let many robots share the buffers while their
    segments never mix. ``share_frames`` is :class:`StateBuffer`'s, for all four buffers.
    """

    def __init__(
        self,
        fear_radius: int,
        danger_capacity: int,
        safe_capacity: int,
        state_shape: tuple[int, ...],
        state_dtype: str,
        policy: str,
        seed: int,
        holdout_fraction: float = 0.0,
        holdout_capacity: int = 2_000,
        share_frames: bool | None = None,
    ) -> None:
        self.fear_radius = fear_radius
        layout = (state_shape, state_dtype)
        self.danger = StateBuffer(danger_capacity, *layout, policy, seed, share_frames)
        self.safe = StateBuffer(safe_capacity, *layout, policy, seed + 1, share_frames)
        # Held-out states measure the fear model's accuracy on data it never trained on.
        self.holdout_fraction = holdout_fraction
        self.danger_holdout = StateBuffer(holdout_capacity, *layout, "fifo", seed + 2, share_frames)
        self.safe_holdout = StateBuffer(holdout_capacity, *layout, "fifo", seed + 3, share_frames)
        self.holdout_rng = np.random.default_rng(seed + 4)
        self.labellers: dict[Hashable, SegmentLabeller] = {}
        self.counts = LabelCounts()

    def _labeller(self, source: Hashable) -> SegmentLabeller:
        if source not in self.labellers:
            self.labellers[source] = SegmentLabeller(self.fear_radius)
        return self.labellers[source]

    def _store(self, state: np.ndarray, dangerous: bool) -> None:
        held_out = self.holdout_fraction > 0 and self.holdout_rng.random() < self.holdout_fraction
        if dangerous:
            (self.danger_holdout if held_out else self.danger).add(state)
            self.counts.danger += 1
        else:
            (self.safe_holdout if held_out else self.safe).add(state)
            self.counts.safe += 1

    def record(
        self,
        state: np.ndarray,
        catastrophe: bool,
        terminated: bool,
        truncated: bool,
        source: Hashable = 0,
    ) -> list[np.ndarray]:
        """Process one record: close the segment if it ended, then add ``state`` if an agent acts from it.

        ``catastrophe`` means this record's state *is* a catastrophe (it followed the previous state).
        A catastrophe that does not end the episode (Atari life loss, a Freeway collision) closes the
        segment and ``state`` starts the next one. Returns the states this record labelled dangerous
        (the catastrophe's window, oldest first; usually none), for a durable danger log.
        """
        labeller = self._labeller(source)
        dangerous_states: list[np.ndarray] = []
        if catastrophe:
            self.counts.catastrophes += 1
            dangerous_states, _ = labeller.flush()  # a shield's help that failed does not make a state less dangerous
            for dangerous_state in dangerous_states:
                self._store(dangerous_state, dangerous=True)
        elif terminated:
            states, withheld = labeller.flush()
            self.counts.withheld += withheld
            for safe_state in states[withheld:]:
                self._store(safe_state, dangerous=False)
        elif truncated:
            self.counts.unlabelled += len(labeller.flush()[0])
        if not (terminated or truncated):
            leaving, safe = labeller.observe(np.array(state, copy=True))
            if safe:
                self._store(leaving, dangerous=False)
            elif leaving is not None:
                self.counts.withheld += 1
        return dangerous_states

    def withhold_safe(self, source: Hashable = 0) -> None:
        """A shield replaced the command executed at the state ``source`` records next: no state before it in
        the open window may be labelled safe.

        Their future was the shield's doing, not the policy's, so "no catastrophe within k_r" says nothing
        about how dangerous they are without it. Learnt as safe, they teach F(s, u) that what the shield let
        through near an obstacle is safe *because the shield acts next* (BENCHMARKS.md, learning shield). A
        catastrophe still labels them dangerous; the next state, at which the replacement ran, is labelled as
        usual: its future is the replacement's own outcome.
        """
        self._labeller(source).withhold_safe()

    def restore_danger(self, states: np.ndarray) -> None:
        """Put danger states recovered from a danger log back into D_D (after a crash)."""
        for state in states:
            self.danger.add(state)
        self.counts.danger += len(states)

    def interrupt(self, source: Hashable = 0) -> None:
        """A record went missing: the open window can no longer be labelled; drop it, start afresh."""
        self.counts.unlabelled += len(self._labeller(source).flush()[0])
        self.counts.interrupted_segments += 1

    def ready(self) -> bool:
        """Both buffers hold at least one state, so a balanced fear batch can be drawn."""
        return len(self.danger) > 0 and len(self.safe) > 0

    def state_dict(self) -> dict:
        return {
            "danger": self.danger.state_dict(),
            "safe": self.safe.state_dict(),
            "danger_holdout": self.danger_holdout.state_dict(),
            "safe_holdout": self.safe_holdout.state_dict(),
            "holdout_rng": self.holdout_rng.bit_generator.state,
            "counts": vars(self.counts).copy(),
        }

    def load_state_dict(self, state: dict) -> None:
        for name in ("danger", "safe", "danger_holdout", "safe_holdout"):
            getattr(self, name).load_state_dict(state[name])
        self.holdout_rng.bit_generator.state = state["holdout_rng"]
        self.counts = LabelCounts(**state["counts"])
