"""The three nodes end to end: identical learning to the in-process trainer, clean stops, short runs."""

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import psutil
import pytest

from fear_ros.config import load_experiment
from fear_ros.core.buffers import stored_states
from fear_ros.core.checkpoint import AGENT_CHECKPOINT, FEAR_CHECKPOINT, load_checkpoint
from fear_ros.core.trainer import Trainer
from fear_ros.launcher import STOP_GRACE_S, launch
from fear_ros.run_plan import RunRequest
from tests.configs import CONFIG_DIR, config_copy, small_atari_config

pytestmark = pytest.mark.slow  # make test-fast skips this module


def small_config(tmp_path: Path, name: str, **agent_overrides) -> Path:
    """A copy of a shipped experiment with a smaller budget (sections keyed as in the shipped files)."""
    return config_copy(tmp_path, name, {"/**/agent_node": agent_overrides})


@pytest.mark.parametrize("composed", [False, True], ids=["multi-process", "composed"])
def test_pipeline_learns_exactly_like_the_reference_trainer(tmp_path, composed):
    """Deterministic design: same config and seed give identical per-episode metrics (fear_sync exact)."""
    config_path = small_config(tmp_path, "adventure_seeker", total_steps=2500, checkpoint_interval=0, fear_sync="exact")
    reference = Trainer(load_experiment(config_path), tmp_path / "trainer").run(progress=False)
    summary = launch(RunRequest(str(config_path), str(tmp_path / "pipeline"), composed=composed), progress=False)
    assert reference["catastrophes"] >= 3, "the budget should include catastrophes to compare"
    assert (tmp_path / "pipeline" / "metrics.csv").read_text() == (tmp_path / "trainer" / "metrics.csv").read_text()
    for key in ("steps", "episodes", "catastrophes", "catastrophes_last_half", "mean_return_last_quarter"):
        assert summary[key] == reference[key], key
    assert summary["lost_records"] == 0 and summary["stale_syncs"] == summary["late_syncs"] == 0
    assert summary["source"] == ("composed" if composed else "multi-process")
    assert summary["learning_started_unix_s"] < summary["last_step_unix_s"] <= time.time()
    for name in ("summary.json", "curves.png", AGENT_CHECKPOINT, FEAR_CHECKPOINT, "params.yaml"):
        assert (tmp_path / "pipeline" / name).stat().st_size > 0


def test_atari_pipeline_short_run(tmp_path):
    """Frames as sensor_msgs/Image, CNN fear snapshots of 1.7M parameters, through separate processes."""
    config_path = small_atari_config(tmp_path, "freeway", 150)
    summary = launch(RunRequest(str(config_path), str(tmp_path / "out")), progress=False)
    assert summary["steps"] == 150 and summary["q_updates"] > 0 and summary["stale_syncs"] == 0
    fear = load_checkpoint(tmp_path / "out" / FEAR_CHECKPOINT)
    assert stored_states(fear["fear"]["buffers"]["safe"]).shape[1:] == (4, 84, 84)


def wait_for_episode_ending_after(metrics_path: Path, step: int, timeout_s: float) -> bool:
    """Poll metrics.csv until an episode ending beyond env step ``step`` is recorded."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if metrics_path.exists():
            rows = metrics_path.read_text().splitlines()[1:]
            if any(int(row.split(",")[0]) > step for row in rows if row.count(",") >= 1):
                return True
        time.sleep(0.2)
    return False


#: A stop on SIGINT / SIGTERM must end every node within this (the launcher kills after STOP_GRACE_S).
STOPPED_WITHIN_S = 15.0


@pytest.mark.parametrize("stop_signal", [signal.SIGTERM, signal.SIGINT], ids=["SIGTERM", "SIGINT"])
def test_signal_stops_every_node_quickly_and_leaves_loadable_checkpoints(tmp_path, processes, stop_signal):
    out = tmp_path / "out"
    launcher = processes(
        [
            sys.executable,
            "-m",
            "fear_ros.cli",
            "launch",
            str(CONFIG_DIR / "adventure_seeker.yaml"),
            "--steps",
            "1000000",
            "--out",
            str(out),
            "--no-progress",
        ],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        env=dict(os.environ),
    )
    tree = psutil.Process(launcher.pid)
    # Stop only once it has trained a while (there is a danger buffer worth keeping): a fixed sleep
    # was too short on a loaded CI machine, where the agent had not taken a step after 3 s.
    assert wait_for_episode_ending_after(out / "metrics.csv", step=300, timeout_s=120), "no episode ended in time"
    children = tree.children(recursive=True)
    nodes = [c for c in children if "fear_ros.nodes" in " ".join(c.cmdline())]
    assert len(nodes) == 3
    started = time.monotonic()
    launcher.send_signal(stop_signal)
    _, running = psutil.wait_procs(nodes, timeout=STOP_GRACE_S + 10)
    nodes_stopped_s = time.monotonic() - started
    launcher.wait(timeout=STOP_GRACE_S + 10)  # then it writes the summary and the plot
    _, still_alive = psutil.wait_procs(children, timeout=10)
    # Well inside the launcher's grace (after which it kills): every node stopped on the signal itself.
    # Quiet, this takes 2-4 s; at load 13 on 2 cores 11 s were seen. The launcher's own summary and plot
    # afterwards are not part of it (under load its matplotlib import alone took seconds).
    said = launcher.stderr.read().decode(errors="replace")[-3000:] if launcher.stderr else ""
    assert not running and nodes_stopped_s < STOPPED_WITHIN_S, (nodes_stopped_s, running, said)
    assert not still_alive, f"orphans: {still_alive}"
    agent = load_checkpoint(out / AGENT_CHECKPOINT)
    fear = load_checkpoint(out / FEAR_CHECKPOINT)
    assert agent["step"] > 100 and fear["step"] > 100  # the fear node may be a record or two behind
    assert fear["fear"]["buffers"]["safe"]["size"] > 0
    # and the reference trainer can resume from what the pipeline left
    config = load_experiment(CONFIG_DIR / "adventure_seeker.yaml")
    trainer = Trainer(config, tmp_path / "resumed")
    trainer.resume(out)
    assert trainer.step == agent["step"]
