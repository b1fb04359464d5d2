"""Frame stacks stored once: every stack reads back byte for byte, and each frame is kept only once.

The streams come from gymnasium's own ``FrameStackObservation`` (as ``fear_ros.envs.atari`` builds it)
over a tiny env of random frames, so the reset padding is the wrapper's, not a copy of it.
"""

import io

import gymnasium as gym
import numpy as np
import pytest
import torch
from gymnasium.wrappers import FrameStackObservation

from fear_ros.core.buffers import FearBuffers, ReplayBuffer, StateBuffer, stored_states
from fear_ros.core.frame_store import FrameStacks, FrameStore, FrameStoreFull
from fear_ros.records import Transition

FRAME = (6, 7)
STACK = (4, *FRAME)
CPU = torch.device("cpu")
BATCH_FIELDS = ("observations", "actions", "rewards", "next_observations", "terminated", "truncated", "catastrophes")


class RandomFrames(gym.Env):
    """Random uint8 frames; an episode lasts ``length`` steps; ``info["lives"]`` drops every ``life`` steps."""

    def __init__(self, length: int, life: int = 0) -> None:
        self.observation_space = gym.spaces.Box(0, 255, FRAME, np.uint8)
        self.action_space = gym.spaces.Discrete(3)
        self.length, self.life = length, life

    def _frame(self) -> np.ndarray:
        return self.np_random.integers(0, 256, FRAME, dtype=np.uint8)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.t = 0
        return self._frame(), {}

    def step(self, action):
        self.t += 1
        life_lost = self.life > 0 and self.t % self.life == 0
        return self._frame(), float(self.t), self.t == self.length, False, {"life_lost": life_lost}


def transitions(count: int, length: int = 9, streams: int = 1, seed: int = 0) -> list[Transition]:
    """``count`` transitions of ``streams`` stacked envs stepped in turn (a vector env's order)."""
    envs = [FrameStackObservation(RandomFrames(length, life=4), 4) for _ in range(streams)]
    observations = [env.reset(seed=seed + i)[0] for i, env in enumerate(envs)]
    result: list[Transition] = []
    while len(result) < count:
        for i, env in enumerate(envs):
            following, reward, terminated, truncated, info = env.step(len(result) % 3)
            result.append(
                Transition(
                    observations[i], len(result) % 3, reward, following, terminated, truncated, info["life_lost"]
                )
            )
            observations[i] = env.reset()[0] if terminated else following
    return result[:count]


def distinct_frames(stacks: np.ndarray) -> int:
    return len({frame.tobytes() for stack in stacks for frame in stack})


def same_batches(a: ReplayBuffer, b: ReplayBuffer, draws: int = 4) -> None:
    for _ in range(draws):
        x, y = a.sample(16, CPU), b.sample(16, CPU)
        for name in BATCH_FIELDS:
            assert torch.equal(getattr(x, name), getattr(y, name)), name


def filled_pair(capacity: int, items: list[Transition]) -> tuple[ReplayBuffer, ReplayBuffer]:
    """A frame-sharing replay and a stacked one (today's layout) fed the same transitions."""
    shared, stacked = (
        ReplayBuffer(capacity, STACK, "uint8", 5),
        ReplayBuffer(capacity, STACK, "uint8", 5, share_frames=False),
    )
    for transition in items:
        shared.add(transition)
        stacked.add(transition)
    return shared, stacked


def test_a_reset_stack_costs_one_frame_and_released_frames_are_reused():
    store = FrameStore(8, FRAME, "uint8")
    frame = np.full(FRAME, 7, np.uint8)
    slots = store.put(np.stack([frame] * 4))
    assert store.in_use() == 1 and slots.tolist() == [0, 0, 0, 0]
    assert np.array_equal(store.frames[slots], np.stack([frame] * 4))
    store.release(slots)
    assert store.in_use() == 0 and store.available() == 8
    other = np.full(FRAME, 9, np.uint8)
    slots = store.put(np.stack([other, frame, other, frame]))
    # slot 0 was freed: it is reused, and the old frame is stored anew, never matched from memory
    assert sorted(set(slots.tolist())) == [0, 1] and store.high_water == 2
    assert np.array_equal(store.frames[slots], np.stack([other, frame, other, frame]))


def test_a_full_store_refuses_a_frame():
    store = FrameStore(2, FRAME, "uint8")
    with pytest.raises(FrameStoreFull):
        store.put(np.arange(3 * 42, dtype=np.uint8).reshape(3, *FRAME))


def test_stacks_that_do_not_hold_frames_of_the_store_are_refused():
    with pytest.raises(ValueError, match="frames of shape"):
        FrameStacks(4, (4, 5, 5), "uint8", FrameStore(4, FRAME, "uint8"))
    with pytest.raises(ValueError, match="not stacks of frames"):
        ReplayBuffer(4, (4,), "float32", 0, share_frames=True)


def test_vector_observations_keep_their_arrays():
    assert isinstance(ReplayBuffer(4, (4,), "float32", 0).observations, np.ndarray)
    assert isinstance(FearBuffers(5, 4, 4, (30,), "float32", "fifo", 0).safe.states, np.ndarray)
    assert isinstance(ReplayBuffer(4, STACK, "uint8", 0).observations, FrameStacks)


@pytest.mark.parametrize(
    ("capacity", "count", "streams"),
    [(200, 150, 1), (64, 500, 1), (64, 500, 3)],
    ids=["filling", "wrapped", "three-interleaved-streams"],
)
def test_frame_replay_samples_what_the_stacked_replay_samples_and_keeps_each_frame_once(capacity, count, streams):
    items = transitions(count, streams=streams)
    shared, stacked = filled_pair(capacity, items)
    assert len(shared) == len(stacked) == min(count, capacity)
    same_batches(shared, stacked)
    rows = np.arange(len(shared))
    assert np.array_equal(shared.observations[rows], stacked.observations[rows])
    assert np.array_equal(shared.next_observations[rows], stacked.next_observations[rows])
    live = np.concatenate([stacked.observations[rows], stacked.next_observations[rows]])
    assert shared.frame_store.in_use() == distinct_frames(live)
    # about one frame per transition: the live ones plus each episode's reset frame (9 steps an episode)
    assert distinct_frames(live) <= len(shared) * (1 + 1 / 9) + 2 * 4 * streams


def test_stacks_that_share_nothing_are_stored_whole_and_the_oldest_make_room():
    rng = np.random.default_rng(1)
    items = [
        Transition(
            rng.integers(0, 256, STACK, np.uint8),
            1,
            float(i),
            rng.integers(0, 256, STACK, np.uint8),
            False,
            False,
            False,
        )
        for i in range(60)
    ]
    replay = ReplayBuffer(16, STACK, "uint8", 0)  # room for 4 distinct frames a transition, these need 8
    for transition in items:
        replay.add(transition)
    assert 8 <= len(replay) < 16
    batch = replay.sample(64, CPU)
    kept = {int(r) for r in batch.rewards}
    assert min(kept) >= 60 - len(replay)  # only the newest transitions remain
    for row in range(16):
        i = int(replay.rewards[row])
        if i >= 60 - len(replay):
            assert np.array_equal(replay.observations[row], items[i].observation)
            assert np.array_equal(replay.next_observations[row], items[i].next_observation)
    for s, r, s_next in zip(batch.observations, batch.rewards, batch.next_observations, strict=True):
        assert np.array_equal(s.numpy(), items[int(r)].observation)
        assert np.array_equal(s_next.numpy(), items[int(r)].next_observation)


def test_a_restarted_stream_shares_again_after_its_first_stack():
    before, after = transitions(20, seed=0), transitions(20, seed=7)  # a new env: nothing in common
    shared, stacked = filled_pair(100, before + after)
    same_batches(shared, stacked)
    live = np.concatenate([stacked.observations[:40], stacked.next_observations[:40]])
    assert shared.frame_store.in_use() == distinct_frames(live)


def round_trip(state: dict) -> dict:
    stream = io.BytesIO()
    torch.save(state, stream)
    return torch.load(io.BytesIO(stream.getvalue()), weights_only=True)


def test_frame_replay_checkpoint_is_compact_and_continues_exactly():
    items = transitions(400)
    original, _ = filled_pair(64, items[:300])
    state = original.state_dict()
    assert len(state["frames"]) == original.frame_store.high_water < 64 * 1.2
    assert original.filled_bytes() == sum(v.nbytes for v in state.values() if isinstance(v, torch.Tensor))
    copy = ReplayBuffer(64, STACK, "uint8", 99)
    copy.load_state_dict(round_trip(state))
    same_batches(original, copy)
    for transition in items[300:]:
        original.add(transition)
        copy.add(transition)
    same_batches(original, copy)
    assert copy.frame_store.in_use() == original.frame_store.in_use()


def test_frame_replay_checkpoint_loads_into_another_capacity_oldest_first():
    original, _ = filled_pair(32, transitions(50))
    bigger = ReplayBuffer(48, STACK, "uint8", 0)
    bigger.load_state_dict(original.state_dict())
    assert len(bigger) == 32 and bigger.position == 32
    rows = (original.position + np.arange(32)) % 32
    assert np.array_equal(bigger.observations[:32], original.observations[rows])
    assert np.array_equal(bigger.rewards[:32], original.rewards[rows])
    with pytest.raises(ValueError, match="capacity"):
        ReplayBuffer(16, STACK, "uint8", 0).load_state_dict(original.state_dict())
    with pytest.raises(ValueError, match="whole observations"):
        ReplayBuffer(32, STACK, "uint8", 0, share_frames=False).load_state_dict(original.state_dict())


def test_a_stacked_checkpoint_loads_into_a_frame_replay():
    shared, stacked = filled_pair(64, transitions(100))
    loaded = ReplayBuffer(64, STACK, "uint8", 0)
    loaded.load_state_dict(stacked.state_dict())
    same_batches(loaded, stacked)
    assert loaded.frame_store.in_use() == shared.frame_store.in_use()


@pytest.mark.parametrize("policy", ["fifo", "reservoir"])
def test_state_buffer_of_frames_keeps_and_samples_what_the_stacked_one_does(policy):
    states = [t.observation for t in transitions(300)]
    shared = StateBuffer(50, STACK, "uint8", policy, seed=3)
    stacked = StateBuffer(50, STACK, "uint8", policy, seed=3, share_frames=False)
    for state in states:
        shared.add(state)
        stacked.add(state)
    assert np.array_equal(shared.contents(), stacked.contents())
    assert np.array_equal(shared.sample(20, np.random.default_rng(4)), stacked.sample(20, np.random.default_rng(4)))
    assert shared.states.store.in_use() == distinct_frames(stacked.contents())
    if policy == "fifo":  # the newest 50 consecutive states: about one frame each
        assert shared.states.store.in_use() <= 50 * (1 + 1 / 9) + 4
    copy = StateBuffer(50, STACK, "uint8", policy, seed=0)
    copy.load_state_dict(round_trip(shared.state_dict()))
    assert np.array_equal(copy.contents(), stacked.contents())
    assert copy.states.store.in_use() == shared.states.store.in_use()


@pytest.mark.parametrize("policy", ["fifo", "reservoir"])
def test_a_state_buffer_of_frames_saves_each_frame_once_and_continues_exactly(policy):
    states = [t.observation for t in transitions(300)]
    original = StateBuffer(50, STACK, "uint8", policy, seed=3)
    for state in states[:200]:
        original.add(state)
    saved = round_trip(original.state_dict())
    # fear.pt holds the frames once (a FIFO window of consecutive states: about one frame a state), not stacks.
    assert "states" not in saved and len(saved["frames"]) == original.states.store.high_water
    if policy == "fifo":
        assert len(saved["frames"]) <= 50 * (1 + 1 / 9) + 8
    assert np.array_equal(stored_states(saved), original.contents())
    copy = StateBuffer(50, STACK, "uint8", policy, seed=0)
    copy.load_state_dict(saved)
    for state in states[200:]:
        original.add(state)
        copy.add(state)
    assert np.array_equal(copy.contents(), original.contents())
    assert copy.states.store.in_use() == original.states.store.in_use()
    assert np.array_equal(copy.sample(20, np.random.default_rng(4)), original.sample(20, np.random.default_rng(4)))


def test_a_compact_state_buffer_loads_into_another_capacity_or_layout_and_stacks_load_compactly():
    states = [t.observation for t in transitions(120)]
    shared = StateBuffer(40, STACK, "uint8", "fifo", seed=0)
    stacked = StateBuffer(40, STACK, "uint8", "fifo", seed=0, share_frames=False)
    for state in states:
        shared.add(state)
        stacked.add(state)
    smaller = StateBuffer(10, STACK, "uint8", "fifo", seed=0)
    smaller.load_state_dict(round_trip(shared.state_dict()))
    assert np.array_equal(smaller.contents(), shared.contents()[-10:])  # the last rows, as stacked files load
    as_arrays = StateBuffer(40, STACK, "uint8", "fifo", seed=0, share_frames=False)
    as_arrays.load_state_dict(round_trip(shared.state_dict()))
    assert np.array_equal(as_arrays.contents(), stacked.contents())
    from_stacks = StateBuffer(40, STACK, "uint8", "fifo", seed=0)  # a fear.pt written before the compact form
    from_stacks.load_state_dict(round_trip(stacked.state_dict()))
    assert np.array_equal(from_stacks.contents(), shared.contents())
    assert from_stacks.states.store.in_use() == shared.states.store.in_use()
    with pytest.raises(ValueError, match="frames of shape"):
        StateBuffer(40, (4, 8, 8), "uint8", "fifo", seed=0).load_state_dict(round_trip(shared.state_dict()))


def test_fear_buffers_label_frame_stacks_as_they_label_arrays():
    shared = FearBuffers(3, 40, 40, STACK, "uint8", "fifo", seed=0, holdout_fraction=0.1, holdout_capacity=10)
    stacked = FearBuffers(
        3, 40, 40, STACK, "uint8", "fifo", seed=0, holdout_fraction=0.1, holdout_capacity=10, share_frames=False
    )
    for transition in transitions(200):
        for buffers in (shared, stacked):
            buffers.record(
                transition.next_observation, transition.catastrophe, transition.terminated, transition.truncated
            )
    assert shared.counts == stacked.counts and shared.counts.catastrophes > 10
    for name in ("danger", "safe", "danger_holdout", "safe_holdout"):
        assert np.array_equal(getattr(shared, name).contents(), getattr(stacked, name).contents()), name
    # a danger window of k_r = 3 consecutive states costs its 3 newest frames plus the 3 older ones
    assert shared.danger.states.store.in_use() <= 40 // 3 * 6 + 6
