"""The shape every node runs in: the executor it spins (EventsExecutor by default, the classic one on request
or when needed), and a node hung on the way out leaving its stacks before the launcher kills it."""

from __future__ import annotations

import signal
import subprocess
import sys
import time

import pytest
import rclpy
from rclpy.executors import SingleThreadedExecutor

from fear_ros.config import ConfigError
from fear_ros.nodes.node_main import EXECUTOR_ENV, FearRosNode, make_executor


class PlainNode(FearRosNode):
    def __init__(self) -> None:
        super().__init__("plain_node")


class InfoNode(FearRosNode):
    needs_message_info = True

    def __init__(self) -> None:
        super().__init__("info_node")


@pytest.fixture
def ros():
    rclpy.init()
    yield
    rclpy.try_shutdown()


def test_events_by_default_single_on_request_or_for_a_node_that_needs_message_info(ros, monkeypatch):
    node, info_node = PlainNode(), InfoNode()
    try:
        monkeypatch.delenv(EXECUTOR_ENV, raising=False)
        assert not isinstance(make_executor([node]), SingleThreadedExecutor)
        assert isinstance(make_executor([node, info_node]), SingleThreadedExecutor)
        monkeypatch.setenv(EXECUTOR_ENV, "single")
        assert isinstance(make_executor([node]), SingleThreadedExecutor)
        monkeypatch.setenv(EXECUTOR_ENV, "multi")
        with pytest.raises(ConfigError, match=EXECUTOR_ENV):
            make_executor([node])
    finally:
        node.destroy_node()
        info_node.destroy_node()


HUNG_NODE = """
import sys, time
from pathlib import Path
from fear_ros.nodes.node_main import FearRosNode, run_nodes

class HungOnTheWayOut(FearRosNode):
    def __init__(self):
        super().__init__("hung_node")
        Path(sys.argv[1]).touch()  # spinning from here on

    def close(self):
        stuck_in_close()

def stuck_in_close():
    while True:
        time.sleep(0.05)

raise SystemExit(run_nodes([HungOnTheWayOut], ["hung_node"]))
"""


def test_a_node_hung_on_the_way_out_prints_its_stacks_before_the_launcher_kills_it(tmp_path, ros_env, capfd):
    from fear_ros.launcher import stop_processes

    script, ready, node_stderr = tmp_path / "hung_node.py", tmp_path / "ready", tmp_path / "stderr.txt"
    script.write_text(HUNG_NODE)
    with node_stderr.open("w") as stderr:
        node = subprocess.Popen([sys.executable, str(script), str(ready)], env=ros_env, stderr=stderr)
    try:
        deadline = time.monotonic() + 60
        while not ready.exists():
            assert node.poll() is None and time.monotonic() < deadline, node_stderr.read_text()
            time.sleep(0.05)
        codes = stop_processes({"hung_node": node}, grace_s=2.0)
    finally:
        node.kill()
        node.wait()
    assert codes == {"hung_node": -signal.SIGKILL}
    assert "hung_node did not stop within 2 s of SIGINT: its stacks follow" in capfd.readouterr().err
    stacks = node_stderr.read_text()
    assert "stuck_in_close" in stacks and "in close" in stacks, stacks  # where it hung, and on which call
