"""Every shipped config through the entry points users have: ``fear-ros launch`` as processes and ``--composed``.

(The launch file's leg of the matrix is in tests/test_launch_file.py, which has the launch stand-ins.)
Each run is the real command in a subprocess, a few dozen steps, checked for the node set the plan
names (every node logs under its own name), that the agent reached its steps, and for real-time
configs that fewer than 5 % of the control ticks were stale.
"""

from __future__ import annotations

import json
import re
import subprocess
import sys
from pathlib import Path

import pytest

from fear_ros.run_plan import RunRequest, plan_run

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
    check_run(config, out, output)
    assert f"results: {out}/summary.json" in result.stdout
