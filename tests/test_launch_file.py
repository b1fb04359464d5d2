"""launch/fear_pipeline.launch.py, checked without a ROS 2 install.

``launch`` and ``launch_ros`` are not installable here, so the file is checked twice: statically
(it compiles, names the executables setup.py installs) and by running ``generate_launch_description``
against tiny stand-ins for ``launch``, ``launch_ros`` and ``ament_index_python.packages`` that only
record what they are given.
"""

from __future__ import annotations

import ast
import importlib.util
import sys
import types
from pathlib import Path

import pytest
import yaml

REPO = Path(__file__).resolve().parents[1]
LAUNCH_FILE = REPO / "launch" / "fear_pipeline.launch.py"
NODE_EXECUTABLES = {"env_node", "fear_node", "agent_node"}


def node_console_scripts() -> dict[str, str]:
    """``name -> module`` of setup.py's console scripts that are nodes (read from the AST, not run)."""
    scripts = {}
    for node in ast.walk(ast.parse((REPO / "setup.py").read_text())):
        if isinstance(node, ast.Dict):
            for key, value in zip(node.keys, node.values, strict=True):
                if isinstance(key, ast.Constant) and key.value == "console_scripts":
                    for entry in ast.literal_eval(value):
                        name, target = (part.strip() for part in entry.split("="))
                        scripts[name] = target.split(":")[0]
    return {name: module for name, module in scripts.items() if module.startswith("fear_ros.nodes.")}


# --- static checks ---------------------------------------------------------------------------------


def test_launch_file_compiles_and_defines_generate_launch_description():
    source = LAUNCH_FILE.read_text()
    compile(source, str(LAUNCH_FILE), "exec")
    functions = {n.name for n in ast.parse(source).body if isinstance(n, ast.FunctionDef)}
    assert "generate_launch_description" in functions


def test_launch_file_names_exactly_the_node_executables_of_setup_py():
    tree = ast.parse(LAUNCH_FILE.read_text())
    declared = [
        ast.literal_eval(n.value)
        for n in tree.body
        if isinstance(n, ast.Assign) and any(getattr(t, "id", None) == "NODE_EXECUTABLES" for t in n.targets)
    ]
    assert declared, "launch file defines no NODE_EXECUTABLES"
    assert set(declared[0]) == set(node_console_scripts()) == NODE_EXECUTABLES


# --- stand-ins for launch / launch_ros / ament_index_python -----------------------------------------


class Recorded:
    """Any launch entity: keeps its constructor arguments."""

    def __init__(self, *args, **kwargs):
        self.args, self.kwargs = args, kwargs


class LaunchDescription(Recorded):
    @property
    def entities(self):
        return list(self.args[0])


class DeclareLaunchArgument(Recorded):
    @property
    def name(self):
        return self.args[0]


class LaunchConfiguration(Recorded):
    def perform(self, context):
        return context.launch_configurations[self.args[0]]


class Node(Recorded):
    pass


class OpaqueFunction(Recorded):
    pass


class RegisterEventHandler(Recorded):
    pass


class OnProcessExit(Recorded):
    pass


class Shutdown(Recorded):
    pass


def stub_modules(share_directory: Path) -> dict[str, types.ModuleType]:
    def module(name: str, **attributes) -> types.ModuleType:
        mod = types.ModuleType(name)
        mod.__dict__.update(attributes)
        return mod

    def get_package_share_directory(package: str) -> str:
        assert package == "fear_ros"
        return str(share_directory)

    return {
        "launch": module("launch", LaunchDescription=LaunchDescription),
        "launch.actions": module(
            "launch.actions",
            DeclareLaunchArgument=DeclareLaunchArgument,
            OpaqueFunction=OpaqueFunction,
            RegisterEventHandler=RegisterEventHandler,
            Shutdown=Shutdown,
        ),
        "launch.event_handlers": module("launch.event_handlers", OnProcessExit=OnProcessExit),
        "launch.substitutions": module("launch.substitutions", LaunchConfiguration=LaunchConfiguration),
        "launch_ros": module("launch_ros"),
        "launch_ros.actions": module("launch_ros.actions", Node=Node),
        "ament_index_python": module("ament_index_python"),
        "ament_index_python.packages": module(
            "ament_index_python.packages", get_package_share_directory=get_package_share_directory
        ),
    }


@pytest.fixture
def launch_file(monkeypatch):
    """The launch file as a module, imported against the stand-ins; the checkout plays the share dir."""
    for name, module in stub_modules(REPO).items():
        monkeypatch.setitem(sys.modules, name, module)
    spec = importlib.util.spec_from_file_location("fear_pipeline_launch", LAUNCH_FILE)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def run_launch(launch_file, **arguments):
    """Declared defaults, overridden like ``ros2 launch ... name:=value``; returns (declared, actions)."""
    description = launch_file.generate_launch_description()
    declared = {e.name: e.kwargs["default_value"] for e in description.entities if isinstance(e, DeclareLaunchArgument)}
    unknown = set(arguments) - set(declared)
    assert not unknown, f"not launch arguments: {unknown}"
    context = types.SimpleNamespace(launch_configurations={**declared, **arguments})
    actions = []
    for entity in description.entities:
        if isinstance(entity, OpaqueFunction):
            actions += entity.kwargs["function"](context)
    return declared, actions


def nodes_by_executable(actions) -> dict[str, Node]:
    nodes = [a for a in actions if isinstance(a, Node)]
    by_name = {n.kwargs["executable"]: n for n in nodes}
    assert len(by_name) == len(nodes), "an executable is launched twice"
    return by_name


def overrides(node: Node) -> dict:
    """The parameter dict that follows the parameter file (empty when there is none)."""
    parameters = node.kwargs["parameters"]
    return parameters[1] if len(parameters) > 1 else {}


# --- the description it builds -----------------------------------------------------------------------


def test_default_config_is_the_installed_adventure_seeker_file(launch_file):
    declared, _ = run_launch(launch_file)
    assert {"config", "namespace", "output_dir"} <= set(declared)
    config = Path(declared["config"])
    assert config == REPO / "config" / "adventure_seeker.yaml"
    assert config.is_file()
    assert declared["namespace"] == ""


def test_three_nodes_of_fear_ros_with_the_parameter_file_and_one_output_dir(launch_file):
    declared, actions = run_launch(launch_file)
    nodes = nodes_by_executable(actions)
    assert set(nodes) == NODE_EXECUTABLES == set(node_console_scripts())
    expected_dir = str((Path.cwd() / "runs" / "adventure_seeker").resolve())
    for name, node in nodes.items():
        kwargs = node.kwargs
        assert kwargs["package"] == "fear_ros"
        assert kwargs["name"] == name  # the parameter file's sections are /**/<name>
        assert isinstance(kwargs["namespace"], LaunchConfiguration) and kwargs["namespace"].args == ("namespace",)
        assert kwargs["output"] == "screen"
        assert kwargs["parameters"][0] == declared["config"]
    assert overrides(nodes["fear_node"])["output_dir"] == expected_dir
    assert overrides(nodes["agent_node"])["output_dir"] == expected_dir
    assert "output_dir" not in overrides(nodes["env_node"])  # env_node declares no such parameter


def test_any_node_exit_shuts_the_launch_down_agent_included(launch_file):
    _, actions = run_launch(launch_file)
    nodes = nodes_by_executable(actions)
    handlers = [a.args[0] for a in actions if isinstance(a, RegisterEventHandler)]
    assert all(isinstance(h, OnProcessExit) for h in handlers)
    targets = {id(h.kwargs["target_action"]): h for h in handlers}
    for node in nodes.values():
        handler = targets[id(node)]
        assert any(isinstance(action, Shutdown) for action in handler.kwargs["on_exit"])


def test_overrides_reach_the_nodes_typed(launch_file, tmp_path):
    _, actions = run_launch(launch_file, output_dir=str(tmp_path), seed="3", fear_factor="0", total_steps="500")
    nodes = nodes_by_executable(actions)
    agent = overrides(nodes["agent_node"])
    assert agent["output_dir"] == overrides(nodes["fear_node"])["output_dir"] == str(tmp_path)
    assert agent["fear_factor"] == 0.0 and isinstance(agent["fear_factor"], float)  # a float parameter
    assert agent["total_steps"] == 500 and isinstance(agent["total_steps"], int)
    assert {overrides(n)["seed"] for n in nodes.values()} == {3}
    assert "fear_factor" not in overrides(nodes["fear_node"])


def test_output_dir_follows_the_chosen_config(launch_file, tmp_path):
    config = tmp_path / "mine.yaml"
    config.write_text(yaml.safe_dump({"/**/agent_node": {"ros__parameters": {"output_dir": str(tmp_path / "out")}}}))
    _, actions = run_launch(launch_file, config=str(config))
    nodes = nodes_by_executable(actions)
    assert overrides(nodes["fear_node"])["output_dir"] == str(tmp_path / "out")
    assert all(n.kwargs["parameters"][0] == str(config) for n in nodes.values())


def test_bad_arguments_stop_the_launch_with_a_message(launch_file, tmp_path):
    with pytest.raises(RuntimeError, match="is not a file"):
        run_launch(launch_file, config=str(tmp_path / "missing.yaml"))
    with pytest.raises(RuntimeError, match="fear_factor:=lots is not a float"):
        run_launch(launch_file, fear_factor="lots")
