"""The vectorised trainer: autoreset handling, per-env fear labelling, result files, and N = 1 = Trainer."""

from __future__ import annotations

import csv
import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest
import torch

from fear_ros.config import ExperimentConfig, FearConfig, load_experiment
from fear_ros.core.fear import FearLearner
from fear_ros.core.trainer import Trainer
from fear_ros.core.vector_trainer import VectorTrainer, env_source, split_transitions

CONFIG_DIR = Path(__file__).resolve().parents[1] / "config"


def configure(path: str, env: dict | None = None, fear: dict | None = None, **agent) -> ExperimentConfig:
    """config/<path> with overrides of the env, fear and agent sections (no periodic checkpoints)."""
    config = load_experiment(CONFIG_DIR / path)
    return dataclasses.replace(
        config,
        env=dataclasses.replace(config.env, **(env or {})),
        fear=dataclasses.replace(config.fear, **(fear or {})),
        agent=dataclasses.replace(config.agent, checkpoint_interval=0, **agent),
    )


#: Adventure Seeker without noise, big steps, starting near the cliff and a 10-step time limit: many
#: falls (terminated) and time-outs (truncated); s' - s is exactly +-0.05 within an episode, while a
#: reset state is uniform in [0.85, 0.95], so a reset observation posing as s' cannot go unseen.
CLIFF_ENV = {
    "env_kwargs": json.dumps({"noise_std": 0.0, "step_size": 0.05, "start_low": 0.85, "start_high": 0.95}),
    "max_episode_steps": 10,
}
STEP_SIZE, START_LOW, START_HIGH = 0.05, 0.85, 0.95


def test_autoreset_never_puts_a_reset_state_into_a_transition(tmp_path: Path) -> None:
    num_envs, total = 4, 400
    no_learning = {"total_steps": total, "learning_starts": total}
    config = configure("adventure_seeker.yaml", env=CLIFF_ENV, fear={"fear_warmup_steps": total}, **no_learning)
    trainer = VectorTrainer(config, tmp_path, num_envs=num_envs)
    summary = trainer.run(progress=False)
    replay = trainer.agent.replay
    assert len(replay) == total
    s, s_next = replay.observations[:total, 0], replay.next_observations[:total, 0]
    ended = replay.terminated[:total] | replay.truncated[:total]
    assert replay.terminated[:total].sum() >= 10 and replay.truncated[:total].sum() >= 10  # both kinds of end
    # Every s' is one move from s (clipped at the cliff edge), episode ends included: never a reset state.
    direction = np.where(replay.actions[:total] == 1, 1.0, -1.0)
    np.testing.assert_allclose(s_next, np.clip(s + STEP_SIZE * direction, 0.0, 1.0), atol=1e-6)
    # The replay holds vector step t's env i at t * N + i: each env's own stream continues from s'
    # within an episode and restarts from a fresh start state after an end.
    for i in range(num_envs):
        for previous in range(i, total - num_envs, num_envs):
            current = previous + num_envs
            if ended[previous]:
                assert START_LOW <= s[current] <= START_HIGH
                assert abs(s[current] - s_next[previous]) > 1e-6
            else:
                assert s[current] == s_next[previous]
    # A fall is a terminal catastrophe; its flag must come from the step, not from the reset that followed.
    assert np.array_equal(replay.catastrophes[:total], replay.terminated[:total])
    assert summary["catastrophes"] == int(replay.terminated[:total].sum())


def test_a_catastrophe_in_one_env_labels_only_that_envs_states() -> None:
    """k_r = 3, three envs; state value 10 * env + t. Env 1 hits a catastrophe (Atari-style, no episode end)."""
    fear_radius, num_envs = 3, 3
    config = load_experiment(CONFIG_DIR / "adventure_seeker.yaml")
    fear = FearLearner(
        config.common,
        FearConfig(fear_radius=fear_radius, holdout_fraction=0.0),
        (1,),
        "float32",
        torch.device("cpu"),
    )
    for i in range(num_envs):
        fear.record(np.array([10.0 * i], dtype=np.float32), False, False, False, source=env_source(i))
    no = np.zeros(num_envs, dtype=bool)
    for t in range(1, 6):
        states = np.array([[10.0 * i + t] for i in range(num_envs)], dtype=np.float32)
        catastrophes = np.array([False, t == 5, False])
        for i, transition in enumerate(
            split_transitions(states, np.zeros(num_envs), np.zeros(num_envs), states, no, no, catastrophes)
        ):
            fear.record(transition.next_observation, transition.catastrophe, False, False, source=env_source(i))
    danger = sorted(fear.buffers.danger.contents()[:, 0].tolist())
    assert danger == [12.0, 13.0, 14.0]  # env 1's k_r states before its catastrophe state 15, nothing else
    safe = set(fear.buffers.safe.contents()[:, 0].tolist())
    # States out of every window: t <= 5 - k_r in envs 0 and 2, t <= 4 - k_r in env 1 (window then flushed).
    assert safe == {0.0, 1.0, 2.0, 10.0, 11.0, 20.0, 21.0, 22.0}
    # Env 1's new segment starts with its catastrophe state; envs 0 and 2 keep their windows.
    assert [float(x[0]) for x in fear.buffers.labellers[env_source(1)].window] == [15.0]
    assert [float(x[0]) for x in fear.buffers.labellers[env_source(0)].window] == [3.0, 4.0, 5.0]


def test_short_run_writes_results_with_the_exact_step_count(tmp_path: Path) -> None:
    """302 steps with 4 envs: 75 full vector steps and a last one that counts only 2 envs."""
    total, learning_starts = 302, 100
    config = configure("cartpole.yaml", total_steps=total, learning_starts=learning_starts)
    trainer = VectorTrainer(config, tmp_path, num_envs=4)
    summary = trainer.run(progress=False)
    on_disk = json.loads((tmp_path / "summary.json").read_text())
    assert on_disk == summary
    assert summary["steps"] == total and len(trainer.agent.replay) == total
    assert (summary["num_envs"], summary["vector_env"], summary["interrupted"]) == (4, "sync", False)
    # One Q update per env step from learning_starts on (train_frequency 1), as in the single-env trainer.
    assert summary["q_updates"] == total - learning_starts + 1
    assert summary["fear_updates"] > 0 and summary["danger_states"] > 0
    rows = list(csv.DictReader((tmp_path / "metrics.csv").open()))
    assert len(rows) == summary["episodes"] >= 4
    # Each env keeps its own episodes: env i's step t is replay slot t * 4 + i and env step t * 4 + i + 1,
    # so the episode ends and lengths metrics.csv reports must match each env's own stream of done flags.
    done = trainer.agent.replay.terminated[:total] | trainer.agent.replay.truncated[:total]
    expected = []
    for i in range(4):
        length = 0
        for slot in range(i, total, 4):
            length += 1
            if done[slot]:
                expected.append((slot + 1, length))
                length = 0
    assert [(int(r["step"]), int(r["length"])) for r in rows] == sorted(expected)
    assert (tmp_path / "curves.png").read_bytes()[:4] == b"\x89PNG"
    assert (tmp_path / "agent.pt").exists() and (tmp_path / "fear.pt").exists()


@pytest.mark.slow
def test_one_env_reproduces_the_single_env_trainer(tmp_path: Path) -> None:
    """Same acting stream, same update schedule, same IF-DQN target: identical per-episode metrics."""
    config = configure("adventure_seeker.yaml", total_steps=900, learning_starts=200)
    single = Trainer(config, tmp_path / "single").run(progress=False)
    vector = VectorTrainer(config, tmp_path / "vector", num_envs=1).run(progress=False)
    assert (tmp_path / "vector" / "metrics.csv").read_text() == (tmp_path / "single" / "metrics.csv").read_text()
    for key in ("steps", "episodes", "catastrophes", "q_updates", "fear_updates", "danger_states", "safe_states"):
        assert vector[key] == single[key], key
    assert single["catastrophes"] > 0 and single["q_updates"] > 0


@pytest.mark.slow
def test_worker_process_envs_give_the_same_run(tmp_path: Path) -> None:
    """AsyncVectorEnv (reset_mask sent to worker processes) steps the same envs as SyncVectorEnv."""
    config = configure("cartpole.yaml", total_steps=120, learning_starts=40)
    sync = VectorTrainer(config, tmp_path / "sync", num_envs=2).run(progress=False)
    workers = VectorTrainer(config, tmp_path / "async", num_envs=2, asynchronous=True).run(progress=False)
    assert workers["vector_env"] == "async" and workers["steps"] == 120
    assert sync["episodes"] >= 2  # resets happened
    assert (tmp_path / "async" / "metrics.csv").read_text() == (tmp_path / "sync" / "metrics.csv").read_text()


@pytest.mark.parametrize("num_envs", [0, -2])
def test_num_envs_must_be_positive(tmp_path: Path, num_envs: int) -> None:
    with pytest.raises(ValueError, match="num_envs"):
        VectorTrainer(configure("cartpole.yaml"), tmp_path, num_envs=num_envs)
