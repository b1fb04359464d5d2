"""fear_ros.rules.env_catastrophe on real environments: CartPole-v0 terminations, Seaquest lives, Freeway collisions,
and on tiny envs: info keys, rewards, state thresholds, any/all."""

import warnings
from typing import Any

import gymnasium as gym
import numpy as np
import pytest

from fear_ros.config import ConfigError
from fear_ros.envs import CatastropheLabels, make_atari_env
from fear_ros.rules.env_catastrophe import (
    CatastropheSignalError,
    FreewayCollision,
    InfoKey,
    LifeLoss,
    StepCondition,
    Terminated,
    build_step_condition,
)
from fear_ros.rules.parsing import ENV, parse_catastrophe

FREEWAY_UP, FREEWAY_DOWN = 1, 2


def cartpole_v0() -> gym.Env:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)  # v0 is deliberate: the paper's 200-step version
        return gym.make("CartPole-v0")


class InfoEnv(gym.Env):
    """A tiny env whose step info is ``info_at(step)`` and reset info ``reset_info``; it ends after ``length`` steps."""

    observation_space = gym.spaces.Box(0.0, 1.0, (1,), np.float32)
    action_space = gym.spaces.Discrete(2)

    def __init__(self, info_at: Any, length: int = 5, reset_info: dict | None = None) -> None:
        self.info_at = info_at
        self.reset_info = reset_info or {}
        self.length = length
        self.t = 0

    def reset(self, *, seed: int | None = None, options: dict | None = None) -> tuple[np.ndarray, dict]:
        super().reset(seed=seed)
        self.t = 0
        return np.zeros(1, np.float32), dict(self.reset_info)

    def step(self, action: int) -> tuple[np.ndarray, float, bool, bool, dict]:
        self.t += 1
        return np.zeros(1, np.float32), 0.0, self.t >= self.length, False, self.info_at(self.t)


def rule(text: str, env: gym.Env) -> StepCondition:
    return build_step_condition(parse_catastrophe(text, "catastrophe", ENV), env)


def test_cartpole_early_fall_is_a_catastrophe() -> None:
    env = CatastropheLabels(cartpole_v0(), Terminated())
    _, info = env.reset(seed=0)
    assert info["catastrophe"] is False
    flags = []
    while True:
        _, _, terminated, truncated, info = env.step(1)  # always push right: the pole falls in a few steps
        flags.append(info["catastrophe"])
        if terminated or truncated:
            break
    assert terminated and not truncated and len(flags) < 200
    assert flags == [False] * (len(flags) - 1) + [True]


def test_cartpole_reaching_the_time_limit_is_not_a_catastrophe() -> None:
    env = CatastropheLabels(cartpole_v0(), Terminated())
    obs, _ = env.reset(seed=0)
    steps = 0
    while True:
        angle, angular_velocity = obs[2], obs[3]
        obs, _, terminated, truncated, info = env.step(int(angle + 0.5 * angular_velocity > 0))  # push under the pole
        steps += 1
        assert info["catastrophe"] is False
        if terminated or truncated:
            break
    assert steps == 200 and truncated and not terminated


def test_seaquest_life_loss_is_a_catastrophe_but_not_an_episode_end() -> None:
    env = CatastropheLabels(make_atari_env("ALE/Seaquest-v5", seed=0), LifeLoss())
    _, info = env.reset()
    assert info["catastrophe"] is False
    lives = [info["lives"]]
    flags, ends = [], []
    rng = np.random.default_rng(0)
    for _ in range(3000):
        _, _, terminated, truncated, info = env.step(int(rng.integers(env.action_space.n)))
        lives.append(info["lives"])
        flags.append(info["catastrophe"])
        ends.append(terminated or truncated)
        if terminated or truncated:
            break
    lost = list(np.diff(lives) < 0)
    assert lives[0] == 4 and lives[-1] == 0
    assert flags == lost and sum(flags) == 4
    # Each of the first three lives is lost mid-episode; the final death is a catastrophe and the end.
    loss_steps = [t for t, flag in enumerate(flags) if flag]
    assert [ends[t] for t in loss_steps] == [False, False, False, True]
    assert all(type(flag) is bool for flag in flags)


def freeway_up_run(steps: int = 2000) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Hold UP (as in docs/algorithm.md); return the chicken's height, rewards and flags per step (index 0 = reset)."""
    freeway = make_atari_env("ALE/Freeway-v5", seed=0)
    collision = FreewayCollision(freeway)
    env = CatastropheLabels(freeway, collision)
    _, info = env.reset()
    heights, rewards, flags = [collision.chicken_y()], [0.0], [info["catastrophe"]]
    for _ in range(steps):
        _, reward, terminated, truncated, info = env.step(FREEWAY_UP)
        heights.append(collision.chicken_y())
        rewards.append(float(reward))
        flags.append(info["catastrophe"])
        assert not (terminated or truncated)  # a Freeway game lasts ~2,045 agent steps
    return np.array(heights), np.array(rewards), np.array(flags)


def test_freeway_collisions_counted_once_and_crossings_not_at_all() -> None:
    heights, rewards, flags = freeway_up_run()
    crossings, collisions = int((rewards > 0).sum()), int(flags.sum())
    assert not flags[0]
    # Measured (seed 0, ale-py 0.12.1, sticky actions 0.25): 21 crossings and 50 collisions.
    assert 18 <= crossings <= 24
    assert 40 <= collisions <= 60
    assert not np.any(flags & (rewards > 0))  # a crossing (height reset with reward 1) is not a collision
    # Every hit pushes the chicken down on the next step although UP is held.
    hit = np.nonzero(flags[:-1])[0]
    assert np.all(heights[hit + 1] < heights[hit])
    # A knock-back lasts several steps but is flagged once: each unrewarded run of height drops starts at
    # or one step after a flag (the hit can fall late in the 4 frames), and no flag sits inside a run.
    drops = np.zeros_like(flags)
    drops[1:] = (np.diff(heights) < 0) & (rewards[1:] == 0)
    run_starts = np.nonzero(drops & ~np.roll(drops, 1))[0]
    assert all(flags[t] or flags[t - 1] for t in run_starts)
    assert collisions >= len(run_starts)  # two hits inside one knock-back are two collisions
    assert np.all(np.diff(np.nonzero(flags)[0]) >= 2)


def test_freeway_walking_down_is_not_a_collision() -> None:
    """Pressing DOWN lowers the chicken too; only a car hit may be flagged (the height alone can't tell)."""
    freeway = make_atari_env("ALE/Freeway-v5", seed=1)
    env = CatastropheLabels(freeway, rule("freeway_collision", freeway))
    chicken_y = env.condition.chicken_y
    env.reset()
    rng = np.random.default_rng(1)
    voluntary_drops = flagged = 0
    for _ in range(600):
        action = int(rng.choice(3, p=[0.2, 0.5, 0.3]))
        before = chicken_y()
        _, _, _, _, info = env.step(action)
        if info["catastrophe"]:
            flagged += 1
            hit_height = chicken_y()
            env.step(FREEWAY_UP)
            assert chicken_y() < hit_height  # pushed back despite UP
        elif action == FREEWAY_DOWN and chicken_y() < before:
            voluntary_drops += 1
    assert voluntary_drops > 50
    assert 1 <= flagged < voluntary_drops / 4


def test_freeway_collision_refuses_other_envs() -> None:
    with pytest.raises(CatastropheSignalError, match="ALE"):
        FreewayCollision(cartpole_v0())
    with pytest.raises(CatastropheSignalError, match=r"parameter 'catastrophe' \(freeway_collision\).*seaquest"):
        rule("freeway_collision", make_atari_env("ALE/Seaquest-v5"))


def test_info_key_flags_the_steps_the_env_reports() -> None:
    env = CatastropheLabels(InfoEnv(lambda t: {"crashed": np.bool_(t == 3), "speed": 1.0}), InfoKey("crashed"))
    _, info = env.reset(seed=0)
    assert info == {"catastrophe": False}
    flags = [env.step(0)[4]["catastrophe"] for _ in range(5)]
    assert flags == [False, False, True, False, False]
    assert all(type(flag) is bool for flag in flags)


def test_info_key_missing_fails_at_the_first_step_naming_the_keys() -> None:
    env = CatastropheLabels(InfoEnv(lambda t: {"speed": 1.0, "collision": False}), InfoKey("crashed"))
    env.reset(seed=0)
    with pytest.raises(CatastropheSignalError, match=r"'crashed'.*step 1.*\['collision', 'speed'\]"):
        env.step(0)


def test_info_key_reported_only_sometimes_fails_when_it_goes_missing() -> None:
    env = CatastropheLabels(InfoEnv(lambda t: {"crashed": False} if t < 3 else {}), InfoKey("crashed"))
    env.reset(seed=0)
    env.step(0)
    env.step(0)
    with pytest.raises(CatastropheSignalError, match="step 3"):
        env.step(0)


def test_lives_missing_fails_at_reset() -> None:
    env = CatastropheLabels(cartpole_v0(), LifeLoss())
    with pytest.raises(CatastropheSignalError, match="'lives'"):
        env.reset(seed=0)


def test_lives_decrease_on_a_dummy_env() -> None:
    env = CatastropheLabels(InfoEnv(lambda t: {"lives": [3, 3, 2, 2, 0][t - 1]}, reset_info={"lives": 3}), LifeLoss())
    env.reset(seed=0)
    assert [env.step(0)[4]["catastrophe"] for _ in range(5)] == [False, False, True, False, True]
    # The reset reports no lives: the wrapper needs the counter from the start.
    env = CatastropheLabels(InfoEnv(lambda t: {"lives": 3}), LifeLoss())
    with pytest.raises(CatastropheSignalError, match="at reset"):
        env.reset(seed=0)


class ScriptEnv(gym.Env):
    """Replays ``steps``: one ``(obs, reward, terminated, truncated, info)`` per step, obs of 3 values."""

    observation_space = gym.spaces.Box(-10.0, 10.0, (3,), np.float32)
    action_space = gym.spaces.Discrete(2)

    def __init__(self, steps: list[tuple], reset_info: dict | None = None) -> None:
        self.steps, self.reset_info, self.t = steps, reset_info or {}, 0

    def reset(self, *, seed: int | None = None, options: dict | None = None) -> tuple[np.ndarray, dict]:
        super().reset(seed=seed)
        self.t = 0
        return np.zeros(3, np.float32), dict(self.reset_info)

    def step(self, action: int) -> tuple:
        obs, reward, terminated, truncated, info = self.steps[self.t]
        self.t += 1
        return np.asarray(obs, np.float32), reward, terminated, truncated, dict(info)


def flags(text: str, steps: list[tuple], reset_info: dict | None = None) -> list[bool]:
    env = ScriptEnv(steps, reset_info)
    labelled = CatastropheLabels(env, rule(text, env))
    labelled.reset(seed=0)
    return [labelled.step(0)[4]["catastrophe"] for _ in steps]


ZERO = [0.0, 0.0, 0.0]


def test_reward_at_most_reads_the_raw_step_reward() -> None:
    steps = [(ZERO, -99.9, False, False, {}), (ZERO, -100, False, False, {}), (ZERO, -250.0, True, False, {})]
    assert flags('{"kind": "reward_at_most", "threshold": -100}', steps) == [False, True, True]


def test_all_of_terminated_and_a_reward_threshold_tells_a_crash_from_a_landing() -> None:
    crash_or_land = '{"all": ["terminated", {"kind": "reward_at_most", "threshold": -100}]}'
    steps = [
        (ZERO, -100.0, False, False, {}),  # a bad step in flight is not a crash
        (ZERO, 100.0, True, False, {}),  # landed
        (ZERO, -100.0, True, False, {}),  # crashed
        (ZERO, -100.0, False, True, {}),  # time limit
    ]
    assert flags(crash_or_land, steps) == [False, False, True, False]


def test_state_threshold_on_the_flattened_observation() -> None:
    steps = [([0.0, 0.4, 0.0], 0.0, False, False, {}), ([0.0, 0.6, -2.0], 0.0, False, False, {})]
    assert flags('{"kind": "state", "index": 1, "above": 0.5}', steps) == [False, True]
    assert flags('{"kind": "state", "index": 2, "below": -1}', steps) == [False, True]
    env = ScriptEnv(steps)
    with pytest.raises(ConfigError, match=r"parameter 'catastrophe' \(state\).*index 3 is outside the observation"):
        rule('{"kind": "state", "index": 3, "above": 0}', env)


def test_any_and_all_show_every_step_to_every_condition() -> None:
    """``lives`` remembers the previous count: an ``all`` that stopped at a false first child would miss a loss."""
    steps = [
        (ZERO, 0.0, False, False, {"lives": 2, "crashed": False}),  # a life lost, no crash
        (ZERO, 0.0, False, False, {"lives": 2, "crashed": True}),  # a crash, no life lost
        (ZERO, 0.0, False, False, {"lives": 1, "crashed": True}),  # both
    ]
    reset = {"lives": 3}
    assert flags('{"all": ["info:crashed", "lives"]}', steps, reset) == [False, False, True]
    assert flags('["lives", "info:crashed"]', steps, reset) == [True, True, True]
    assert flags('{"any": [{"all": ["lives", "info:crashed"]}, "terminated"]}', steps, reset) == [False, False, True]
