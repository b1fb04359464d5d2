"""Hand-worked cases of the danger/safe labelling (k_r = 5) and the bounded buffers."""

import numpy as np
import pytest
import torch

from fear_ros.core.buffers import FearBuffers, ReplayBuffer, StateBuffer
from fear_ros.records import Transition


def make_buffers(fear_radius: int = 5) -> FearBuffers:
    return FearBuffers(fear_radius, 1000, 1000, (1,), "float32", "fifo", seed=0)


def run_segment(buffers: FearBuffers, length: int, ending: str, first: int = 0, reset: bool = True) -> None:
    """Feed states first..first+length-1, then the record that ends the segment at env step ``length``."""
    if reset:
        buffers.record(np.array([first], np.float32), False, False, False)
    for value in range(first + 1, first + length):
        buffers.record(np.array([value], np.float32), False, False, False)
    final = np.array([first + length], np.float32)
    buffers.record(
        final, ending in ("catastrophe", "life_lost"), ending in ("catastrophe", "goal"), ending == "truncated"
    )


def step_through(buffers: FearBuffers, states: range) -> None:
    """Records of these states, none ending the segment."""
    for value in states:
        buffers.record(np.array([value], np.float32), False, False, False)


def values(buffer: StateBuffer) -> list[int]:
    return sorted(int(v) for v in buffer.contents()[:, 0])


@pytest.mark.parametrize(
    ("catastrophe_step", "danger", "safe"),
    [
        (3, [0, 1, 2], []),  # shorter than k_r: the whole segment is dangerous
        (5, [0, 1, 2, 3, 4], []),  # exactly k_r states
        (12, [7, 8, 9, 10, 11], [0, 1, 2, 3, 4, 5, 6]),
    ],
)
def test_catastrophe_window(catastrophe_step, danger, safe):
    buffers = make_buffers()
    run_segment(buffers, catastrophe_step, "catastrophe")
    assert values(buffers.danger) == danger
    assert values(buffers.safe) == safe
    # the catastrophe state itself (value == step) is in neither buffer
    assert buffers.counts.danger + buffers.counts.safe == catastrophe_step


def test_truncation_tail_is_unlabelled():
    buffers = make_buffers()
    run_segment(buffers, 12, "truncated")
    assert values(buffers.danger) == []
    assert values(buffers.safe) == [0, 1, 2, 3, 4, 5, 6]
    assert buffers.counts.unlabelled == 5


def test_goal_termination_tail_is_safe():
    buffers = make_buffers()
    run_segment(buffers, 12, "goal")
    assert values(buffers.safe) == list(range(12))
    assert len(buffers.danger) == 0


def test_safe_states_move_before_the_catastrophe():
    """A state is safe as soon as k_r newer states exist, so it is in D_S before any catastrophe."""
    buffers = make_buffers()
    for value in range(8):
        buffers.record(np.array([value], np.float32), False, False, False)
    assert values(buffers.safe) == [0, 1, 2]


def test_life_loss_starts_a_new_segment_and_no_state_is_lost_or_doubled():
    buffers = make_buffers()
    run_segment(buffers, 8, "life_lost")  # states 0..7, life lost on reaching state 8
    # the post-life-loss state 8 starts segment two; it ends in the final death at step 15
    for value in range(9, 15):
        buffers.record(np.array([value], np.float32), False, False, False)
    buffers.record(np.array([15], np.float32), True, True, False)
    assert values(buffers.danger) == [3, 4, 5, 6, 7, 10, 11, 12, 13, 14]
    assert values(buffers.safe) == [0, 1, 2, 8, 9]
    assert sorted(values(buffers.danger) + values(buffers.safe)) == list(range(15))
    assert buffers.counts.catastrophes == 2


def test_sources_keep_separate_segments():
    buffers = make_buffers(fear_radius=2)
    for value in range(4):
        buffers.record(np.array([value], np.float32), False, False, False, source="robot1")
        buffers.record(np.array([100 + value], np.float32), False, False, False, source="robot2")
    buffers.record(np.array([999], np.float32), True, True, False, source="robot2")
    assert values(buffers.danger) == [102, 103]
    assert values(buffers.safe) == [0, 1, 100, 101]


def test_interrupt_drops_the_open_window():
    buffers = make_buffers()
    step_through(buffers, range(7))
    buffers.interrupt()
    buffers.record(np.array([50], np.float32), True, True, False)
    assert values(buffers.danger) == []
    assert values(buffers.safe) == [0, 1]
    assert buffers.counts.unlabelled == 5


def test_a_replacement_withholds_the_states_before_it_from_d_s_but_not_from_d_d():
    """withhold_safe(): the open window's states may not become safe; the next state labels as usual."""
    buffers = make_buffers()
    step_through(buffers, range(4))
    buffers.withhold_safe()  # the command executed at state 4 was a shield's replacement
    step_through(buffers, range(4, 14))
    assert values(buffers.safe) == [4, 5, 6, 7, 8], "0-3 left the window withheld, 4 on is the policy's again"
    assert buffers.counts.withheld == 4 and buffers.counts.safe == 5

    buffers.withhold_safe()  # at state 14; a crash follows within k_r: the withheld states are dangerous all the same
    buffers.record(np.array([14], np.float32), False, False, False)
    buffers.record(np.array([15], np.float32), True, True, False)
    assert values(buffers.danger) == [10, 11, 12, 13, 14]
    assert values(buffers.safe) == [4, 5, 6, 7, 8] and buffers.counts.withheld == 5  # 9 left the window withheld


def test_a_goal_ending_keeps_the_withheld_states_out_of_d_s():
    buffers = make_buffers()
    step_through(buffers, range(3))
    buffers.withhold_safe()
    buffers.record(np.array([3], np.float32), False, False, False)
    buffers.record(np.array([4], np.float32), False, True, False)  # reached the goal: the window is safe...
    assert values(buffers.safe) == [3]  # ...except what a shield's help decided
    assert buffers.counts.withheld == 3 and len(buffers.danger) == 0
    # The next segment starts clean.
    run_segment(buffers, 8, "goal", first=10)
    assert values(buffers.safe) == [3, *range(10, 18)]


def test_fifo_and_reservoir_are_bounded():
    fifo = StateBuffer(3, (1,), "float32", "fifo", seed=0)
    for value in range(10):
        fifo.add(np.array([value], np.float32))
    assert values(fifo) == [7, 8, 9]
    reservoir = StateBuffer(50, (1,), "float32", "reservoir", seed=0)
    for value in range(5000):
        reservoir.add(np.array([value], np.float32))
    kept = np.array(values(reservoir))
    assert len(kept) == 50
    # a uniform sample of 0..4999 has mean near 2500; FIFO would keep only the last 50 (mean ~4975)
    assert 1500 < kept.mean() < 3500


def test_state_buffer_round_trip_and_shrink():
    buffer = StateBuffer(10, (2,), "float32", "fifo", seed=0)
    for value in range(6):
        buffer.add(np.full(2, value, np.float32))
    smaller = StateBuffer(4, (2,), "float32", "fifo", seed=0)
    smaller.load_state_dict(buffer.state_dict())
    assert values(smaller) == [2, 3, 4, 5]
    with pytest.raises(ValueError, match="shape"):
        StateBuffer(4, (3,), "float32", "fifo", seed=0).load_state_dict(buffer.state_dict())


def test_replay_buffer_samples_stored_transitions():
    replay = ReplayBuffer(4, (2,), "float32", seed=0)
    for i in range(6):
        replay.add(
            Transition(np.full(2, i, np.float32), i % 2, float(i), np.full(2, i + 1, np.float32), i == 5, False, i == 5)
        )
    assert len(replay) == 4
    batch = replay.sample(64, torch.device("cpu"))
    assert set(batch.rewards.tolist()) <= {2.0, 3.0, 4.0, 5.0}
    assert torch.equal(batch.next_observations[:, 0], batch.observations[:, 0] + 1)
    assert torch.equal(batch.catastrophes, batch.rewards == 5.0)
    copy = ReplayBuffer(4, (2,), "float32", seed=1)
    copy.load_state_dict(replay.state_dict())
    assert torch.equal(copy.sample(8, torch.device("cpu")).rewards, replay.sample(8, torch.device("cpu")).rewards)


def test_vector_buffers_sample_the_rows_they_sampled_before_frame_sharing():
    """Pinned from the buffers of 166b003 (before frame stacks): same RNG use, same rows, for vectors."""
    cpu = torch.device("cpu")

    def filled(capacity: int, count: int) -> ReplayBuffer:
        replay = ReplayBuffer(capacity, (2,), "float32", seed=3)
        for i in range(count):
            replay.add(
                Transition(np.full(2, i, np.float32), i % 2, float(i), np.full(2, i + 1, np.float32), *[False] * 3)
            )
        return replay

    assert filled(5, 8).sample(8, cpu).rewards.tolist() == [4.0, 5.0, 5.0, 6.0, 5.0, 4.0, 4.0, 7.0]
    assert filled(16, 7).sample(8, cpu).observations[:, 0].tolist() == [5.0, 0.0, 1.0, 1.0, 1.0, 5.0, 6.0, 4.0]
    reservoir = StateBuffer(4, (1,), "float32", "reservoir", seed=2)
    for value in range(30):
        reservoir.add(np.array([value], np.float32))
    assert values(reservoir) == [6, 7, 17, 19]
    assert reservoir.sample(5, np.random.default_rng(1))[:, 0].tolist() == [19.0, 7.0, 17.0, 17.0, 6.0]
