"""Smoke tests of the benchmark scripts (``bench/``): they run end to end and write well-formed results.

Each script runs as a subprocess with a tiny budget into ``tmp_path``; the checks are on the output
files' schema (keys, tables, non-empty PNGs), never on speed or learning quality — those belong to
BENCHMARKS.md. ROS runs use this session's private domain (tests/conftest.py sets the environment).
"""

from __future__ import annotations

import dataclasses
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

BENCH = Path(__file__).resolve().parents[1] / "bench"


def run_bench(script: str, *args: str, timeout: float = 120) -> subprocess.CompletedProcess:
    """Run ``bench/<script>`` with this interpreter and the session's ROS environment; fail with its output."""
    result = subprocess.run(
        [sys.executable, str(BENCH / script), *args],
        capture_output=True,
        text=True,
        timeout=timeout,
        env=dict(os.environ),
        check=False,
    )
    assert result.returncode == 0, (
        f"{script} failed ({result.returncode}):\n{result.stdout[-3000:]}\n{result.stderr[-3000:]}"
    )
    return result


def run_quick(script: str, out: Path, timeout: float = 120, **options: object) -> subprocess.CompletedProcess:
    """``run_bench`` of a ``--quick`` run into ``out`` without figures; ``num_envs=2`` passes ``--num-envs 2``."""
    args = [text for name, value in options.items() for text in (f"--{name.replace('_', '-')}", str(value))]
    return run_bench(script, "--quick", *args, "--out", str(out), "--no-figures", timeout=timeout)


def assert_png(path: Path) -> None:
    assert path.exists(), path
    assert path.stat().st_size > 1000
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def assert_machine(results: dict) -> None:
    for key in ("date_utc", "cpu_model", "nproc", "python"):
        assert key in results["machine"]
    assert results["command"].startswith("python bench/")


@pytest.mark.slow
def test_learning_quick(tmp_path: Path) -> None:
    out = tmp_path / "learning"
    run_quick("learning.py", out, steps=600, jobs=2)
    results = json.loads((out / "results.json").read_text())
    assert_machine(results)
    assert results["source"] == "in-process"
    assert set(results["envs"]) == {"adventure_seeker", "cartpole"}
    for env, entry in results["envs"].items():
        assert entry["steps"] == 600
        assert set(entry["agents"]) == {"dqn", "ifdqn"}
        assert entry["agents"]["dqn"]["fear_factor"] == 0.0
        assert entry["agents"]["ifdqn"]["fear_factor"] > 0
        for agg in entry["agents"].values():
            assert agg["seeds"] == 2 and len(agg["runs"]) == 2
            for key in ("catastrophes", "catastrophes_last_half", "mean_return_last_quarter"):
                assert set(agg[key]) == {"mean", "std", "n"}
            assert 0 <= agg["seeds_zero_catastrophes_last_half"] <= 2
        assert entry["targets"] and all({"target", "value", "met"} <= set(t) for t in entry["targets"].values())
        assert "| IF-DQN |" in entry["table"] and "| DQN (λ = 0) |" in entry["table"]
        assert_png(out / entry["figure"])
        for agent in ("dqn", "ifdqn"):
            for seed in (0, 1):
                assert (out / env / agent / f"seed{seed}" / "metrics.csv").exists()
    table = (out / "learning.md").read_text()
    assert "**adventure_seeker**" in table and "**cartpole**" in table


@pytest.mark.slow
def test_throughput_quick(tmp_path: Path) -> None:
    out = tmp_path / "throughput"
    run_quick("throughput.py", out, steps=400, learning_starts=150, timeout=240)
    results = json.loads((out / "results.json").read_text())
    assert_machine(results)
    modes = results["modes"]
    for mode in ("in-process", "composed", "multi-process"):
        row = modes[mode]
        assert "error" not in row, row
        assert row["steps"] == 400
        assert row["steps_per_second_after_learning_starts"] > 0
        assert row["processes"] and all(p["peak_rss_mib"] > 0 for p in row["processes"])
        assert row["cpu_ms_per_step_after_learning_starts"] > 0
    names = {p["process"] for p in modes["multi-process"]["processes"]}
    assert {"env_node", "fear_node", "agent_node", "launcher"} <= names
    # A pipeline's CPU per step is that of all its processes, each read over the steps after learning starts.
    for mode in ("composed", "multi-process"):
        processes = modes[mode]["processes"]
        assert all(p["cpu_ms_per_step_after_learning_starts"] >= 0 for p in processes)
        total = sum(p["cpu_ms_per_step_after_learning_starts"] for p in processes)
        assert modes[mode]["cpu_ms_per_step_after_learning_starts"] == pytest.approx(total)
        assert results["cpu_ceilings"][mode]["steps_per_second_at_most"] > 0
    for mode in ("composed", "multi-process"):
        # The latency comes from a second run with the probe listening; the row's own rate is the unprobed run's.
        assert modes[mode]["steps_per_second_after_learning_starts_with_probe"] > 0
        assert (out / f"{mode}-probed" / "latency.csv").exists() and not (out / mode / "latency.csv").exists()
        latency = modes[mode]["latency"]
        assert latency["paired"] > 0
        for kind in ("pipeline_all", "probe_all"):
            assert {"p50_ms", "p99_ms", "n"} <= set(latency[kind])
        # The records after learning starts, split by the probe's episode_event: every one is mid-episode or an edge.
        n = {
            part: latency[f"pipeline_{part}"]["n"] for part in ("after_learning_starts", "mid_episode", "episode_edges")
        }
        assert n["mid_episode"] > n["episode_edges"] > 0, n
        assert n["mid_episode"] + n["episode_edges"] == n["after_learning_starts"], n
    assert all(isinstance(modes[m]["catastrophes"], int) for m in ("in-process", "composed", "multi-process"))
    if results["sb3"]["python"] is None:
        assert "sb3" not in modes and "not run" in results["table"]
    else:
        assert modes["sb3"]["steps_per_second_after_learning_starts"] > 0
    assert set(results["targets"]) >= {
        "in_process_over_sb3",
        "multi_process_over_in_process",
        "composed_over_in_process",
        "multi_process_danger_p99_ms_probe",
    }
    assert "| multi-process |" in (out / "throughput.md").read_text()
    assert "| composed | mid-episode |" in (out / "throughput.md").read_text()


@pytest.mark.slow
def test_step_costs_quick_times_the_same_learning_in_every_mode(tmp_path: Path) -> None:
    out = tmp_path / "step_costs"
    run_bench("step_costs.py", "--quick", "--publishes", "3", "--out", str(out), timeout=240)
    results = json.loads((out / "results.json").read_text())
    assert_machine(results)
    modes = results["modes"]
    assert set(modes) == {"in-process", "in-process+publishes", "composed"}
    per_step = {mode: {k: v["calls_per_step"] for k, v in row["functions"].items()} for mode, row in modes.items()}
    # Like for like: one Q update per env step once learning starts, and as many F updates, in every mode.
    q, f = "Q update: batch, targets, loss and gradients", "F update: loss and gradients"
    learning_share = (results["steps"] - results["learning_starts"]) / results["steps"]
    for mode, calls in per_step.items():
        assert calls[q] == pytest.approx(learning_share, abs=0.01), (mode, calls)
        assert calls[f] == pytest.approx(per_step["in-process"][f], abs=0.01), (mode, calls)
    # The trainer makes Q's and F's Adam steps in one call; the composed pipeline's two nodes each make their own.
    adam = "fused Adam step (torch)"
    assert per_step["composed"][adam] > 1.5 * per_step["in-process"][adam]
    assert per_step["in-process+publishes"]["rclpy publish"] == pytest.approx(3.0, abs=0.01)  # + node start-up
    assert "rclpy publish" not in per_step["in-process"]
    assert per_step["composed"]["step_record decode"] == pytest.approx(2.0, abs=0.1)  # fear_node and agent_node
    assert "| **steps/s after learning starts** |" in (out / "step_costs.md").read_text()


def assert_atari_results(out: Path, mode: str, game: str, steps: int) -> dict:
    """The schema of an Atari quick run's results.json: one DQN and one IF-DQN run of ``steps`` env steps."""
    results = json.loads((out / "results.json").read_text())
    assert_machine(results)
    assert results["mode"] == mode and results["quick"] is True
    assert len(results["runs"]) == 2
    for run in results["runs"]:
        summary = run["summary"]
        assert summary["steps"] == steps and summary["game"] == game
        assert summary["frames_per_second"] > 0
        assert {"catastrophes", "catastrophes_last_half", "episodes", "device", "num_envs", "trainer"} <= set(summary)
    assert {r["summary"]["fear_factor"] for r in results["runs"]} == {0.0, 0.5}
    assert f"| {game} |" in results["table"] and "| envs |" in results["table"]
    assert_png(out / results["figure"])
    return results


@pytest.mark.slow
@pytest.mark.parametrize("game", ["Freeway"])
def test_atari_cpu_smoke_quick(tmp_path: Path, game: str) -> None:
    out = tmp_path / "atari"
    run_quick("atari.py", out, mode="cpu-smoke", games=game, steps=200)
    results = assert_atari_results(out, "cpu-smoke", game, 200)
    assert results["settings"]["trainer"] == "Trainer"
    assert all(r["summary"]["trainer"] == "Trainer" and r["summary"]["num_envs"] == 1 for r in results["runs"])


@pytest.mark.slow
def test_atari_gpu_mode_quick_on_cpu(tmp_path: Path) -> None:
    """The gpu mode's vectorised trainer, shrunk to seconds and kept on the CPU."""
    out = tmp_path / "atari-gpu"
    run_quick("atari.py", out, mode="gpu", device="cpu", num_envs=2, games="Freeway", steps=120)
    results = assert_atari_results(out, "gpu", "Freeway", 120)
    assert (results["settings"]["trainer"], results["settings"]["num_envs"]) == ("VectorTrainer", 2)
    for run in results["runs"]:
        summary = run["summary"]
        assert (summary["trainer"], summary["num_envs"], summary["device"]) == ("VectorTrainer", 2, "cpu")
        assert summary["vector_env"] == "sync" and summary["q_updates_per_vector_step"] == 0.5
        assert summary["q_updates"] == (120 - 100) // 4 + 1  # learning starts 100, one update per 4 env steps


def test_throughput_ab_summary_takes_medians_and_per_round_ratios(monkeypatch) -> None:
    """The before/after summary (no runs here: synthetic results.json contents)."""
    import importlib

    monkeypatch.syspath_prepend(str(BENCH))
    throughput_ab = importlib.import_module("throughput_ab")

    def result(in_process: float, composed: float, multi: float) -> dict:
        def row(speed: float, cpu: float) -> dict:
            return {"steps_per_second_after_learning_starts": speed, "processes": [{"process": "p", "cpu_s": cpu}]}

        composed_row = {**row(composed, 2.0), "latency": {"probe_all": {"p50_ms": composed / 100, "p99_ms": 9.0}}}
        modes = {"in-process": row(in_process, 1.0), "composed": composed_row, "multi-process": row(multi, 3.0)}
        return {"modes": modes}

    runs = {"base": [result(100, 20, 40), result(200, 60, 80), result(400, 100, 120)]}
    summary = throughput_ab.summarise(runs)["base"]
    assert summary["composed"]["median_steps_per_second"] == 60
    assert summary["composed"]["median_ratio_to_in_process"] == 0.25  # 0.2, 0.3, 0.25: per round, not of medians
    assert summary["multi-process"]["median_cpu_s"] == {"p": 3.0}
    assert summary["composed"]["median_probe_p50_ms"] == 0.6 and "median_probe_p50_ms" not in summary["multi-process"]
    table = throughput_ab.markdown({"base": summary}, "abc1234")
    assert "| base abc1234 | composed | 60 (20, 60, 100) | 0.25 |" in table
    for run, sb3 in zip(runs["base"], (50, 100, 400), strict=True):
        run["modes"]["sb3"] = {"steps_per_second_after_learning_starts": sb3, "processes": []}
    with_sb3 = throughput_ab.summarise(runs, ["in-process", "sb3"])["base"]
    assert with_sb3["in-process"]["over_sb3"] == [2.0, 2.0, 1.0] and with_sb3["in-process"]["median_over_sb3"] == 2.0
    assert "| base abc1234 | in-process | 200 (100, 200, 400) | 1.00 | 2.00 (2.00, 2.00, 1.00) | – | – |" in (
        throughput_ab.markdown({"base": with_sb3}, "abc1234")
    )
    for run, (ours, theirs) in zip(runs["base"], ((1.0, 2.0), (0.5, 2.0), (1.0, 1.5)), strict=True):
        run["modes"]["in-process"][throughput_ab.CPU_KEY] = ours
        run["modes"]["sb3"][throughput_ab.CPU_KEY] = theirs
    with_cpu = throughput_ab.summarise(runs, ["in-process", "sb3"])["base"]
    assert (
        with_cpu["in-process"]["over_sb3_cpu"] == [2.0, 4.0, 1.5]
        and with_cpu["in-process"]["median_over_sb3_cpu"] == 2.0
    )
    assert with_cpu["sb3"]["median_" + throughput_ab.CPU_KEY] == 2.0
    assert throughput_ab.head_variants(["in-process", "sb3"]) == {"head": None}
    # Like for like against a base whose only pipeline run had the probe listening: the head's probed runs.
    unprobed = [result(100, 20, 40), result(200, 60, 80), result(400, 100, 120)]
    for run in unprobed:
        for mode in ("composed", "multi-process"):
            run["modes"][mode][throughput_ab.PROBED_RATE_KEY] = 10.0
    mixed = throughput_ab.summarise({"base": runs["base"], "head": unprobed})
    assert mixed["head"]["composed"]["steps_per_second"] == [10.0] * 3
    assert mixed["base"]["composed"]["steps_per_second"] == [20, 60, 100]
    assert "probe listening" in throughput_ab.markdown(mixed, "abc1234")
    both = throughput_ab.summarise({"base": unprobed, "head": unprobed})
    assert both["head"]["multi-process"]["steps_per_second"] == [40, 80, 120]
    assert "probe listening" not in throughput_ab.markdown(both, "abc1234")


def test_throughput_runs_each_pipeline_mode_once_per_fear_sync(monkeypatch) -> None:
    """``--fear-sync pipelined exact``: in-process and SB3 once, the pipeline modes twice; exact rows labelled."""
    import importlib

    monkeypatch.syspath_prepend(str(BENCH))
    throughput = importlib.import_module("throughput")
    runs = throughput.run_labels(["in-process", "composed", "multi-process", "sb3"], ["pipelined", "exact"])
    assert runs == {
        "in-process": ("in-process", "pipelined"),
        "composed": ("composed", "pipelined"),
        "composed (exact)": ("composed", "exact"),
        "multi-process": ("multi-process", "pipelined"),
        "multi-process (exact)": ("multi-process", "exact"),
        "sb3": ("sb3", "pipelined"),
    }
    assert list(throughput.run_labels(["multi-process"], ["exact"])) == ["multi-process (exact)"]


def test_throughput_sums_each_process_cpu_over_the_steps_after_learning_starts(monkeypatch) -> None:
    """A pipeline's CPU per step: every process's samples read between the summary's two times, then the
    steps/s that CPU allows on the machine's cores, against the ratio the target asks for (synthetic samples)."""
    import importlib

    monkeypatch.syspath_prepend(str(BENCH))
    throughput = importlib.import_module("throughput")
    # Created at t = 0, sampled at 1, 2, 3 s; 0.5 CPU s per wall s, then idle after t = 2.
    series = [(0.0, 0.0), (1.0, 0.5), (2.0, 1.0), (3.0, 1.0)]
    assert throughput.cpu_seconds_between(series, 0.5, 1.5) == pytest.approx(0.5)
    assert throughput.cpu_seconds_between(series, 1.5, 9.0) == pytest.approx(0.25)  # nothing after it ended
    assert throughput.cpu_seconds_between(series, -5.0, 0.0) == 0.0  # nothing before it began
    processes = [{"process": "agent_node", "cpu_s_in_window": 0.3}, {"process": "env_node", "cpu_s_in_window": 0.1}]
    assert throughput.pipeline_cpu_ms_per_step(processes, 200) == pytest.approx(2.0)
    assert [p[throughput.CPU_KEY] for p in processes] == pytest.approx([1.5, 0.5])
    assert throughput.pipeline_cpu_ms_per_step([{"process": "agent_node"}], 200) is None  # no window: no figure
    rows = {
        "in-process": {"steps_per_second_after_learning_starts": 1000.0},
        "composed": {throughput.CPU_KEY: 1.0},
        "multi-process": {throughput.CPU_KEY: 4.0},
    }
    ceilings = throughput.cpu_ceilings(rows, cores=2)
    assert ceilings["composed"]["steps_per_second_at_most"] == pytest.approx(2000.0)
    assert ceilings["composed"]["over_in_process_at_most"] == pytest.approx(2.0)
    assert ceilings["composed"]["target_within_reach"] is True
    assert ceilings["multi-process"]["over_in_process_at_most"] == pytest.approx(0.5)
    assert ceilings["multi-process"]["target_within_reach"] is False
    assert throughput.cpu_ceilings({}, cores=2)["composed"]["target_within_reach"] is None


def test_learning_shielded_agent_runs_its_shield_config_through_the_pipeline(monkeypatch, capsys) -> None:
    """``ifdqn_shielded`` launches ``config/<env>_shield.yaml`` and is refused without a pipeline source."""
    import importlib

    monkeypatch.syspath_prepend(str(BENCH))
    learning = importlib.import_module("learning")
    args = learning.parse_args(["--agents", "ifdqn_shielded", "ifdqn", "--source", "composed", "--envs", "cartpole"])
    assert args.agents == ["ifdqn_shielded", "ifdqn"] and args.steps == {"cartpole": 200_000}
    shielded = learning.RunSpec("cartpole", "ifdqn_shielded", 0, 10, "/tmp/x", False, "composed")
    plain = dataclasses.replace(shielded, agent="ifdqn")
    assert learning.pipeline_config(shielded).name == "cartpole_shield.yaml"
    assert learning.pipeline_config(plain).name == "cartpole.yaml"
    assert learning.parse_args([]).agents == ["dqn", "ifdqn"]  # the shield is not part of the default comparison
    with pytest.raises(SystemExit):
        learning.parse_args(["--agents", "ifdqn_shielded"])  # in-process: the shield is a ROS node
    assert "--source composed or multi-process" in capsys.readouterr().err


def test_robot_sim_pretrained_shield_is_frozen_on_its_fear_pt(monkeypatch, capsys) -> None:
    """The pretrained shield starts from the given fear.pt, takes no snapshots, and needs both options."""
    import importlib

    monkeypatch.syspath_prepend(str(BENCH))
    robot_sim = importlib.import_module("robot_sim")
    shield = robot_sim.pretrained_shield("/runs/phase1/fear.pt", 0.5)
    assert shield["initial_fear_checkpoint"] == "/runs/phase1/fear.pt"
    assert shield["command_fear_model_topic"] != "command_fear_model"  # fear_node's snapshots never reach it
    assert shield["on_threshold"] == 0.5 and shield["off_threshold"] == pytest.approx(0.4)
    with pytest.raises(SystemExit):
        robot_sim.main(["--agents", "if_shielded_pretrained", "--shield-fear", "/runs/phase1/fear.pt"])
    assert "--shield-threshold" in capsys.readouterr().err


def test_robot_sim_progress_counts_reward_per_tick_of_the_last_quarter(monkeypatch, tmp_path) -> None:
    """Reward per 1,000 ticks over the episodes ending after 3/4 of the run: long and short episodes alike."""
    import importlib

    monkeypatch.syspath_prepend(str(BENCH))
    robot_sim = importlib.import_module("robot_sim")
    (tmp_path / "metrics.csv").write_text(
        "step,episode,return,length,catastrophes,cumulative_catastrophes,fear_factor,epsilon\n"
        "600,1,9.0,600,1,1,1.0,0.1\n"  # before the last quarter of 1,000 steps: not counted
        "800,2,4.0,200,1,2,1.0,0.1\n"
        "1000,3,-1.0,200,0,2,1.0,0.1\n"
    )
    assert robot_sim.progress_per_1000_ticks(tmp_path, 1000) == pytest.approx(1000.0 * 3.0 / 400)
    assert robot_sim.progress_per_1000_ticks(tmp_path, 100_000) is None  # no episode ended in the last quarter
