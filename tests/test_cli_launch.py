"""``fear-ros launch`` as a user types it: output folders, --resume, Ctrl-C, bad input in one line, a dead recorder."""

from __future__ import annotations

import csv
import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import psutil
import pytest
import yaml

from fear_ros.config import ConfigError
from fear_ros.run_plan import RunRequest, plan_run

REPO = Path(__file__).resolve().parents[1]
SEEKER = REPO / "config" / "adventure_seeker.yaml"


def fear_ros(*args: str, cwd: Path, env: dict, timeout: float = 240) -> subprocess.CompletedProcess:
    command = [sys.executable, "-m", "fear_ros.cli", *args]
    return subprocess.run(command, capture_output=True, text=True, cwd=cwd, env=env, timeout=timeout)


def seeker_config(tmp_path: Path, **env_node) -> Path:
    """Adventure Seeker with a relative output folder (as shipped) and optional env_node changes."""
    document = yaml.safe_load(SEEKER.read_text())
    document["/**/agent_node"]["ros__parameters"]["output_dir"] = "runs/seeker"
    document["/**/env_node"]["ros__parameters"].update(env_node)
    path = tmp_path / "seeker.yaml"
    path.write_text(yaml.safe_dump(document))
    return path


def one_line_error(result: subprocess.CompletedProcess) -> str:
    assert result.returncode == 2, result.stdout + result.stderr
    assert "Traceback" not in result.stderr, result.stderr
    (line,) = result.stderr.strip().splitlines()
    return line


@pytest.mark.slow
def test_the_same_command_twice_keeps_both_runs(tmp_path, ros_env):
    config = seeker_config(tmp_path)
    first = fear_ros("launch", str(config), "--steps", "30", "--composed", "--no-progress", cwd=tmp_path, env=ros_env)
    assert first.returncode == 0, first.stderr[-2000:]
    trained = (tmp_path / "runs/seeker/agent.pt").read_bytes()
    second = fear_ros("launch", str(config), "--steps", "30", "--composed", "--no-progress", cwd=tmp_path, env=ros_env)
    assert second.returncode == 0, second.stderr[-2000:]
    assert (tmp_path / "runs/seeker/agent.pt").read_bytes() == trained  # the first run is untouched
    numbered = (tmp_path / "runs/seeker_2").resolve()
    assert (numbered / "agent.pt").is_file() and (numbered / "fear.pt").is_file()
    assert f"this one goes to {numbered}" in second.stderr
    assert f"results: {numbered}/summary.json" in second.stdout


def test_an_explicit_out_holding_a_run_needs_resume_or_overwrite(tmp_path):
    out = tmp_path / "run"
    out.mkdir()
    (out / "fear.pt").write_bytes(b"a trained fear model")
    with pytest.raises(ConfigError, match="holds a run already.*--resume.*--overwrite"):
        plan_run(RunRequest(str(SEEKER), str(out)))
    assert plan_run(RunRequest(str(SEEKER), str(out), overwrite=True)).output_dir == out
    with pytest.raises(ConfigError, match="choose one"):
        plan_run(RunRequest(str(SEEKER), str(out), overwrite=True, resume=True))


@pytest.mark.slow
def test_resume_continues_the_run_in_its_folder(tmp_path, ros_env):
    out = tmp_path / "run"
    config = seeker_config(tmp_path, max_episode_steps=40)  # an episode row every 40 steps
    first = fear_ros(
        "launch", str(config), "--steps", "150", "--out", str(out), "--composed", "--no-progress",
        cwd=tmp_path, env=ros_env,
    )  # fmt: skip
    assert first.returncode == 0, first.stderr[-2000:]
    resumed = fear_ros("launch", "--resume", str(out), "--steps", "300", "--no-progress", cwd=tmp_path, env=ros_env)
    assert resumed.returncode == 0, resumed.stderr[-2000:]
    summary = json.loads((out / "summary.json").read_text())
    assert summary["steps"] == 300
    with (out / "metrics.csv").open() as stream:
        steps = [int(row["step"]) for row in csv.DictReader(stream)]
    assert steps == sorted(steps) and len(steps) >= 6 and steps[-1] <= 300  # one run: no jump back to step 0
    params = yaml.safe_load((out / "params.yaml").read_text())
    assert params["/**/fear_node"]["ros__parameters"]["resume"] is True
    assert params["/**/agent_node"]["ros__parameters"]["resume"] is True


def test_unknown_env_id_fails_before_any_node_starts(tmp_path, ros_env):
    result = fear_ros("launch", str(seeker_config(tmp_path, env_id="CartPole-v99")), cwd=tmp_path, env=ros_env)
    line = one_line_error(result)
    assert "env_id" in line and "CartPole-v99" in line and "env_modules" in line
    assert not (tmp_path / "runs").exists()  # nothing was started or written


@pytest.mark.parametrize("where", ["under_a_file", "in_proc"])
def test_an_unwritable_out_is_one_line(tmp_path, ros_env, where):
    (tmp_path / "file").write_text("")
    out = tmp_path / "file" / "run" if where == "under_a_file" else Path("/proc/fear_ros_run")
    result = fear_ros("launch", str(SEEKER), "--out", str(out), cwd=tmp_path, env=ros_env)
    assert "output folder" in one_line_error(result)


def test_a_missing_config_and_an_unknown_key_are_one_line(tmp_path, ros_env):
    assert "no such" in one_line_error(fear_ros("launch", str(tmp_path / "nope.yaml"), cwd=tmp_path, env=ros_env))
    document = yaml.safe_load(SEEKER.read_text())
    document["/**/agent_node"]["ros__parameters"]["total_step"] = 500
    config = tmp_path / "typo.yaml"
    config.write_text(yaml.safe_dump(document))
    assert "did you mean 'total_steps'" in one_line_error(fear_ros("launch", str(config), cwd=tmp_path, env=ros_env))


def wait_for(condition, timeout_s: float = 120.0, what: str = "condition") -> None:
    deadline = time.monotonic() + timeout_s
    while not condition():
        assert time.monotonic() < deadline, f"timed out waiting for {what}"
        time.sleep(0.05)


@pytest.mark.slow
def test_ctrl_c_exits_130_and_says_how_to_resume(tmp_path, ros_env, processes):
    out = tmp_path / "run"
    command = [sys.executable, "-m", "fear_ros.cli", "launch", str(SEEKER), "--steps", "1000000", "--out", str(out)]
    launcher = processes([*command, "--no-progress"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    wait_for(lambda: (out / "metrics.csv").exists() and len((out / "metrics.csv").read_text().splitlines()) > 2,
             what="two episodes")  # fmt: skip
    launcher.send_signal(signal.SIGINT)
    stdout, stderr = launcher.communicate(timeout=60)
    assert launcher.returncode == 128 + signal.SIGINT, stderr[-2000:]
    assert f"fear-ros launch --resume {out}" in stderr
    assert (out / "agent.pt").is_file() and (out / "fear.pt").is_file()  # checkpointed on the way out


@pytest.mark.slow
def test_a_dead_recorder_does_not_stop_training(tmp_path, ros_env, processes):
    out, bag = tmp_path / "run", tmp_path / "bag"
    command = [sys.executable, "-m", "fear_ros.cli", "launch", str(SEEKER), "--steps", "3000", "--out", str(out)]
    command += ["--record", str(bag), "--no-progress"]
    launcher = processes(command, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)

    def recorder() -> psutil.Process | None:
        children = psutil.Process(launcher.pid).children()
        return next((p for p in children if "fear_ros.nodes.recorder_node" in " ".join(p.cmdline())), None)

    wait_for(lambda: (out / "metrics.csv").exists() and recorder() is not None, what="a recording run")
    recorder().kill()
    stdout, stderr = launcher.communicate(timeout=240)
    assert launcher.returncode == 0, stderr[-3000:]
    assert "training goes on WITHOUT recording" in stderr
    assert json.loads((out / "summary.json").read_text())["steps"] == 3000


@pytest.mark.slow
def test_a_corrupt_checkpoint_is_not_respawned_into_a_fresh_start(tmp_path, ros_env):
    out = tmp_path / "run"
    first = fear_ros("launch", str(SEEKER), "--steps", "150", "--out", str(out), "--no-progress", "--composed",
                     cwd=tmp_path, env=ros_env)  # fmt: skip
    assert first.returncode == 0, first.stderr[-2000:]
    checkpoint = out / "agent.pt"
    checkpoint.write_bytes(checkpoint.read_bytes()[:1000])  # truncated, as by a crash mid-write
    corrupt, summary = checkpoint.read_bytes(), (out / "summary.json").read_bytes()
    resumed = fear_ros("launch", "--resume", str(out), "--respawn", "3", "--no-progress", cwd=tmp_path, env=ros_env)
    assert resumed.returncode != 0
    assert "agent_node exited with 2: respawn" not in resumed.stderr  # a load failure is final
    assert checkpoint.read_bytes() == corrupt and (out / "summary.json").read_bytes() == summary


def test_the_experiment_a_resume_continues_has_none_of_this_launchs_additions(tmp_path):
    out = tmp_path / "run"
    plan = plan_run(RunRequest(str(SEEKER), str(out), record=str(tmp_path / "bag"), step_log=True))
    plan.write()
    launched = yaml.safe_load(plan.params_path.read_text())["/**/env_node"]["ros__parameters"]
    assert launched["wait_for_subscribers"] == 3 and launched["step_log_path"]  # the recorder is waited for
    (out / "agent.pt").write_bytes(b"stands for a checkpoint")
    resumed = plan_run(RunRequest(None, str(out), resume=True))  # no --record this time
    env = resumed.experiment.env_node
    assert env.wait_for_subscribers == 2 and env.step_log_path == ""  # else env_node would wait forever
    assert [spec.executable for spec in resumed.nodes] == ["env_node", "fear_node", "agent_node"]
