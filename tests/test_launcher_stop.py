"""How ``fear-ros launch`` stops the node processes it started (``fear_ros.launcher.stop_processes``).

A node still starting up hears the launcher's SIGINT even when the launcher itself was started with SIGINT
ignored (an ignored signal survives exec: ``nohup``, a script's ``fear-ros launch … &``); a node hung on the
way out prints every thread's stack (faulthandler, in :func:`fear_ros.nodes.node_main.run_nodes`) before the
launcher kills it, so that the hang says where it was; a process without that handler is killed without it.
"""

from __future__ import annotations

import signal
import subprocess
import sys
import time
from pathlib import Path

from fear_ros.launcher import start_node, stop_processes

#: A node process still importing: it has not installed its own SIGINT handler yet.
STARTING_NODE = "import pathlib, sys, time; pathlib.Path(sys.argv[1]).touch(); time.sleep(60)"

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


def stop_once_ready(name: str, node: subprocess.Popen, ready: Path, grace_s: float, output: Path | None = None):
    """Wait until ``node`` touched ``ready``, then stop it as the launcher does; it never outlives the test."""
    try:
        deadline = time.monotonic() + 60
        while not ready.exists():
            assert node.poll() is None and time.monotonic() < deadline, output.read_text() if output else ""
            time.sleep(0.05)
        return stop_processes({name: node}, grace_s=grace_s)
    finally:
        node.kill()
        node.wait()


def test_a_starting_node_hears_sigint_when_the_launcher_was_started_with_it_ignored(tmp_path):
    ready = tmp_path / "ready"
    previous = signal.signal(signal.SIGINT, signal.SIG_IGN)  # as this process would be under nohup
    try:
        node = start_node([sys.executable, "-c", STARTING_NODE, str(ready)])
    finally:
        signal.signal(signal.SIGINT, previous)
    codes = stop_once_ready("starting_node", node, ready, grace_s=20.0)
    assert codes == {"starting_node": -signal.SIGINT}  # Python's KeyboardInterrupt, not the kill after the grace


def test_a_node_hung_on_the_way_out_prints_its_stacks_before_the_launcher_kills_it(tmp_path, ros_env, capfd):
    script, ready, node_stderr = tmp_path / "hung_node.py", tmp_path / "ready", tmp_path / "stderr.txt"
    script.write_text(HUNG_NODE)
    with node_stderr.open("w") as stderr:
        node = subprocess.Popen([sys.executable, str(script), str(ready)], env=ros_env, stderr=stderr)
    codes = stop_once_ready("hung_node", node, ready, grace_s=2.0, output=node_stderr)
    assert codes == {"hung_node": -signal.SIGKILL}
    assert "hung_node did not stop within 2 s of SIGINT: its stacks follow" in capfd.readouterr().err
    stacks = node_stderr.read_text()
    assert "stuck_in_close" in stacks and "in close" in stacks, stacks  # where it hung, and on which call


def test_a_process_that_cannot_dump_its_stacks_is_killed_without_the_dump_signal(tmp_path, capfd):
    ready = tmp_path / "ready"
    deaf = "import signal; signal.signal(signal.SIGINT, signal.SIG_IGN); " + STARTING_NODE  # no faulthandler
    node = start_node([sys.executable, "-c", deaf, str(ready)])
    codes = stop_once_ready("deaf_node", node, ready, grace_s=1.0)
    assert codes == {"deaf_node": -signal.SIGKILL}  # not -SIGUSR1: the dump signal would have killed it first
    assert "deaf_node did not stop within 1 s of SIGINT: killed" in capfd.readouterr().err
