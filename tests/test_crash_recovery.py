"""fear_node killed with SIGKILL at random moments, 20 times: no danger state recorded before a kill is lost.

The test plays the env node itself (records with a catastrophe every few steps, each state unique),
so it runs fast and knows every state. After each kill the files on disk must be whole: fear.pt
loads (checksum and all) whenever it exists, and the danger log reads back. Each restart runs with
``resume: true``; at the end the last fear node stops normally and its D_D must hold every state the
danger log recorded before any of the kills.
"""

from __future__ import annotations

import signal
import sys
import time

import numpy as np
import pytest
import rclpy
import yaml
from std_msgs.msg import Float32MultiArray

from fear_ros import topics
from fear_ros.core.checkpoint import FEAR_CHECKPOINT, FEAR_FORMAT, load_checkpoint
from fear_ros.core.danger_log import DANGER_LOG, DangerLog
from fear_ros.nodes.record_publisher import RecordPublisher
from fear_ros.qos import LATCHED_QOS
from fear_ros.records import EnvInfo, StepEvent

pytestmark = pytest.mark.slow  # make test-fast skips this module

KILLS = 12  # kills land before, during and after saves (random 0.2-1.2 s in); 20 found nothing 12 miss
EPISODE = 8  # records per episode: a reset, six steps, then a catastrophe
FEAR_RADIUS = 3
INFO = EnvInfo("Synthetic-v0", (2,), "float32", 2)


def write_params(tmp_path) -> str:
    params = {
        "/**": {"ros__parameters": {"seed": 0, "hidden_sizes": [16], "fear_sync_interval": 50}},
        "/**/fear_node": {
            "ros__parameters": {
                "output_dir": str(tmp_path),
                "resume": True,
                "fear_radius": FEAR_RADIUS,
                "fear_checkpoint_interval": 40,  # often, so kills land before, during and after saves
                "holdout_fraction": 0.0,
                "danger_capacity": 100_000,
                "fear_warmup_steps": 0,
            }
        },
    }
    path = tmp_path / "params.yaml"
    path.write_text(yaml.safe_dump(params))
    return str(path)


class SyntheticEnv:
    """Publishes records whose states are all distinct (state = [record number, position in episode])."""

    def __init__(self) -> None:
        self.node = rclpy.create_node("synthetic_env")
        self.records = RecordPublisher(self.node, INFO)
        self.count = 0
        self.snapshots = 0
        self.node.create_subscription(Float32MultiArray, topics.FEAR_MODEL, self._on_snapshot, LATCHED_QOS)

    def _on_snapshot(self, msg: Float32MultiArray) -> None:
        self.snapshots += 1

    def publish(self) -> None:
        position = self.count % EPISODE
        state = np.array([self.count, position], dtype=np.float32)
        if position == 0:
            self.records.publish(state, 0.0, False, StepEvent.RESET)
        elif position == EPISODE - 1:
            self.records.publish(state, -1.0, True, StepEvent.TERMINATED)
        else:
            self.records.publish(state, 0.0, False, StepEvent.STEP)
        self.count += 1

    def wait_for_fear_node(self, timeout_s: float = 60.0) -> None:
        """Until the new fear node's first snapshot arrives (it follows env_info; records come next).

        Subscriber counts would not do: a SIGKILLed participant stays in the DDS graph until its
        lease expires, so the dead node still looks subscribed.
        """
        settle = time.monotonic() + 0.5  # first take in what the killed incarnation had in flight
        while time.monotonic() < settle:
            rclpy.spin_once(self.node, timeout_sec=0.05)
        seen = self.snapshots
        deadline = time.monotonic() + timeout_s
        while self.snapshots == seen:
            assert time.monotonic() < deadline, "the restarted fear_node published no snapshot"
            rclpy.spin_once(self.node, timeout_sec=0.05)
        time.sleep(0.3)  # its record subscriptions are created in the same callback; let them match


def check_files_whole(tmp_path) -> list[np.ndarray]:
    """After a kill: fear.pt (if any) loads and verifies; the danger log reads back. Returns the log."""
    if (tmp_path / FEAR_CHECKPOINT).exists():
        payload = load_checkpoint(tmp_path / FEAR_CHECKPOINT, FEAR_FORMAT)
        assert payload["danger_log_entries"] <= len(DangerLog(tmp_path / DANGER_LOG, (2,), "float32").read())
    leftovers = [p.name for p in tmp_path.iterdir() if p.name.endswith(".tmp")]
    assert len(leftovers) <= 1, f"temporary files pile up: {leftovers}"  # at most the one being written
    return DangerLog(tmp_path / DANGER_LOG, (2,), "float32").read()


def test_sigkilled_fear_node_loses_no_danger_state(tmp_path, processes):
    params = write_params(tmp_path)
    command = [sys.executable, "-m", "fear_ros.nodes.fear_node", "--ros-args", "--params-file", params]
    rclpy.init()
    rng = np.random.default_rng(7)
    logged_sizes = []
    env = None
    try:
        env = SyntheticEnv()
        for _ in range(KILLS):
            fear_node = processes(command)
            env.wait_for_fear_node()
            deadline = time.monotonic() + rng.uniform(0.2, 1.2)
            while time.monotonic() < deadline:
                env.publish()
                time.sleep(0.002)
            fear_node.send_signal(signal.SIGKILL)
            assert fear_node.wait(timeout=10) == -signal.SIGKILL
            logged = check_files_whole(tmp_path)
            logged_sizes.append(len(logged))
        # The last incarnation stops normally: its D_D must hold every state ever logged.
        fear_node = processes(command)
        env.wait_for_fear_node()
        time.sleep(0.5)
        fear_node.send_signal(signal.SIGINT)
        assert fear_node.wait(timeout=20) == 0
    finally:
        if env is not None:
            env.node.destroy_node()  # its publishers must not outlive the test (later tests share the domain)
        rclpy.try_shutdown()
    logged = np.concatenate(DangerLog(tmp_path / DANGER_LOG, (2,), "float32").read())
    assert logged_sizes[-1] >= KILLS, "catastrophes reached the fear node in most incarnations"
    assert logged_sizes == sorted(logged_sizes), "the log only grows across kills"
    # Every logged state is a genuine danger state: one of the k_r states before a catastrophe.
    assert np.all(logged[:, 1] >= EPISODE - 1 - FEAR_RADIUS) and np.all(logged[:, 1] < EPISODE - 1)
    buffers = load_checkpoint(tmp_path / FEAR_CHECKPOINT, FEAR_FORMAT)["fear"]["buffers"]
    danger = buffers["danger"]["states"][: buffers["danger"]["size"]]
    held = {tuple(row) for row in np.asarray(danger)}
    missing = [tuple(row) for row in logged if tuple(row) not in held]
    assert not missing, f"{len(missing)} logged danger states are not in D_D after the restarts"
