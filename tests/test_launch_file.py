"""launch/fear_pipeline.launch.py, checked without a ROS 2 install.

``launch`` and ``launch_ros`` are not installable here, so the file is checked twice: statically
(it compiles, names the executables setup.py installs) and by running ``generate_launch_description``
against tiny stand-ins for ``launch``, ``launch_ros`` and ``ament_index_python.packages`` that only
record what they are given.
"""

from __future__ import annotations

import ast
import importlib.util
import json
import sys
import types
from pathlib import Path

import pytest
import yaml

REPO = Path(__file__).resolve().parents[1]
LAUNCH_FILE = REPO / "launch" / "fear_pipeline.launch.py"
#: The pipeline's nodes for a lockstep config; setup.py has more (robot_sim_node, the recorder).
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


def test_launch_file_starts_the_run_plan_and_nothing_of_its_own():
    """The node set is decided by fear_ros.run_plan, never by a list of the launch file's own."""
    source = LAUNCH_FILE.read_text()
    assert "plan_run(" in source and "spec.executable" in source
    assert "NODE_EXECUTABLES" not in source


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


class LogInfo(Recorded):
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
            LogInfo=LogInfo,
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


def params_of(node: Node) -> dict:
    """The one parameter file a node is started with, parsed."""
    (path,) = node.kwargs["parameters"]
    return yaml.safe_load(Path(path).read_text())


def section(document: dict, name: str) -> dict:
    return document[name]["ros__parameters"]


# --- the description it builds -----------------------------------------------------------------------


@pytest.fixture(autouse=True)
def in_tmp_path(tmp_path, monkeypatch):
    """Relative output folders (the configs' runs/<exp>) land in a temporary directory."""
    monkeypatch.chdir(tmp_path)


def test_default_config_is_the_installed_adventure_seeker_file(launch_file, tmp_path):
    declared, actions = run_launch(launch_file)
    assert {"config", "namespace", "output_dir", "resume"} <= set(declared)
    assert declared["config"] == declared["namespace"] == ""
    document = params_of(nodes_by_executable(actions)["env_node"])
    assert section(document, "/**/env_node")["env_id"] == "fear_ros/AdventureSeeker-v0"


def test_resume_without_config_continues_the_runs_own_experiment(launch_file, tmp_path):
    out = tmp_path / "cartpole_run"
    run_launch(launch_file, config=str(REPO / "config" / "cartpole.yaml"), output_dir=str(out))
    (out / "agent.pt").write_bytes(b"stands for a checkpoint")  # the folder now holds a run
    _, actions = run_launch(launch_file, output_dir=str(out), resume="true", total_steps="50000")
    agent = section(params_of(nodes_by_executable(actions)["agent_node"]), "/**/agent_node")
    env = section(params_of(nodes_by_executable(actions)["env_node"]), "/**/env_node")
    assert env["env_id"] == "CartPole-v0" and agent["resume"] is True and agent["total_steps"] == 50000


def test_three_nodes_of_fear_ros_on_the_run_parameter_file(launch_file, tmp_path):
    _, actions = run_launch(launch_file)
    nodes = nodes_by_executable(actions)
    assert set(nodes) == NODE_EXECUTABLES <= set(node_console_scripts())
    run_dir = tmp_path / "runs" / "adventure_seeker"  # the config's output_dir, relative to the cwd
    for name, node in nodes.items():
        kwargs = node.kwargs
        assert kwargs["package"] == "fear_ros"
        assert kwargs["name"] == name  # the parameter file's sections are /**/<name>
        assert kwargs["namespace"] == ""
        assert kwargs["output"] == "screen"
        assert kwargs["parameters"] == [str(run_dir / "params.yaml")]
    document = params_of(nodes["agent_node"])
    config = yaml.safe_load((REPO / "config" / "adventure_seeker.yaml").read_text())
    for key, body in config.items():  # everything else the config sets is passed on unchanged
        for name, value in body["ros__parameters"].items():
            if name != "output_dir":
                assert section(document, key)[name] == value, (key, name)
    assert section(document, "/**/agent_node")["output_dir"] == str(run_dir)
    assert section(document, "/**/fear_node")["output_dir"] == str(run_dir)  # results share one folder
    assert "output_dir" not in section(document, "/**/env_node")  # env_node declares no such parameter


def test_the_plans_notes_are_logged_before_the_nodes_start(launch_file, tmp_path):
    """What fear-ros launch prints, e.g. that a folder holding a run is not written over but numbered."""
    config = str(REPO / "config" / "cartpole.yaml")
    (tmp_path / "runs" / "cartpole").mkdir(parents=True)
    (tmp_path / "runs" / "cartpole" / "agent.pt").write_bytes(b"stands for a checkpoint")
    _, actions = run_launch(launch_file, config=config)
    first_node = next(i for i, action in enumerate(actions) if isinstance(action, Node))
    notes = [action.kwargs["msg"] for action in actions[:first_node] if isinstance(action, LogInfo)]
    numbered = tmp_path / "runs" / "cartpole_2"
    assert f"[fear_ros] runs/cartpole holds a run already: this one goes to {numbered}" in notes
    assert not any(isinstance(action, LogInfo) for action in actions[first_node:])
    assert section(params_of(nodes_by_executable(actions)["agent_node"]), "/**/agent_node")["output_dir"] == str(
        numbered
    )


def test_any_node_exit_shuts_the_launch_down_agent_included(launch_file):
    _, actions = run_launch(launch_file)
    nodes = nodes_by_executable(actions)
    handlers = [a.args[0] for a in actions if isinstance(a, RegisterEventHandler)]
    assert all(isinstance(h, OnProcessExit) for h in handlers)
    targets = {id(h.kwargs["target_action"]): h for h in handlers}
    for node in nodes.values():
        handler = targets[id(node)]
        assert any(isinstance(action, Shutdown) for action in handler.kwargs["on_exit"])


def test_overrides_are_written_typed_into_the_node_sections(launch_file, tmp_path):
    out = tmp_path / "dqn"
    _, actions = run_launch(launch_file, output_dir=str(out), seed="3", fear_factor="0", total_steps="500")
    document = params_of(nodes_by_executable(actions)["agent_node"])
    agent = section(document, "/**/agent_node")
    assert agent["output_dir"] == section(document, "/**/fear_node")["output_dir"] == str(out)
    assert agent["fear_factor"] == 0.0 and isinstance(agent["fear_factor"], float)  # a float parameter
    assert agent["total_steps"] == 500 and isinstance(agent["total_steps"], int)
    assert section(document, "/**")["seed"] == 3
    assert (out / "params.yaml").is_file()


def test_plain_node_sections_are_made_namespace_proof(launch_file, tmp_path):
    config = tmp_path / "mine.yaml"
    config.write_text(
        yaml.safe_dump({"agent_node": {"ros__parameters": {"output_dir": str(tmp_path / "out"), "gamma": 0.9}}})
    )
    _, actions = run_launch(launch_file, config=str(config))
    document = params_of(nodes_by_executable(actions)["fear_node"])
    assert "agent_node" not in document
    assert section(document, "/**/agent_node")["gamma"] == 0.9
    assert section(document, "/**/fear_node")["output_dir"] == str(tmp_path / "out")


def test_bad_arguments_stop_the_launch_with_a_message(launch_file, tmp_path):
    with pytest.raises(RuntimeError, match="is not a file"):
        run_launch(launch_file, config=str(tmp_path / "missing.yaml"))
    with pytest.raises(RuntimeError, match="fear_factor:=lots is not a number"):
        run_launch(launch_file, fear_factor="lots")
    with pytest.raises(RuntimeError, match="did you mean 'fear_radius'"):
        typo = tmp_path / "typo.yaml"
        typo.write_text(yaml.safe_dump({"/**/fear_node": {"ros__parameters": {"fear_radus": 3}}}))
        run_launch(launch_file, config=str(typo))


def test_rclpy_reads_the_overrides_in_a_namespace(launch_file, tmp_path):
    """The written file is what a node really gets: overrides beat the config's node sections, in any namespace."""
    rclpy = pytest.importorskip("rclpy")
    from fear_ros.config import AgentConfig
    from fear_ros.nodes.parameters import declare_config

    _, actions = run_launch(launch_file, fear_factor="0", total_steps="123", output_dir=str(tmp_path / "o"))
    (path,) = nodes_by_executable(actions)["agent_node"].kwargs["parameters"]
    context = rclpy.Context()
    rclpy.init(args=["agent_node", "--ros-args", "--params-file", path, "-r", "__ns:=/robot1"], context=context)
    try:
        node = rclpy.create_node("agent_node", context=context)
        try:
            assert node.get_fully_qualified_name() == "/robot1/agent_node"
            config = declare_config(node, AgentConfig)
        finally:
            node.destroy_node()
    finally:
        context.try_shutdown()
    assert (config.fear_factor, config.total_steps, config.output_dir) == (0.0, 123, str(tmp_path / "o"))
    assert config.phase_in_steps == 1000  # from config/adventure_seeker.yaml


# --- the launch file's leg of the entry-point matrix: its nodes, started as launch_ros starts them ----

CONFIGS = sorted((REPO / "config").glob("*.yaml"))
#: Real-time ticks for the stale-share check, as in test_entry_points (6 s at 10 Hz).
STEPS = {"robot_sim.yaml": 60}
EXPECTED_NODES = {
    "robot_sim.yaml": {"robot_sim_node", "fear_node", "agent_node"},
    "robot_sim_shield.yaml": {"robot_sim_node", "fear_node", "shield_node", "agent_node"},
    "robot_sim_observe.yaml": {"robot_sim_node", "fear_node", "wander_node"},
    "robot_sim_fleet.yaml": {"robot_sim_node", "fear_node", "shield_node", "wander_node"},
    "cartpole_shield.yaml": {"env_node", "fear_node", "shield_node", "agent_node"},
    "adventure_seeker_shield.yaml": {"env_node", "fear_node", "shield_node", "agent_node"},
}


def launch_ros_command(node: Node) -> list[str]:
    """What launch_ros runs for a Node: the executable with the node's name, namespace and parameter file."""
    module = node_console_scripts()[node.kwargs["executable"]]
    command = [sys.executable, "-m", module, "--ros-args", "-r", f"__node:={node.kwargs['name']}"]
    if node.kwargs["namespace"]:
        command += ["-r", f"__ns:={node.kwargs['namespace']}"]
    for path in node.kwargs["parameters"]:
        command += ["--params-file", path]
    return command


#: Started for real: the default, and the real-time config the launch file once started without its robot.
#: The others' nodes and parameter file are compared with the plan fear-ros launch starts (run in
#: tests/test_entry_points.py), which is what they would run.
RUN_CONFIGS = {"adventure_seeker.yaml", "robot_sim.yaml"}


@pytest.mark.parametrize("config", CONFIGS, ids=[c.stem for c in CONFIGS])
def test_launch_file_starts_the_plan_of_every_shipped_config(launch_file, config, tmp_path):
    from fear_ros.run_plan import RunRequest, plan_run

    out = tmp_path / "run"
    _, actions = run_launch(launch_file, config=str(config), total_steps="40", output_dir=str(out))
    nodes = nodes_by_executable(actions)
    assert set(nodes) == EXPECTED_NODES.get(config.name, NODE_EXECUTABLES) <= set(node_console_scripts())
    plan = plan_run(RunRequest(str(config), str(tmp_path / "twin"), steps=40, source="ros2 launch", overwrite=True))
    assert [(s.executable, s.namespace) for s in plan.nodes] == [(n.kwargs["executable"], n.kwargs["namespace"])
                                                                   for n in nodes.values()]  # fmt: skip
    launched = params_of(nodes["fear_node"])  # every plan has one (observe runs have no agent_node)
    planned = yaml.safe_load(plan.params_path.read_text()) if plan.params_path.exists() else None
    assert planned is None  # plan_run writes nothing; plan.write() does
    plan.write()
    planned = yaml.safe_load(plan.params_path.read_text())
    for document in (launched, planned):  # the folders differ, nothing else
        for name in ("fear_node", "agent_node"):
            document[f"/**/{name}"]["ros__parameters"].pop("output_dir")
    assert launched == planned


@pytest.mark.slow
@pytest.mark.parametrize("config", sorted(RUN_CONFIGS))
def test_launch_file_runs_as_launch_ros_starts_it(launch_file, config, tmp_path, processes):
    config = REPO / "config" / config
    steps = STEPS.get(config.name, 40)
    out = tmp_path / "run"
    _, actions = run_launch(launch_file, config=str(config), total_steps=str(steps), output_dir=str(out))
    nodes = nodes_by_executable(actions)
    started = {name: processes(launch_ros_command(node)) for name, node in nodes.items()}
    assert started["agent_node"].wait(timeout=240) == 0
    assert all(p.poll() is None for name, p in started.items() if name != "agent_node"), "a node died"
    summary = json.loads((out / "summary.json").read_text())
    assert summary["steps"] == steps and summary["source"] == "ros2 launch"
    if summary.get("ticks"):
        assert summary["stale_ticks"] / summary["ticks"] < 0.05, summary
