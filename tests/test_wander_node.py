"""The scripted wander controller: seeded, forward stretches and turns in both directions, at the configured speeds."""

from __future__ import annotations

import numpy as np
import pytest

from fear_ros.config.node_options import WanderNodeOptions
from fear_ros.robot_sim.wander import WanderPolicy


def commands(options: WanderNodeOptions, ticks: int) -> list[tuple[float, float]]:
    policy = WanderPolicy(options)
    return [policy.step() for _ in range(ticks)]


def test_the_same_seed_gives_the_same_commands_and_another_seed_others():
    assert commands(WanderNodeOptions(seed=3), 500) == commands(WanderNodeOptions(seed=3), 500)
    assert commands(WanderNodeOptions(seed=3), 500) != commands(WanderNodeOptions(seed=4), 500)


def test_it_drives_forward_and_turns_both_ways_ignoring_everything_else():
    options = WanderNodeOptions(seed=0, forward_speed=0.3, turn_speed=1.2, turn_forward_speed=0.05)
    issued = set(commands(options, 2000))
    assert issued == {(0.3, 0.0), (0.05, 1.2), (0.05, -1.2)}


def test_stretch_lengths_follow_their_means():
    options = WanderNodeOptions(seed=1, mean_forward_ticks=20.0, mean_turn_ticks=5.0)
    linear = np.array([c[0] for c in commands(options, 50_000)])
    forward = linear > 0
    # Alternating geometric stretches: the forward share is 20 / (20 + 5) = 0.8 in expectation.
    assert forward.mean() == pytest.approx(0.8, abs=0.03)
    starts = np.flatnonzero(np.diff(forward.astype(int)) == 1)
    assert np.diff(starts).mean() == pytest.approx(25.0, rel=0.1)  # one forward stretch and one turn


def test_a_mean_under_one_tick_is_refused():
    with pytest.raises(ValueError):
        WanderPolicy(WanderNodeOptions(mean_turn_ticks=0.5))
