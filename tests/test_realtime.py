"""Real-time ticks: stale data never drives an action, catastrophes between ticks are never missed."""

import numpy as np

from fear_ros.core.buffers import FearBuffers
from fear_ros.core.realtime import RealtimeStepper, TickAction, UnheardStreak
from fear_ros.records import StepEvent


def state(value: float) -> np.ndarray:
    return np.array([value], np.float32)


def test_consecutive_fresh_ticks_make_transitions():
    stepper = RealtimeStepper(max_episode_ticks=100)
    first = stepper.tick(state(0), 0.0)
    assert first.action is TickAction.ACT and first.transition is None and first.record.event == StepEvent.RESET
    stepper.acted(state(0), 1)
    second = stepper.tick(state(1), 0.5)
    assert second.transition.action == 1 and second.transition.reward == 0.5
    assert np.array_equal(second.transition.next_observation, state(1)) and second.record.event == StepEvent.STEP


def test_ticks_before_the_first_reading_are_waiting_not_stale():
    stepper = RealtimeStepper(max_episode_ticks=100)
    assert stepper.tick(None, 0.0).action is TickAction.SAFE_STALE  # the sensors are not up yet
    assert stepper.tick(state(0), 0.0).action is TickAction.ACT
    stepper.tick(None, 0.0)  # a dropout once data has flowed is stale
    assert (stepper.counters.waiting_ticks, stepper.counters.stale_ticks) == (1, 1)


def test_stale_tick_sends_safe_command_and_breaks_the_chain():
    stepper = RealtimeStepper(max_episode_ticks=100)
    stepper.tick(state(0), 0.0)
    stepper.acted(state(0), 1)
    stale = stepper.tick(None, 0.0)
    assert stale.action is TickAction.SAFE_STALE and stale.transition is None
    assert stale.record.event == StepEvent.TRUNCATED  # the fear segment is closed unlabelled
    fresh = stepper.tick(state(5), 0.0)
    assert fresh.transition is None and fresh.record.event == StepEvent.RESET
    assert stepper.counters.stale_ticks == 1 and stepper.counters.broken_chains == 1


def test_catastrophe_between_ticks_is_latched_and_ends_the_episode():
    stepper = RealtimeStepper(max_episode_ticks=100)
    stepper.tick(state(0), 0.0)
    stepper.acted(state(0), 0)
    stepper.latch_catastrophe()  # the bumper fired between ticks, then went quiet
    outcome = stepper.tick(state(1), -1.0)
    assert outcome.action is TickAction.RESET
    assert outcome.transition.catastrophe and outcome.transition.terminated
    assert outcome.record.catastrophe and outcome.record.event == StepEvent.TERMINATED
    assert stepper.tick(state(2), 0.0).action is TickAction.SAFE_RESETTING
    stepper.latch_catastrophe()  # bumper messages while resetting are ignored
    stepper.reset_done()
    assert stepper.tick(state(3), 0.0).record.event == StepEvent.RESET


def test_catastrophe_latched_during_a_stale_tick_is_not_missed():
    stepper = RealtimeStepper(max_episode_ticks=100)
    stepper.tick(state(0), 0.0)
    stepper.acted(state(0), 0)
    stepper.latch_catastrophe()
    outcome = stepper.tick(None, 0.0)
    assert outcome.action is TickAction.RESET and outcome.transition is None
    assert outcome.record.catastrophe and np.array_equal(outcome.record.observation, state(0))
    assert stepper.counters.catastrophes == 1


def test_time_limit_truncates():
    stepper = RealtimeStepper(max_episode_ticks=3)
    for value in range(3):
        stepper.tick(state(value), 0.0)
        stepper.acted(state(value), 0)
    outcome = stepper.tick(state(3), 0.0)
    assert outcome.action is TickAction.RESET and outcome.transition.truncated and not outcome.transition.catastrophe
    assert outcome.record.event == StepEvent.TRUNCATED


def test_fear_segments_are_counted_in_ticks():
    """Records from the stepper, labelled by the same FearBuffers the fear node runs."""
    stepper = RealtimeStepper(max_episode_ticks=1000)
    buffers = FearBuffers(3, 100, 100, (1,), "float32", "fifo", seed=0)
    for value in range(8):
        outcome = stepper.tick(state(value), 0.0)
        stepper.acted(state(value), 0)
        record = outcome.record
        buffers.record(
            record.observation,
            record.catastrophe,
            record.event == StepEvent.TERMINATED,
            record.event == StepEvent.TRUNCATED,
        )
    stepper.latch_catastrophe()
    record = stepper.tick(state(8), 0.0).record
    buffers.record(record.observation, record.catastrophe, True, False)
    assert sorted(buffers.danger.contents()[:, 0].tolist()) == [5, 6, 7]
    assert sorted(buffers.safe.contents()[:, 0].tolist()) == [0, 1, 2, 3, 4]


def test_unheard_commands_warn_once_after_a_streak_not_for_the_shields_start_up():
    streak = UnheardStreak(warn_after=3)
    assert [streak.unheard() for _ in range(2)] == [False, False]  # a shield still activating
    streak.heard()
    assert [streak.unheard() for _ in range(4)] == [False, False, True, False]  # the third in a row warns
    streak.heard()
    assert not any(streak.unheard() for _ in range(5)), "warned once: later streaks are only counted"
