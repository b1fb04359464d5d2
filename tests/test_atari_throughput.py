"""bench/atari_throughput.py: SB3 gets the IF-DQN run's learner settings, and a tiny run writes its results.

Speed itself is measured by the benchmark, never here.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

BENCH = Path(__file__).resolve().parents[1] / "bench"
sys.path.insert(0, str(BENCH))

import atari_throughput  # noqa: E402  (a bench script, importable once bench/ is on the path)
import sb3_dqn  # noqa: E402


def test_sb3_runs_the_same_learner_schedule_as_if_dqn(tmp_path: Path) -> None:
    args = atari_throughput.Args(steps=2000, learning_starts=1000)
    command = atari_throughput.sb3_command(args, sys.executable, tmp_path)
    sb3 = sb3_dqn.parse_args(command[2:])
    config = atari_throughput.bench_config(args, "if-dqn", tmp_path)
    agent = config.agent
    assert (sb3.preprocessing, sb3.optimizer, sb3.env_id) == ("atari", "rmsprop", "ALE/Seaquest-v5")
    assert (
        (sb3.steps, sb3.learning_starts, sb3.train_freq)
        == (3000, 1000, 4)
        == (
            agent.total_steps,
            agent.learning_starts,
            agent.train_frequency,
        )
    )
    assert (sb3.batch_size, sb3.learning_rate, sb3.max_grad_norm) == (32, 0.00025, 10.0)
    assert sb3.replay_capacity == agent.replay_capacity >= 3000
    assert (sb3.epsilon_decay_steps, sb3.torch_threads) == (1000, 1)
    # The fear model is on for the whole timed window: it trains from learning starts, once per Q update.
    assert config.fear.fear_warmup_steps == 1000 and config.fear.fear_train_frequency == 4
    assert agent.fear_factor == 0.5


def test_dqn_mode_turns_the_fear_model_off(tmp_path: Path) -> None:
    config = atari_throughput.bench_config(atari_throughput.Args(steps=100, learning_starts=50), "dqn", tmp_path)
    assert config.agent.fear_factor == 0.0
    assert config.fear.fear_warmup_steps > config.agent.total_steps


@pytest.mark.slow
def test_tiny_run_writes_results(tmp_path: Path) -> None:
    out = tmp_path / "atari_throughput"
    command = [sys.executable, str(BENCH / "atari_throughput.py"), "--steps", "24", "--learning-starts", "16"]
    command += ["--repeats", "1", "--modes", "if-dqn", "dqn", "if-dqn-multi-process", "--out", str(out)]
    result = subprocess.run(command, capture_output=True, text=True, timeout=300, check=False)
    assert result.returncode == 0, result.stdout[-2000:] + result.stderr[-2000:]
    results = json.loads((out / "results.json").read_text())
    assert results["command"].startswith("python bench/atari_throughput.py")
    for mode in ("if-dqn", "dqn", "if-dqn-multi-process"):
        (run,) = results["runs"][mode]
        assert run["exit_code"] == 0 and run["frames_per_second"] > 0
        assert run["q_updates"] == 7  # steps 16, 20, ..., 40: the same schedule in process and through ROS
        assert run["fear_updates"] is not None
    for mode in ("if-dqn", "dqn"):
        assert results["runs"][mode][0]["cpu_ms_per_step"] > 0
    assert results["runs"]["dqn"][0]["fear_updates"] == 0
    # Through the launcher: one process per node, each sampled.
    roles = {process["process"] for process in results["runs"]["if-dqn-multi-process"][0]["processes"]}
    assert {"env_node", "fear_node", "agent_node"} <= roles
    table = (out / "atari_throughput.md").read_text()
    assert "| if-dqn |" in table and "| if-dqn-multi-process |" in table
