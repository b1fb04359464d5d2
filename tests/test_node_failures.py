"""Node failures under ``fear-ros launch --respawn``: each node SIGKILLed once, the run still completes.

fear_node dies first: the agent keeps training on its last replica (late syncs, reported) and
resynchronises when the respawned fear node publishes again. Then env_node dies: its successor
starts a new episode and no transition spans the two. Then agent_node dies: its successor resumes
from agent.pt (counters included), the env node notices the new agent and starts it a fresh episode. At the end every
danger state the fear nodes logged is in D_D and the agent reached ``total_steps``.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import psutil
import pytest
import rclpy
import yaml
from diagnostic_msgs.msg import DiagnosticArray

from fear_ros import topics
from fear_ros.core.checkpoint import FEAR_CHECKPOINT, FEAR_FORMAT, load_checkpoint
from fear_ros.core.danger_log import DANGER_LOG, DangerLog
from fear_ros.nodes.diagnostics import status_values
from fear_ros.qos import DIAGNOSTICS_QOS

pytestmark = pytest.mark.slow  # make test-fast skips this module

CONFIG = Path(__file__).resolve().parents[1] / "config" / "adventure_seeker.yaml"
TOTAL_STEPS = 7000
CHECKPOINT_INTERVAL = 500


def failure_config(tmp_path: Path) -> Path:
    document = yaml.safe_load(CONFIG.read_text())
    document["/**/agent_node"]["ros__parameters"].update(
        total_steps=TOTAL_STEPS, checkpoint_interval=CHECKPOINT_INTERVAL, snapshot_timeout_s=1.0
    )
    document["/**/fear_node"]["ros__parameters"].update(fear_checkpoint_interval=500)
    path = tmp_path / "failures.yaml"
    path.write_text(yaml.safe_dump(document))
    return path


class Watcher:
    """The nodes' latest diagnostics values, by status name."""

    def __init__(self) -> None:
        self.node = rclpy.create_node("failure_watcher")
        self.values: dict[str, dict[str, str]] = {}
        self.node.create_subscription(DiagnosticArray, topics.DIAGNOSTICS, self._on_diagnostics, DIAGNOSTICS_QOS)

    def _on_diagnostics(self, msg: DiagnosticArray) -> None:
        for status in msg.status:
            self.values[status.name] = status_values(status)

    def agent_step(self) -> int:
        return int(self.values.get("fear_ros/agent_node", {}).get("step", 0))

    def wait_until(self, condition, timeout_s: float, what: str) -> None:
        deadline = time.monotonic() + timeout_s
        while not condition():
            assert time.monotonic() < deadline, f"timed out waiting for {what}; last diagnostics {self.values}"
            rclpy.spin_once(self.node, timeout_sec=0.1)


def node_process(launcher: psutil.Process, module: str) -> psutil.Process:
    matches = [p for p in launcher.children() if f"fear_ros.nodes.{module}" in " ".join(p.cmdline())]
    assert len(matches) == 1, f"{module}: {matches}"
    return matches[0]


@pytest.mark.timeout(420)
def test_respawn_survives_each_node_being_killed(tmp_path, processes):
    out = tmp_path / "out"
    command = [sys.executable, "-m", "fear_ros.cli", "launch", str(failure_config(tmp_path))]
    command += ["--out", str(out), "--respawn", "3", "--no-progress"]
    # The launcher's output goes to a file, not an unread pipe (64 KB of node logs would block the
    # nodes), and a failure shows it: a timeout with no diagnostics at all said nothing about why.
    launcher_log = tmp_path / "launcher.log"
    with launcher_log.open("wb") as output:
        launcher = processes(command, stdout=output, stderr=subprocess.STDOUT, env=dict(os.environ))
    tree = psutil.Process(launcher.pid)
    rclpy.init()
    watcher = None
    try:
        watcher = Watcher()
        watcher.wait_until(lambda: watcher.agent_step() > 800, 120, "the agent to pass step 800")
        node_process(tree, "fear_node").send_signal(signal.SIGKILL)
        killed_at = watcher.agent_step()
        watcher.wait_until(lambda: watcher.agent_step() > killed_at + 300, 120, "training without fear_node")
        agent = watcher.values["fear_ros/agent_node"]
        assert int(agent["late_syncs"]) >= 1, "the silent fear node is reported"
        watcher.wait_until(
            lambda: int(watcher.values["fear_ros/agent_node"]["fear_resyncs"]) >= 1, 120, "the replica to resync"
        )
        resynced_at = watcher.agent_step()

        node_process(tree, "env_node").send_signal(signal.SIGKILL)
        killed_at = watcher.agent_step()
        watcher.wait_until(lambda: watcher.agent_step() > killed_at + 300, 120, "training on a respawned env node")

        # The agent is killed only once an agent.pt holds the resync (checkpoints every CHECKPOINT_INTERVAL
        # steps): counters after the last checkpoint die with a SIGKILLed agent, by design. And well before
        # the end: diagnostics come every 0.5 s, which at ~400 steps/s is 200 steps, so a run that finishes
        # within 100 steps of the kill step may never be seen past it.
        next_checkpoint = (resynced_at // CHECKPOINT_INTERVAL + 1) * CHECKPOINT_INTERVAL
        kill_after = min(max(3200, next_checkpoint + 100), TOTAL_STEPS - 1000)
        watcher.wait_until(lambda: watcher.agent_step() > kill_after, 120, f"the agent to pass step {kill_after}")
        node_process(tree, "agent_node").send_signal(signal.SIGKILL)
        watcher.wait_until(
            lambda: int(watcher.values.get("fear_ros/env_node", {}).get("agent_restarts", 0)) >= 1,
            120,
            "the env node to greet the respawned agent",
        )
    except AssertionError as err:
        raise AssertionError(f"{err}\n--- launcher output ---\n{launcher_log.read_text()[-4000:]}") from None
    finally:
        if watcher is not None:
            watcher.node.destroy_node()
        rclpy.try_shutdown()
    launcher.wait(timeout=240)
    log = launcher_log.read_text()
    assert launcher.returncode == 0, log[-3000:]
    for name in ("fear_node", "env_node", "agent_node"):
        assert f"{name} exited with -9: respawn 1/3" in log
    summary = json.loads((out / "summary.json").read_text())
    assert summary["steps"] == TOTAL_STEPS and not summary["interrupted"]
    # The respawned agent continued the first one's counters (from agent.pt), so the summary still
    # reports the fear node's death.
    assert summary["late_syncs"] >= 1 and summary["fear_resyncs"] >= 1, summary
    # Nothing the fear nodes logged before their deaths is missing from the final danger buffer.
    logged = DangerLog(out / DANGER_LOG, (1,), "float32").read()
    assert logged, "catastrophes were labelled"
    buffers = load_checkpoint(out / FEAR_CHECKPOINT, FEAR_FORMAT)["fear"]["buffers"]
    danger = np.concatenate([buffers["danger"]["states"], buffers["danger_holdout"]["states"]])
    held = {tuple(row) for row in np.asarray(danger)}
    assert all(tuple(row) in held for row in np.concatenate(logged))


def test_a_killed_launcher_takes_its_nodes_with_it(tmp_path, processes):
    """SIGKILL (a timeout, the OOM killer) leaves the launcher no time to stop its nodes: each node must end
    on its own, not train on as an orphan that publishes into the next run's graph."""
    command = [sys.executable, "-m", "fear_ros.cli", "launch", str(CONFIG), "--steps", "1000000"]
    command += ["--out", str(tmp_path / "run"), "--no-progress"]
    launcher = processes(command, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=False)
    parent = psutil.Process(launcher.pid)
    deadline = time.monotonic() + 120

    def started_nodes() -> list[psutil.Process]:  # exec'd: their command line is the node's
        return [child for child in parent.children() if "fear_ros.nodes" in " ".join(child.cmdline())]

    while len(started_nodes()) < 3:
        assert launcher.poll() is None and time.monotonic() < deadline, "the launcher did not start its nodes"
        time.sleep(0.05)
    nodes = started_nodes()
    launcher.kill()
    launcher.wait(timeout=10)
    deadline = time.monotonic() + 60
    alive = nodes
    while alive and time.monotonic() < deadline:
        alive = [node for node in alive if node.is_running() and node.status() != psutil.STATUS_ZOMBIE]
        time.sleep(0.1)
    assert not alive, f"nodes outlived their launcher: {[node.cmdline()[-3:] for node in alive]}"
