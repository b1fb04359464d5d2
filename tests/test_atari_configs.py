"""The shipped Atari configs keep the authors' fear schedule (zackchase/intrinsic-fear-dqn, dqn_fear.py)."""

from pathlib import Path

import pytest

from fear_ros.config import load_experiment

CONFIG_DIR = Path(__file__).resolve().parents[1] / "config"


@pytest.mark.parametrize("game", ["seaquest", "asteroids", "freeway"])
def test_fear_trains_once_per_q_update(game: str) -> None:
    # The authors' train_network makes the fear update right after the Q update, every TRAIN_INTERVAL = 4
    # env steps, on 16 danger + 16 safe states.
    config = load_experiment(CONFIG_DIR / f"{game}.yaml")
    assert config.agent.train_frequency == 4
    assert config.fear.fear_train_frequency == config.agent.train_frequency
    assert config.fear.fear_batch_size == 32
