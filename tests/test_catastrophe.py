"""fear_ros.envs.catastrophe: the labelling wrapper and the rule applied from configuration alone,
on the shipped LunarLander-v3 and highway-env configs (docs/gymnasium_envs.md)."""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.envs.box2d.lunar_lander import heuristic

from fear_ros.config import ConfigError, EnvConfig, load_experiment
from fear_ros.envs import CatastropheLabels, add_catastrophe_labels, make_env
from fear_ros.rules.env_catastrophe import Terminated

REPO = Path(__file__).resolve().parents[1]


class SharedInfoEnv(gym.Env):
    """Returns the same info dict object on every step (some envs do), ending at step 3."""

    observation_space = gym.spaces.Box(0.0, 1.0, (1,), np.float32)
    action_space = gym.spaces.Discrete(2)

    def __init__(self) -> None:
        self.info: dict[str, Any] = {"speed": 1.0}
        self.t = 0

    def reset(self, *, seed: int | None = None, options: dict | None = None) -> tuple[np.ndarray, dict]:
        super().reset(seed=seed)
        self.t = 0
        return np.zeros(1, np.float32), self.info

    def step(self, action: int) -> tuple[np.ndarray, float, bool, bool, dict]:
        self.t += 1
        return np.zeros(1, np.float32), 0.0, self.t == 3, False, self.info


def test_labels_are_bools_on_copies_of_the_info() -> None:
    inner = SharedInfoEnv()
    env = CatastropheLabels(inner, Terminated())
    assert env.reset(seed=0)[1] == {"speed": 1.0, "catastrophe": False}
    assert [env.step(0)[4]["catastrophe"] for _ in range(3)] == [False, False, True]
    assert inner.info == {"speed": 1.0}  # the env's own dict never carries a flag


def test_auto_logs_what_it_picked_and_refuses_an_env_it_does_not_know(caplog: pytest.LogCaptureFixture) -> None:
    with caplog.at_level(logging.INFO, logger="fear_ros.envs.catastrophe"):
        add_catastrophe_labels(SharedInfoEnv(), "auto", "CartPole-v1")
    assert "auto picked 'terminated' for CartPole-v1" in caplog.text
    with pytest.raises(ConfigError, match="'auto' knows .* not 'LunarLander-v3'"):
        add_catastrophe_labels(SharedInfoEnv(), "auto", "LunarLander-v3")


def shipped(name: str) -> EnvConfig:
    return load_experiment(REPO / "config" / name).env


def test_lunar_lander_config_labels_crashes_and_not_landings() -> None:
    """Seeded episodes: the heuristic pilot lands (terminated, +100), a pilot that never fires crashes (-100)."""
    env = make_env(shipped("lunar_lander.yaml"), seed=0)
    endings = {"landed": 0, "crashed": 0}
    for episode in range(6):
        obs, info = env.reset(seed=episode)
        assert info["catastrophe"] is False
        pilot = (lambda o: heuristic(env.unwrapped, o)) if episode % 2 == 0 else (lambda o: 0)
        labels = []
        while True:
            obs, reward, terminated, truncated, info = env.step(pilot(obs))
            labels.append(info["catastrophe"])
            if terminated or truncated:
                break
        assert terminated and not truncated and reward in (100, -100)
        ending = "landed" if reward == 100 else "crashed"
        endings[ending] += 1
        assert labels == [False] * (len(labels) - 1) + [ending == "crashed"], (episode, ending)
    assert endings == {"landed": 3, "crashed": 3}
    plain = make_env(EnvConfig(env_id="LunarLander-v3", catastrophe="terminated"), seed=0)
    obs, _ = plain.reset(seed=0)
    while True:  # the landing the shipped rule leaves alone is a "crash" for 'terminated' alone
        obs, reward, terminated, truncated, info = plain.step(heuristic(plain.unwrapped, obs))
        if terminated or truncated:
            break
    assert reward == 100 and info["catastrophe"] is True


def test_highway_config_turns_the_crashed_flag_into_the_catastrophe() -> None:
    config = shipped("highway.yaml")
    assert config.env_modules == ["highway_env"] and config.catastrophe == "info:crashed"
    env = make_env(config, seed=0)
    assert env.observation_space.shape == (5, 5) and env.action_space.n == 5
    crashes = 0
    for episode in range(3):
        _, info = env.reset(seed=episode)
        assert info["catastrophe"] is False
        while True:
            _, _, terminated, truncated, info = env.step(3)  # always FASTER: it rear-ends someone sooner or later
            assert info["catastrophe"] is bool(info["crashed"])
            crashes += info["catastrophe"]
            if terminated or truncated:
                break
    assert crashes >= 1
