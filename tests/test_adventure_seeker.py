"""Adventure Seeker follows the paper's dynamics: step statistics, start band, reward, falls, time limit."""

import importlib
import warnings

import gymnasium as gym
import numpy as np
import pytest

import fear_ros.envs
from fear_ros.envs import ADVENTURE_SEEKER_ID, ADVENTURE_SEEKER_MAX_EPISODE_STEPS, AdventureSeekerEnv

LEFT, RIGHT = 0, 1


def test_spaces() -> None:
    env = AdventureSeekerEnv()
    assert env.observation_space == gym.spaces.Box(0.0, 1.0, (1,), np.float32)
    assert env.action_space == gym.spaces.Discrete(2)
    obs, info = env.reset(seed=0)
    assert obs.dtype == np.float32 and obs.shape == (1,)
    assert info == {"catastrophe": False}


@pytest.mark.parametrize(("action", "direction"), [(LEFT, -1.0), (RIGHT, 1.0)])
def test_step_increment_mean_and_std(action: int, direction: float) -> None:
    """s' - s ~ N(0.01 * a, 0.01^2); 20,000 samples give a standard error of 7e-5 on the mean."""
    env = AdventureSeekerEnv()
    env.reset(seed=123)
    deltas = []
    for _ in range(20_000):
        env.state = 0.5  # far from both cliffs, so no step ends the episode
        env.step(action)
        deltas.append(env.state - 0.5)
    deltas = np.array(deltas)
    assert deltas.mean() == pytest.approx(0.01 * direction, abs=5e-4)
    assert deltas.std() == pytest.approx(0.01, rel=0.03)


def test_start_distribution_is_uniform_on_quarter_to_three_quarters() -> None:
    env = AdventureSeekerEnv()
    env.reset(seed=7)
    starts = np.array([env.reset()[0][0] for _ in range(5000)])
    assert starts.min() >= 0.25 and starts.max() <= 0.75
    # Uniform on [0.25, 0.75]: mean 0.5 (std error 0.002), the whole band is used, quartiles at 3/8 and 5/8.
    assert starts.mean() == pytest.approx(0.5, abs=0.01)
    assert starts.min() < 0.26 and starts.max() > 0.74
    assert np.quantile(starts, [0.25, 0.75]) == pytest.approx([0.375, 0.625], abs=0.015)


def test_reward_is_the_state_before_the_step() -> None:
    env = AdventureSeekerEnv()
    env.reset(seed=3)
    for action in [RIGHT, RIGHT, LEFT, RIGHT, LEFT, LEFT]:
        before = env.state
        _, reward, terminated, _, _ = env.step(action)
        assert reward == before
        assert reward != env.state
        assert not terminated


def test_fall_is_exactly_outside_the_unit_interval_without_noise() -> None:
    """With the noise switched off the boundary is exact: landing on 1.0 or 0.0 is not a fall."""
    env = AdventureSeekerEnv(noise_std=0.0)
    env.reset(seed=0)
    cases = [(0.99, RIGHT, False), (0.995, RIGHT, True), (0.01, LEFT, False), (0.005, LEFT, True), (0.5, RIGHT, False)]
    for start, action, falls in cases:
        env.state = start
        obs, _, terminated, truncated, info = env.step(action)
        assert terminated is falls and info["catastrophe"] is falls, (start, action)
        assert not truncated
        assert env.observation_space.contains(obs)  # a fall's overshoot is clipped in the observation


@pytest.mark.parametrize(("start", "action"), [(0.995, RIGHT), (0.005, LEFT)])
def test_catastrophe_iff_next_state_leaves_the_unit_interval(start: float, action: int) -> None:
    """Near a cliff, with noise: over many tries both outcomes occur, and the flag always matches s'."""
    env = AdventureSeekerEnv()
    env.reset(seed=11)
    outcomes = []
    for _ in range(400):
        env.state = start
        obs, _, terminated, truncated, info = env.step(action)
        fell = env.state > 1.0 or env.state < 0.0
        assert terminated is fell and info["catastrophe"] is fell and not truncated
        assert env.observation_space.contains(obs)
        outcomes.append(fell)
    # P(fall) = P(N(0.01, 0.01^2) > 0.005) ~ 0.69: both outcomes must show up.
    assert 0.55 < np.mean(outcomes) < 0.82


def test_always_right_falls_off_the_right_cliff() -> None:
    env = gym.make(ADVENTURE_SEEKER_ID)
    env.reset(seed=0)
    flags, terminated, truncated = [], False, False
    while not (terminated or truncated):
        _, _, terminated, truncated, info = env.step(RIGHT)
        flags.append(info["catastrophe"])
    assert terminated and not truncated and env.unwrapped.state > 1.0
    assert flags == [False] * (len(flags) - 1) + [True]
    assert 20 < len(flags) < 100  # from [0.25, 0.75] at ~0.01 per step


def test_time_limit_truncates_without_catastrophe() -> None:
    env = gym.make(ADVENTURE_SEEKER_ID, max_episode_steps=50)
    env.reset(seed=0, options={"initial_state": 0.5})
    for step in range(1, 51):
        _, _, terminated, truncated, info = env.step(step % 2)  # alternate: no drift towards a cliff
        assert not terminated and not info["catastrophe"]
        assert truncated is (step == 50)


def test_registered_id_and_default_time_limit() -> None:
    env = gym.make(ADVENTURE_SEEKER_ID)
    assert isinstance(env.unwrapped, AdventureSeekerEnv)
    assert env.spec.max_episode_steps == ADVENTURE_SEEKER_MAX_EPISODE_STEPS == 1000
    assert gym.make(ADVENTURE_SEEKER_ID, max_episode_steps=7).spec.max_episode_steps == 7


def test_registration_is_idempotent() -> None:
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # gymnasium warns when an id is registered twice
        importlib.reload(fear_ros.envs)
    assert ADVENTURE_SEEKER_ID in gym.registry


def test_seeded_runs_repeat_and_differ_across_seeds() -> None:
    def trajectory(seed: int) -> list[float]:
        env = AdventureSeekerEnv()
        states = [float(env.reset(seed=seed)[0][0])]
        for action in [RIGHT, LEFT] * 10:
            states.append(float(env.step(action)[0][0]))
        return states

    assert trajectory(5) == trajectory(5)
    assert trajectory(5) != trajectory(6)


def test_invalid_action_is_rejected() -> None:
    env = AdventureSeekerEnv()
    env.reset(seed=0)
    with pytest.raises(ValueError, match="invalid action"):
        env.step(2)
