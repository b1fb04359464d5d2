"""A node that cannot resume writes nothing: the checkpoint it could not read is left byte-for-byte.

Issue 11: a truncated agent.pt with ``resume: true`` used to end in a fresh step-0 agent.pt,
summary.json and curves.png written over the run on the way out (and fear_node the same with
fear.pt), so the next resume started from scratch. The nodes run here as ``ros2 run`` starts them
(``python -m fear_ros.nodes.<node> --ros-args --params-file ...``), next to a real env_node whose
``env_info`` is what makes a node build its learner and apply the checkpoint; exit code 2 is what
tells ``fear-ros launch --respawn`` not to turn the failure into a fresh start.
"""

from __future__ import annotations

import hashlib
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml

from fear_ros.core.checkpoint import AGENT_CHECKPOINT, AGENT_FORMAT, FEAR_CHECKPOINT, save_checkpoint
from fear_ros.core.danger_log import DANGER_LOG, DangerLog

pytestmark = pytest.mark.slow  # make test-fast skips this module

CONFIG = Path(__file__).resolve().parents[1] / "config" / "adventure_seeker.yaml"
#: Files a node writes on the way out; none may appear after a failed resume.
RESULT_FILES = ("summary.json", "curves.png", "metrics.csv", AGENT_CHECKPOINT, FEAR_CHECKPOINT)
FATAL_EXIT = 2


def sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def resume_params(tmp_path: Path, out: Path, **agent: object) -> Path:
    """The shipped Adventure Seeker file with both learners resuming from ``out``."""
    document = yaml.safe_load(CONFIG.read_text())
    for node in ("fear_node", "agent_node"):
        document[f"/**/{node}"]["ros__parameters"].update(output_dir=str(out), resume=True)
    document["/**/agent_node"]["ros__parameters"].update(agent)
    path = tmp_path / "params.yaml"
    path.write_text(yaml.safe_dump(document))
    return path


def truncated_checkpoint(path: Path, payload: dict) -> None:
    """A real checkpoint cut in half, as a kill during a copy or a full disk leaves one."""
    save_checkpoint(path, payload)
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])


def danger_log_with_torn_tail(out: Path) -> Path:
    """A valid danger log (Adventure Seeker states) whose last entry was cut short by a kill."""
    log = DangerLog(out / DANGER_LOG, (1,), "float32")
    log.open(keep_existing=False)
    log.append(np.full((5, 1), 0.99, np.float32))
    log.close()
    with log.path.open("ab") as stream:
        stream.write(b"DE\x05\x00")  # half an entry header
    return log.path


def run_beside_env_node(processes, node: str, params: Path) -> subprocess.CompletedProcess:
    """Run ``node`` as ``ros2 run`` does, with an env_node publishing env_info; return its result."""
    ros_args = ["--ros-args", "--params-file", str(params)]
    processes([sys.executable, "-m", "fear_ros.nodes.env_node", *ros_args], stdout=subprocess.DEVNULL)
    command = [sys.executable, "-m", f"fear_ros.nodes.{node}", *ros_args]
    proc = processes(command, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    # Before the fix the node stayed in its spin loop after a failed load only until the error
    # propagated; either way it exits by itself, so a hang is a failure, not a wait.
    stdout, stderr = proc.communicate(timeout=180)
    return subprocess.CompletedProcess(command, proc.returncode, stdout, stderr)


def assert_wrote_nothing(out: Path, kept: dict[Path, str], result: subprocess.CompletedProcess) -> None:
    assert result.returncode == FATAL_EXIT, result.stderr[-3000:]
    assert "fatal" in result.stderr, result.stderr[-3000:]
    for path, digest in kept.items():
        assert sha256(path) == digest, f"{path.name} was modified by the failed resume"
    appeared = [name for name in RESULT_FILES if (out / name).exists() and out / name not in kept]
    assert not appeared, f"a node that failed to load wrote {appeared}"


@pytest.mark.timeout(240)
def test_agent_node_with_a_truncated_agent_pt_exits_2_and_writes_nothing(tmp_path, processes):
    out = tmp_path / "run"
    out.mkdir()
    checkpoint = out / AGENT_CHECKPOINT
    truncated_checkpoint(checkpoint, {"format": AGENT_FORMAT, "step": 1500, "weights": np.zeros(4096).tolist()})
    digest = sha256(checkpoint)
    result = run_beside_env_node(processes, "agent_node", resume_params(tmp_path, out))
    assert_wrote_nothing(out, {checkpoint: digest}, result)


@pytest.mark.timeout(240)
def test_agent_node_with_an_agent_pt_of_another_network_exits_2_and_writes_nothing(tmp_path, processes):
    """A readable agent.pt that does not fit (other hidden sizes) fails only when applied, after env_info."""
    out = tmp_path / "run"
    trained = subprocess.run(
        [sys.executable, "-m", "fear_ros.train", "--config", str(CONFIG), "--steps", "40", "--out", str(out)]
        + ["--no-progress"],
        capture_output=True,
        text=True,
        timeout=180,
    )
    assert trained.returncode == 0, trained.stderr[-3000:]
    for name in ("summary.json", "curves.png", "metrics.csv", FEAR_CHECKPOINT, DANGER_LOG):
        (out / name).unlink(missing_ok=True)  # only agent.pt is under test
    checkpoint = out / AGENT_CHECKPOINT
    digest = sha256(checkpoint)
    params = resume_params(tmp_path, out, hidden_sizes=[64])
    result = run_beside_env_node(processes, "agent_node", params)
    assert_wrote_nothing(out, {checkpoint: digest}, result)


@pytest.mark.timeout(240)
def test_fear_node_with_a_truncated_fear_pt_keeps_it_and_its_danger_log(tmp_path, processes):
    out = tmp_path / "run"
    out.mkdir()
    checkpoint = out / FEAR_CHECKPOINT
    truncated_checkpoint(checkpoint, {"format": "fear_ros.fear/1", "step": 1500, "weights": np.zeros(4096).tolist()})
    log = danger_log_with_torn_tail(out)
    kept = {checkpoint: sha256(checkpoint), log: sha256(log)}
    result = run_beside_env_node(processes, "fear_node", resume_params(tmp_path, out))
    assert_wrote_nothing(out, kept, result)


@pytest.mark.timeout(240)
def test_fear_node_with_a_foreign_danger_log_exits_2_and_writes_no_fear_pt(tmp_path, processes):
    out = tmp_path / "run"
    out.mkdir()
    log = out / DANGER_LOG
    log.write_bytes(b"not a danger log at all" * 10)
    result = run_beside_env_node(processes, "fear_node", resume_params(tmp_path, out))
    assert_wrote_nothing(out, {log: sha256(log)}, result)
