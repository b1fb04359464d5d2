"""Nodes started as ``ros2 run`` starts them say what they wait for, when learning starts, how it goes
and where their results went (fear_ros.nodes.run_log)."""

from __future__ import annotations

import os
import re
import signal
import sys
from pathlib import Path

import pytest
import yaml

from fear_ros.config import ConfigError
from fear_ros.nodes.run_log import PROGRESS_INTERVAL_ENV, format_values, progress_interval_s, resolved_paths

CONFIG_DIR = Path(__file__).resolve().parents[1] / "config"


def node_command(name: str, params: Path) -> list[str]:
    return [sys.executable, "-m", f"fear_ros.nodes.{name}", "--ros-args", "--params-file", str(params)]


def shipped_config(tmp_path: Path, name: str, **agent_overrides) -> Path:
    """A shipped experiment writing into ``tmp_path/out``, with agent_node overrides."""
    document = yaml.safe_load((CONFIG_DIR / f"{name}.yaml").read_text())
    for section in ("/**/fear_node", "/**/agent_node"):
        document[section]["ros__parameters"]["output_dir"] = str(tmp_path / "out")
    document["/**/agent_node"]["ros__parameters"].update(agent_overrides)
    path = tmp_path / f"{name}.yaml"
    path.write_text(yaml.safe_dump(document))
    return path


def test_format_values():
    assert format_values({"step": "10/50", "episodes": 2, "recent return": None}) == (
        "step 10/50, episodes 2, recent return -"
    )


def test_progress_interval(monkeypatch):
    monkeypatch.delenv(PROGRESS_INTERVAL_ENV, raising=False)
    assert progress_interval_s() == 10.0
    monkeypatch.setenv(PROGRESS_INTERVAL_ENV, "0.5")
    assert progress_interval_s() == 0.5
    for bad in ("0", "-1", "soon"):
        monkeypatch.setenv(PROGRESS_INTERVAL_ENV, bad)
        with pytest.raises(ConfigError, match=PROGRESS_INTERVAL_ENV):
            progress_interval_s()


def test_resolved_paths_are_absolute_and_only_existing(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    Path("summary.json").write_text("{}")
    assert resolved_paths(["summary.json", "agent.pt"]) == [str(tmp_path.resolve() / "summary.json")]


@pytest.mark.slow
def test_fear_node_alone_says_it_waits_for_records(tmp_path, watched):
    fear_node = watched(node_command("fear_node", shipped_config(tmp_path, "cartpole")))
    fear_node.wait_for(r"\[fear_node\]: waiting for env_info on \['/env_info'\], then the records on step_record")


@pytest.mark.slow
def test_realtime_agent_says_which_sensors_it_waits_for(tmp_path, watched):
    agent = watched(node_command("agent_node", shipped_config(tmp_path, "robot_sim")))
    line = agent.wait_for(r"\[agent_node\]: real time: ticking at 10.0 Hz on /clock \(use_sim_time\); waiting for")
    assert "['/scan', '/odom', '/bumper', '/reward']" in line.string and "commands on /cmd_vel" in line.string


@pytest.mark.slow
def test_cartpole_pipeline_nodes_report_start_learning_progress_and_results(tmp_path, watched):
    params = shipped_config(tmp_path, "cartpole", total_steps=400, learning_starts=100, checkpoint_interval=0)
    env = dict(os.environ, **{PROGRESS_INTERVAL_ENV: "0.2"})
    fear_node = watched(node_command("fear_node", params), env=env)
    env_node = watched(node_command("env_node", params), env=env)
    agent = watched(node_command("agent_node", params), env=env)
    agent.wait_for(r"waiting for env_info on \['/env_info'\]")
    env_node.wait_for(r"waiting for 2 subscriber\(s\) on /step_record before the first reset")
    agent.wait_for(r"learning started: Q update 1 at step 100 ")
    fear_node.wait_for(r"learning started: fear update 1 at step \d+ \(D_D \d+, D_S \d+\)")
    final = agent.wait_for(r"finished step 400/400: \d+ episodes, \d+ catastrophes; results: (.*)$")
    assert agent.wait(timeout_s=60) == 0
    out = (tmp_path / "out").resolve()
    named = final.group(1).split(", ")
    assert named == [str(out / name) for name in ("summary.json", "metrics.csv", "curves.png", "agent.pt")]
    assert all(Path(path).is_file() for path in named)
    assert re.search(r"\[agent_node\]: progress: step \d+/400, episodes \d+, catastrophes \d+, λ_t ", agent.output)
    assert re.search(r"\[env_node\]: progress: steps \d+, episodes \d+, catastrophes \d+", env_node.output)
    fear_node.proc.send_signal(signal.SIGINT)  # fear_node runs until stopped
    files = re.escape(f"{out / 'fear.pt'}, {out / 'danger_log.bin'}")
    fear_node.wait_for(rf"stopped at step 400 with D_D \d+; results: {files}$")
    for node in (env_node, fear_node, agent):
        assert "unknown parameter" not in node.output, "the shipped config holds only declared parameters"
    assert re.search(r"\[fear_node\]: progress: step \d+, catastrophes \d+, D_D \d+, D_S \d+", fear_node.output)
