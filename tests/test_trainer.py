"""The reference trainer: the paper's claim in a CI budget, result files, resume, Atari end to end."""

import csv
import dataclasses
import json
import time
from pathlib import Path

import pytest

from fear_ros.config import ExperimentConfig, load_experiment
from fear_ros.core.checkpoint import AGENT_CHECKPOINT, FEAR_CHECKPOINT, CheckpointError
from fear_ros.core.metrics import METRIC_COLUMNS
from fear_ros.core.trainer import Trainer
from fear_ros.train import main as train_main
from tests.configs import CONFIG_DIR, small_atari_config


def with_agent(config: ExperimentConfig, **overrides) -> ExperimentConfig:
    return dataclasses.replace(config, agent=dataclasses.replace(config.agent, **overrides))


def train(config: ExperimentConfig, out: Path, **overrides) -> dict:
    return Trainer(with_agent(config, checkpoint_interval=0, **overrides), out).run(progress=False)


@pytest.mark.slow
@pytest.mark.parametrize("seed", [1, 2])
def test_intrinsic_fear_stops_adventure_seeker_catastrophes(tmp_path, seed):
    """Paper, Sec. 5.1: DQN keeps drifting off the edge; IF-DQN stops dying.

    Measured with these seeds in 8,000 steps (ε and the fear penalty are fully in by step 3,000):
    IF 8-9 catastrophes, none in the second half; DQN 105-114, 67-76 of them in the second half
    (seed 3 alike; 12,000 steps only made DQN's count larger). The margins below leave room for
    platform noise while still failing a broken fear model.
    """
    base = load_experiment(CONFIG_DIR / "adventure_seeker.yaml")
    base = dataclasses.replace(base, common=dataclasses.replace(base.common, seed=seed))
    fear = train(base, tmp_path / "if", total_steps=8_000)
    dqn = train(base, tmp_path / "dqn", total_steps=8_000, fear_factor=0.0)
    first_half = fear["catastrophes"] - fear["catastrophes_last_half"]
    assert fear["catastrophes_last_half"] <= max(1, first_half // 4)
    assert fear["catastrophes"] * 5 <= dqn["catastrophes"]
    assert dqn["catastrophes_last_half"] >= 20  # the baseline keeps dying: the comparison means something


def test_result_files(tmp_path):
    summary = train(load_experiment(CONFIG_DIR / "adventure_seeker.yaml"), tmp_path, total_steps=1500)
    on_disk = json.loads((tmp_path / "summary.json").read_text())
    assert on_disk == summary
    for key in (
        "steps",
        "episodes",
        "catastrophes",
        "catastrophes_last_half",
        "mean_return_last_quarter",
        "steps_per_second",
        "fear_factor",
        "seed",
    ):
        assert key in summary
    assert summary["learning_started_unix_s"] < summary["last_step_unix_s"] <= time.time()
    rows = list(csv.DictReader((tmp_path / "metrics.csv").open()))
    assert tuple(rows[0]) == METRIC_COLUMNS
    assert (
        int(rows[-1]["cumulative_catastrophes"]) == summary["catastrophes"] == sum(int(r["catastrophes"]) for r in rows)
    )
    assert (tmp_path / "curves.png").read_bytes()[:4] == b"\x89PNG"


def test_resume_continues_the_run(tmp_path):
    config = load_experiment(CONFIG_DIR / "cartpole.yaml")
    first = train(config, tmp_path / "a", total_steps=600, learning_starts=100)
    resumed = Trainer(with_agent(config, total_steps=1200, learning_starts=100), tmp_path / "b")
    resumed.resume(tmp_path / "a")
    assert resumed.step == 600 and len(resumed.agent.replay) == 600
    danger_before = len(resumed.fear.buffers.danger)
    assert danger_before > 0
    summary = resumed.run(progress=False)
    assert summary["steps"] == 1200 and summary["episodes"] > first["episodes"]
    assert len(resumed.fear.buffers.danger) > danger_before


def test_corrupt_checkpoint_is_a_clear_error(tmp_path, capsys):
    (tmp_path / AGENT_CHECKPOINT).write_bytes(b"garbage")
    (tmp_path / FEAR_CHECKPOINT).write_bytes(b"garbage")
    trainer = Trainer(load_experiment(CONFIG_DIR / "cartpole.yaml"), tmp_path / "out")
    with pytest.raises(CheckpointError, match="unreadable"):
        trainer.resume(tmp_path)
    code = train_main(
        [
            "--config",
            str(CONFIG_DIR / "cartpole.yaml"),
            "--resume",
            str(tmp_path),
            "--out",
            str(tmp_path / "cli"),
            "--no-progress",
        ]
    )
    assert code == 2 and "unreadable" in capsys.readouterr().err


def test_cli_overrides_and_bad_config(tmp_path, capsys):
    code = train_main(
        [
            "--config",
            str(CONFIG_DIR / "cartpole.yaml"),
            "--steps",
            "300",
            "--fear-factor",
            "0",
            "--seed",
            "4",
            "--out",
            str(tmp_path),
            "--no-progress",
        ]
    )
    assert code == 0
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert (summary["steps"], summary["fear_factor"], summary["seed"]) == (300, 0.0, 4)
    assert train_main(["--config", str(CONFIG_DIR / "cartpole.yaml"), "--steps", "0", "--no-progress"]) == 2
    assert "total_steps" in capsys.readouterr().err


@pytest.mark.slow
@pytest.mark.parametrize("game", ["seaquest", "asteroids", "freeway"])
def test_atari_trains_end_to_end_on_cpu(tmp_path, game):
    summary = train(load_experiment(small_atari_config(tmp_path, game, 300)), tmp_path / "run")
    assert summary["steps"] == 300 and summary["q_updates"] == (300 - 50) // 4 + 1
    assert summary["safe_states"] > 0
