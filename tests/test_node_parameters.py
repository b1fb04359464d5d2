"""Node parameters come from the config dataclasses; a bad value stops start-up naming its range."""

import subprocess
import sys
from pathlib import Path

import pytest
import rclpy
import yaml

from fear_ros.config import ConfigError
from fear_ros.nodes.node_main import missing_params_files
from fear_ros.nodes.parameters import unknown_parameter_warnings

CONFIG_DIR = Path(__file__).resolve().parents[1] / "config"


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


@pytest.mark.parametrize(
    ("ros_args", "expected"),
    [([], []), (["-p", "steer_rates:=[0.5, 1.0]"], [0.5, 1.0])],
    indirect=["ros_args"],
)
def test_an_empty_list_default_is_declared_with_its_annotated_item_type(ros_args, expected):
    """``steer_rates: list[float] = []``: rclpy alone would guess a byte array and refuse a float list."""
    from rclpy.node import Node

    from fear_ros.config import ShieldNodeOptions
    from fear_ros.nodes.parameters import declare_config

    node = Node("shield_node")
    assert declare_config(node, ShieldNodeOptions).steer_rates == expected
    node.destroy_node()


@pytest.mark.parametrize("ros_args", [["-p", "steer_rates:=['left']"]], indirect=True)
def test_an_empty_list_default_still_refuses_the_wrong_item_type(ros_args):
    from rclpy.node import Node

    from fear_ros.config import ShieldNodeOptions
    from fear_ros.nodes.parameters import declare_config

    with pytest.raises(ConfigError, match="'steer_rates' must be of type list"):
        declare_config(Node("shield_node"), ShieldNodeOptions)


@pytest.fixture
def empty_scale_factors_file(tmp_path):
    path = tmp_path / "params.yaml"
    path.write_text(yaml.safe_dump({"/**/shield_node": {"ros__parameters": {"scale_factors": []}}}))
    return str(path)


@pytest.mark.parametrize("given", ["params-file", "-p"])
def test_an_empty_list_given_replaces_a_non_empty_default(given, empty_scale_factors_file):
    """rcl hands ``[]`` on as a parameter with no value; the node must not fall back to the default."""
    from rclpy.node import Node

    from fear_ros.config import ShieldNodeOptions
    from fear_ros.nodes.parameters import declare_config

    source = ["--params-file", empty_scale_factors_file] if given == "params-file" else ["-p", "scale_factors:=[]"]
    rclpy.init(args=["test", "--ros-args", *source])
    try:
        node = Node("shield_node")
        assert declare_config(node, ShieldNodeOptions).scale_factors == []
        node.destroy_node()
    finally:
        rclpy.try_shutdown()


@pytest.mark.parametrize("ros_args", [["-p", "on_threshold:=[]"]], indirect=True)
def test_an_empty_list_for_a_scalar_is_rejected_not_replaced_by_the_default(ros_args):
    from rclpy.node import Node

    from fear_ros.config import ShieldNodeOptions
    from fear_ros.nodes.parameters import declare_config

    with pytest.raises(ConfigError, match="'on_threshold' is given no value"):
        declare_config(Node("shield_node"), ShieldNodeOptions)


@pytest.mark.parametrize("ros_args", [["-p", "record_sources:=[]"]], indirect=True)
def test_a_list_that_needs_items_refuses_an_empty_one(ros_args):
    from fear_ros.nodes.fear_node import FearNode

    with pytest.raises(ConfigError, match="'record_sources' must list at least one item"):
        FearNode()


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


@pytest.mark.slow
def test_node_process_exits_with_a_clear_message():
    result = subprocess.run(
        [sys.executable, "-m", "fear_ros.nodes.fear_node", "--ros-args", "-p", "fear_radius:=0"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert result.returncode == 2
    assert "fear_radius" in result.stderr and "allowed range" in result.stderr


def test_unknown_names_are_warned_with_the_closest_declared_one():
    declared = ["total_steps", "gamma", "use_sim_time", "learning_rate"]
    given = ["total_step", "gamma", "use_sim_time", "nonsense", "seed", "qos_overrides./action.publisher.depth"]
    assert unknown_parameter_warnings(given, declared) == [
        "unknown parameter 'nonsense' (ignored)",
        "unknown parameter 'total_step' (ignored); did you mean 'total_steps'?",
    ]


@pytest.mark.slow
def test_node_process_warns_about_unknown_parameters(tmp_path, watched):
    document = yaml.safe_load((CONFIG_DIR / "cartpole.yaml").read_text())
    document["/**/agent_node"]["ros__parameters"].update(total_step=500, output_dir=str(tmp_path))
    params = tmp_path / "params.yaml"
    params.write_text(yaml.safe_dump(document))
    command = [sys.executable, "-m", "fear_ros.nodes.agent_node", "--ros-args", "--params-file", str(params)]
    agent = watched([*command, "-p", "nonsense:=1"])
    agent.wait_for(r"\[agent_node\]: unknown parameter 'total_step' \(ignored\); did you mean 'total_steps'\?")
    agent.wait_for(r"\[agent_node\]: unknown parameter 'nonsense' \(ignored\)$")


def test_missing_params_files_are_found_among_ros_arguments(tmp_path):
    present = tmp_path / "params.yaml"
    present.write_text("{}")
    args = ["node", "--params-file", "x", "--ros-args", "--params-file", str(present), "--params-file", "gone.yaml"]
    assert missing_params_files(args) == ["gone.yaml"]
    assert missing_params_files([*args[:3], "--ros-args", "-p", "a:=1", "--", "--params-file", "y"]) == []


@pytest.mark.slow
def test_missing_params_file_is_one_line_and_exit_code_2(tmp_path):
    missing = tmp_path / "nowhere.yaml"
    result = subprocess.run(
        [sys.executable, "-m", "fear_ros.nodes.agent_node", "--ros-args", "--params-file", str(missing)],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert result.returncode == 2
    assert result.stderr.strip().splitlines() == [f"[fear_ros] fatal: parameter file not found: {missing}"]
