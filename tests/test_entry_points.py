"""Every shipped config through the entry points users have: ``fear-ros launch`` as processes and ``--composed``.

(The launch file's leg of the matrix is in tests/test_launch_file.py, which has the launch stand-ins.)
Each run is the real command in a subprocess, a few dozen steps, checked for the node set the plan
names (every node logs under its own name), that the agent reached its steps, and for real-time
configs that fewer than 5 % of the control ticks were stale.
"""

from __future__ import annotations

import json
import re
import shlex
import subprocess
import sys
from pathlib import Path

import pytest

from fear_ros import cli
from fear_ros.run_plan import NODE_ENTRY_POINTS, RunRequest, plan_run

pytestmark = pytest.mark.slow  # make test-fast skips this module

REPO = Path(__file__).resolve().parents[1]
CONFIGS = sorted((REPO / "config").glob("*.yaml"))
#: Real-time configs tick at 10 Hz of sim time, as shipped (real_time_factor 1): 6 s of ticks. The ticks
#: before the first scan count as waiting, not stale, so 60 are enough for the stale-share check.
REALTIME_STEPS = 60
STEPS = dict.fromkeys(
    ("robot_sim.yaml", "robot_sim_shield.yaml", "robot_sim_observe.yaml", "robot_sim_fleet.yaml"), REALTIME_STEPS
)
DEFAULT_STEPS = 40
RUN_TIMEOUT_S = 240
#: Upper bound on the share of stale ticks in a real-time run.
MAX_STALE_SHARE = 0.05
#: rclpy's console format: ``[INFO] [1734.5] [robot1.env_node]: ...``.
LOGGER = re.compile(r"\[(?:INFO|WARN|ERROR|DEBUG)\] \[[0-9.]+\] \[([\w.]+)\]")
#: shield_node's last line: ``[robot1.shield_node]: 57 decisions (filter): 50 passed, ...``.
SHIELD_DECISIONS = re.compile(r"\[([\w.]*shield_node)\]: [0-9]+ decisions \((?:filter|observe|stop_only)\): ")


def steps_for(config: Path) -> int:
    return STEPS.get(config.name, DEFAULT_STEPS)


def expected_loggers(config: Path, out: Path) -> set[str]:
    """The logger names of the nodes the plan starts (``robot1.env_node`` in a namespace)."""
    plan = plan_run(RunRequest(str(config), str(out)))
    return {
        ".".join(part for part in (spec.namespace.strip("/").replace("/", "."), spec.executable) if part)
        for spec in plan.nodes
    }


def check_run(config: Path, out: Path, output: str) -> dict:
    summary = json.loads((out / "summary.json").read_text())
    if summary.get("mode") == "observe":  # no agent: fear_node ticked --steps times and learnt from the fresh ones
        assert summary["observe_ticks"] == steps_for(config) and summary["command_fear"], summary
        assert 0 < summary["steps"] <= steps_for(config), output[-3000:]
        return summary
    assert summary["steps"] == steps_for(config), output[-3000:]
    if summary.get("ticks"):  # real-time mode
        assert summary["stale_ticks"] / summary["ticks"] < MAX_STALE_SHARE, summary
    return summary


@pytest.mark.parametrize("composed", [False, True], ids=["processes", "composed"])
@pytest.mark.parametrize("config", CONFIGS, ids=[c.stem for c in CONFIGS])
def test_fear_ros_launch_runs_every_shipped_config(config, composed, tmp_path, ros_env):
    out = tmp_path / "run"
    expected = expected_loggers(config, out)
    command = [sys.executable, "-m", "fear_ros.cli", "launch", str(config), "--steps", str(steps_for(config))]
    command += ["--out", str(out), "--no-progress", *(["--composed"] if composed else [])]
    result = subprocess.run(command, capture_output=True, text=True, env=ros_env, timeout=RUN_TIMEOUT_S, cwd=tmp_path)
    output = result.stdout + result.stderr
    assert result.returncode == 0, output[-3000:]
    started = {name for name in LOGGER.findall(output) if name.endswith("_node")}
    assert started == expected, output[-3000:]
    # Every shield says at the end what it did (it logged nothing on the way out before).
    shields = {name for name in expected if name.endswith("shield_node")}
    assert set(SHIELD_DECISIONS.findall(output)) == shields, output[-3000:]
    check_run(config, out, output)
    assert f"results: {out}/summary.json" in result.stdout


def ros2_run_command(line: str) -> list[str]:
    """What ``ros2 run fear_ros <executable> ARGS`` executes: the executable's console script, with ARGS."""
    ros2, run, package, executable, *args = shlex.split(line)
    assert (ros2, run, package) == ("ros2", "run", "fear_ros"), line
    return [sys.executable, "-m", NODE_ENTRY_POINTS[executable].split(":")[0], *args]


def plan_only(config: Path, out: Path, capsys, *options: str) -> list[str]:
    """``fear-ros launch CONFIG --out OUT --plan-only``'s ros2 run lines (exit code 0 checked)."""
    assert cli.main(["launch", str(config), "--out", str(out), "--plan-only", *options]) == 0
    return capsys.readouterr().out.splitlines()


@pytest.mark.parametrize("config", CONFIGS, ids=[c.stem for c in CONFIGS])
def test_plan_only_prints_a_ros2_run_line_per_planned_node(config, tmp_path, capsys):
    out = tmp_path / "run"
    lines = plan_only(config, out, capsys)
    plan = plan_run(RunRequest(str(config), str(out), overwrite=True))
    assert [ros2_run_command(line)[2:] for line in lines] == [[spec.module, *spec.ros_args()] for spec in plan.nodes]
    assert all(path.is_file() for path in plan.files)  # written: the lines' --params-file paths exist
    assert not any((out / name).exists() for name in ("summary.json", "agent.pt", "fear.pt"))  # nothing ran


@pytest.mark.parametrize("option", [["--composed"], ["--respawn"]])
def test_plan_only_refuses_what_only_a_launcher_does(option, tmp_path, capsys):
    assert cli.main(["launch", str(CONFIGS[0]), "--out", str(tmp_path / "run"), "--plan-only", *option]) == 2
    assert "--plan-only prints the nodes' ros2 run commands" in capsys.readouterr().err
    assert not (tmp_path / "run").exists()


def test_the_shield_config_runs_from_its_ros2_run_lines(tmp_path, capsys, processes):
    """The shipped config/robot_sim_shield.yaml leaves the shield's state to the plan: --plan-only writes it
    into the run's parameter file, and the nodes started by hand, one ros2 run line each, run the experiment."""
    config, out = REPO / "config" / "robot_sim_shield.yaml", tmp_path / "run"
    lines = plan_only(config, out, capsys, "--steps", str(steps_for(config)))
    started = {shlex.split(line)[3]: processes(ros2_run_command(line)) for line in lines}
    assert set(started) == {"robot_sim_node", "fear_node", "shield_node", "agent_node"}
    assert started["agent_node"].wait(timeout=RUN_TIMEOUT_S) == 0
    assert all(process.poll() is None for name, process in started.items() if name != "agent_node"), "a node died"
    summary = check_run(config, out, "")
    assert summary["source"] == "ros2 run"
