"""The scripted wander controller: seeded, forward stretches and turns in both directions, at the configured speeds."""

from __future__ import annotations

import numpy as np
import pytest

from fear_ros.config.fields import ConfigError, validate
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


def test_turn_speeds_draws_each_turns_rate_from_the_list_and_keeps_it_for_the_turn():
    options = WanderNodeOptions(seed=2, forward_speed=0.25, turn_forward_speed=0.25, turn_speeds=[0.75, 1.5])
    issued = commands(options, 5000)
    assert set(issued) == {(0.25, 0.0), (0.25, 0.75), (0.25, -0.75), (0.25, 1.5), (0.25, -1.5)}
    # A turn is never cut short by a change of rate: two turning ticks in a row issue the same command.
    assert all(now == before for before, now in zip(issued[:-1], issued[1:], strict=True) if before[1] and now[1])


def test_each_turn_draws_its_rate_uniformly_from_the_list():
    options = WanderNodeOptions(seed=6, turn_speeds=[0.5, 1.0, 2.0])
    issued = commands(options, 60_000)
    # A turn's first tick: turning now, not turning the tick before (stretches alternate, never two turns in a row).
    first_ticks = [now for before, now in zip(issued[:-1], issued[1:], strict=True) if now[1] and not before[1]]
    rates = np.abs([angular for _, angular in first_ticks])
    assert len(rates) > 2000
    for rate in (0.5, 1.0, 2.0):
        assert np.mean(rates == rate) == pytest.approx(1 / 3, abs=0.04)


@pytest.mark.parametrize("rates", [[-1.0], [float("nan")], [0.5, 101.0]])
def test_a_turn_rate_outside_its_range_is_refused(rates):
    with pytest.raises(ConfigError, match="turn_speeds"):
        validate(WanderNodeOptions(turn_speeds=rates))
