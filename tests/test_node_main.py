"""The main every node runs: its executor (EventsExecutor by default, the classic one on request or when needed)
and its ``--help``."""

from __future__ import annotations

import dataclasses
import importlib
import subprocess
import sys

import pytest
import rclpy
from rclpy.executors import SingleThreadedExecutor

from fear_ros.config import ConfigError
from fear_ros.config.reference import NODE_PARAMETERS, node_help
from fear_ros.nodes.node_main import EXECUTOR_ENV, FearRosNode, executable_name, make_executor, program_arguments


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


@pytest.mark.parametrize(
    "argv, own",
    [
        (["agent_node", "--help"], ["--help"]),
        (["agent_node", "--ros-args", "-p", "x:=1", "--", "-h"], ["-h"]),
        (["agent_node", "--ros-args", "--params-file", "--help"], []),  # inside --ros-args: rcl's, not ours
    ],
)
def test_program_arguments_are_those_outside_ros_args(argv, own):
    assert program_arguments(argv) == own


def test_every_node_class_is_named_as_its_executable_and_its_help_lists_every_parameter():
    from fear_ros.run_plan import NODE_ENTRY_POINTS

    for executable, entry in NODE_ENTRY_POINTS.items():
        module, name = entry.split(":")
        assert executable_name(getattr(importlib.import_module(module), name)) == executable
        text = node_help(executable)
        assert text.startswith(f"usage: ros2 run fear_ros {executable} --ros-args --params-file FILE")
        for cls in NODE_PARAMETERS[executable]:
            assert all(f"\n  {field.name}: " in text for field in dataclasses.fields(cls)), cls


def test_a_node_asked_for_help_prints_it_and_starts_nothing():
    done = subprocess.run(
        [sys.executable, "-m", "fear_ros.nodes.wander_node", "--help"], capture_output=True, text=True, timeout=60
    )
    assert done.returncode == 0, done.stderr
    assert done.stdout.startswith("usage: ros2 run fear_ros wander_node")
    assert "  command_topic: 'cmd_vel'" in done.stdout
    assert "[INFO]" not in done.stdout + done.stderr  # no node was created


STUCK_TEARDOWN = """
import sys, threading
from fear_ros.nodes.node_main import FearRosNode, run_nodes

class StuckTeardownNode(FearRosNode):
    def __init__(self):
        super().__init__("stuck_teardown_node")
        self.finished = True  # the spin loop ends at once

    def close(self):
        print("results written", flush=True)

    def destroy_node(self):
        if "--stuck" in sys.argv:
            threading.Event().wait()  # never returns, as rclpy's destroy_node once did
        super().destroy_node()

sys.exit(run_nodes([StuckTeardownNode], sys.argv))
"""


@pytest.mark.parametrize("stuck", [True, False], ids=["stuck", "clean"])
def test_a_teardown_that_hangs_after_the_results_are_written_ends_the_process_with_its_code(stuck):
    """rclpy's destroy_node once never returned after a finished run: the launcher killed the node after its
    grace and reported the run failed. Once every node is closed, the teardown has a deadline of its own."""
    command = [sys.executable, "-c", STUCK_TEARDOWN, *(["--stuck"] if stuck else [])]
    done = subprocess.run(command, capture_output=True, text=True, timeout=60)
    assert done.returncode == 0, done.stderr
    assert done.stdout.count("results written") == 1
    assert ("teardown did not finish" in done.stderr) == stuck, done.stderr
