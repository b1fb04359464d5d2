"""Node parameters come from the config dataclasses; a bad value stops start-up naming its range."""

import subprocess
import sys

import pytest
import rclpy

from fear_ros.config import ConfigError


@pytest.fixture
def ros_args(request):
    rclpy.init(args=["test", "--ros-args", *request.param])
    yield
    rclpy.try_shutdown()


@pytest.mark.parametrize("ros_args", [["-p", "gamma:=1.5"]], indirect=True)
def test_out_of_range_value_is_rejected_with_its_range(ros_args):
    from fear_ros.nodes.agent_node import AgentNode

    with pytest.raises(ConfigError, match=r"'gamma'.*allowed range \[0.0, 1.0\]"):
        AgentNode()


@pytest.mark.parametrize("ros_args", [["-p", "buffer_policy:=lifo"]], indirect=True)
def test_unknown_choice_is_rejected(ros_args):
    from fear_ros.nodes.fear_node import FearNode

    with pytest.raises(ConfigError, match=r"'buffer_policy' = 'lifo' is not one of \['fifo', 'reservoir'\]"):
        FearNode()


@pytest.mark.parametrize("ros_args", [["-p", "fear_radius:=7", "-p", "fear_factor:=3.5"]], indirect=True)
def test_descriptors_carry_help_and_range(ros_args):
    from fear_ros.nodes.fear_node import FearNode

    node = FearNode()
    descriptor = node.describe_parameter("fear_radius")
    assert "k_r" in descriptor.description and descriptor.read_only
    assert (descriptor.integer_range[0].from_value, descriptor.integer_range[0].to_value) == (1, 100_000)
    assert node.config.fear_radius == 7
    node.destroy_node()


def test_node_process_exits_with_a_clear_message():
    result = subprocess.run(
        [sys.executable, "-m", "fear_ros.nodes.fear_node", "--ros-args", "-p", "fear_radius:=0"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert result.returncode == 2
    assert "fear_radius" in result.stderr and "allowed range" in result.stderr
