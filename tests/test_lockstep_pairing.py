"""LockstepPairing: an action is judged with the record it answers, whichever of the two arrives first."""

from __future__ import annotations

import numpy as np

from fear_ros.core.lockstep_pairing import LockstepPairing


def obs(value: float) -> np.ndarray:
    return np.full(4, value, dtype=np.float32)


def test_an_action_after_its_record_is_paired_at_once():
    pairing = LockstepPairing()
    assert pairing.add_record(obs(1), ends_episode=False) is None
    observation, action = pairing.add_action(0)
    assert action == 0 and np.array_equal(observation, obs(1))
    assert pairing.add_action(1) is None  # no record is unanswered: the next one waits for its record


def test_an_action_before_its_record_waits_for_it_not_for_the_previous_state():
    pairing = LockstepPairing()
    pairing.add_record(obs(1), ends_episode=False)
    pairing.add_action(0)
    assert pairing.add_action(1) is None  # came before record 2
    observation, action = pairing.add_record(obs(2), ends_episode=False)
    assert action == 1 and np.array_equal(observation, obs(2))


def test_a_record_that_ends_an_episode_awaits_no_action_the_reset_record_does():
    pairing = LockstepPairing()
    pairing.add_record(obs(1), ends_episode=False)
    pairing.add_action(0)
    assert pairing.add_record(obs(2), ends_episode=True) is None
    assert pairing.add_action(1) is None  # before the reset record: not judged in the terminal state
    observation, action = pairing.add_record(obs(3), ends_episode=False)
    assert action == 1 and np.array_equal(observation, obs(3))


def test_of_two_early_actions_the_newer_is_kept_and_the_older_counted():
    pairing = LockstepPairing()
    pairing.add_action(0)
    pairing.add_action(1)
    assert pairing.dropped_actions == 1
    _, action = pairing.add_record(obs(1), ends_episode=False)
    assert action == 1
