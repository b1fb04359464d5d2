"""The run plan: which nodes a run starts, in which namespaces, on which parameter file — decided once.

Every entry point starts what :func:`plan_run` says: ``fear-ros launch`` (separate processes or
``--composed``), ``launch/fear_pipeline.launch.py`` (``ros2 launch``), and the ``bench/`` scripts.
The plan validates everything up front — parameter keys, types and ranges, the env id, the other
nodes' sections, the output folder — so a bad request fails in one line before any node starts::

    plan = plan_run(RunRequest("config/robot_sim.yaml", steps=300))
    plan.write()                      # output folder, params.yaml, experiment.yaml
    for node in plan.nodes:           # robot_sim_node, fear_node, agent_node
        subprocess.Popen(node.command())

Why this file is over 400 lines: it is the one place every entry point's decisions live (node
set, namespaces, resume, output folders, overrides, every up-front check); split, those decisions
would drift apart again.
"""

from __future__ import annotations

import dataclasses
import importlib
import os
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from fear_ros.config import (
    COMMON_SECTION,
    ConfigError,
    ExperimentConfig,
    ParameterFile,
    node_section,
    parameter_file_from_dict,
    read_parameter_file,
    write_parameter_file,
)
from fear_ros.shield_wiring import (
    agent_behind_shield,
    fleet_robot_parameters,
    fleet_shield_parameters,
    shield_parameters,
    shield_wiring_note,
)
from fear_ros.topics import join_namespace

PACKAGE = "fear_ros"

#: Executable (console script, node name) -> ``module:NodeClass``. setup.py installs the same names.
NODE_ENTRY_POINTS = {
    "env_node": "fear_ros.nodes.env_node:EnvNode",
    "fear_node": "fear_ros.nodes.fear_node:FearNode",
    "agent_node": "fear_ros.nodes.agent_node:AgentNode",
    "robot_sim_node": "fear_ros.nodes.robot_sim_node:RobotSimNode",
    "recorder_node": "fear_ros.nodes.recorder_node:RecorderNode",
    "bag_env_node": "fear_ros.nodes.bag_env_node:BagEnvNode",
    "shield_node": "fear_ros.nodes.shield_node:ShieldNode",
    "wander_node": "fear_ros.nodes.wander_node:WanderNode",
}

#: Files in the output folder that mean "a run lives here": never overwritten by a new run unasked.
RUN_FILES = ("agent.pt", "fear.pt", "summary.json", "metrics.csv", "danger_log.bin")
#: The run's complete node parameter file, and the experiment it was planned from (what ``--resume`` reads).
PARAMS_FILE = "params.yaml"
EXPERIMENT_FILE = "experiment.yaml"
#: Given after params.yaml to a respawned node: the later file wins, so it resumes from its checkpoint.
RESUME_PARAMS_FILE = "params_resume.yaml"


@dataclass(frozen=True)
class RunRequest:
    """What a user asked for: an experiment file plus the command line's overrides."""

    config_path: str | None
    """Experiment parameter file; None with ``resume``: the run folder's own experiment.yaml."""
    output_dir: str | None = None
    """Output folder; None: the config's ``output_dir``, numbered (``_2``, ``_3``) when it holds a run."""
    steps: int | None = None
    """Override ``total_steps``."""
    fear_factor: float | None = None
    """Override λ (0: the DQN baseline)."""
    seed: int | None = None
    """Override the experiment seed."""
    composed: bool = False
    """All nodes in one process on one executor (else one process per node)."""
    step_log: bool = False
    """env_node logs every record to ``env_steps.jsonl``."""
    record: str | None = None
    """Also run recorder_node, writing the run to this bag folder (which must not exist)."""
    robots: int = 1
    """Robots in namespaces robot1..robotN: lockstep env nodes feeding one fear node and one learner, or in
    observe mode every robot's simulator, controller and shield around one fear node (a fleet)."""
    respawn: int = 0
    """Restarts allowed per crashed node (separate processes only)."""
    resume: bool = False
    """Continue the run in ``output_dir``: fear_node and agent_node load their checkpoints."""
    overwrite: bool = False
    """Start a new run in an ``output_dir`` that holds one (its files are replaced)."""
    namespace: str = ""
    """Namespace of the whole pipeline, e.g. ``robot1`` (topics follow: they are relative)."""
    source: str | None = None
    """How the run is deployed, written into summary.json (default: 'composed' or 'multi-process')."""
    parameters: dict[str, dict[str, Any]] = field(default_factory=dict)
    """Further parameter overrides by node (``agent_node``) or ``/**``; validated like the file."""


@dataclass(frozen=True)
class NodeSpec:
    """One node of the run: what ``ros2 run fear_ros <executable>`` would start, and where."""

    executable: str
    namespace: str
    params_file: Path

    @property
    def label(self) -> str:
        """``env_node`` or ``env_node@robot1``: unique within a run."""
        return f"{self.executable}@{self.namespace.strip('/')}" if self.namespace else self.executable

    @property
    def module(self) -> str:
        return NODE_ENTRY_POINTS[self.executable].split(":")[0]

    def ros_args(self, *extra_params_files: Path) -> list[str]:
        """``--ros-args --params-file … [-r __ns:=…]``, as ``ros2 run`` and launch_ros pass them."""
        args = ["--ros-args", "--params-file", str(self.params_file)]
        for path in extra_params_files:
            args += ["--params-file", str(path)]
        if self.namespace:
            args += ["-r", f"__ns:={self.namespace}"]
        return args

    def command(self, *extra_params_files: Path, python: str = sys.executable) -> list[str]:
        """The process: the node's module run as its console script runs it."""
        return [python, "-m", self.module, *self.ros_args(*extra_params_files)]

    def node_class(self) -> type:
        """The node's class, for composing nodes in one process."""
        module, name = NODE_ENTRY_POINTS[self.executable].split(":")
        return getattr(importlib.import_module(module), name)


@dataclass
class RunPlan:
    """Everything a run starts and writes; :meth:`write` creates the files, nothing else has side effects."""

    request: RunRequest
    parameters: ParameterFile
    output_dir: Path
    nodes: list[NodeSpec]
    #: Parameter files to write: path -> document (params.yaml, per-robot files, the resume file).
    files: dict[Path, dict[str, Any]]
    bag_path: Path | None = None
    #: Lines a launcher should print before starting (where results go, what is not started).
    notes: list[str] = field(default_factory=list)

    @property
    def experiment(self) -> ExperimentConfig:
        return self.parameters.experiment

    @property
    def observing(self) -> bool:
        """fear_node learns from robots something else drives (``learn_from: observe``): no agent_node."""
        return self.experiment.fear_node.learn_from == "observe"

    @property
    def final_node(self) -> str:
        """The node whose exit (code 0) ends the run: agent_node after total_steps, or in observe mode
        fear_node after observe_ticks."""
        return "fear_node" if self.observing else "agent_node"

    @property
    def params_path(self) -> Path:
        return self.output_dir / PARAMS_FILE

    @property
    def resume_params_path(self) -> Path:
        return self.output_dir / RESUME_PARAMS_FILE

    def node(self, label: str) -> NodeSpec:
        return next(spec for spec in self.nodes if spec.label == label)

    def write(self) -> None:
        """Create the output folder and write the run's parameter files; :class:`ConfigError` if it cannot."""
        try:
            self.output_dir.mkdir(parents=True, exist_ok=True)
            for path, document in self.files.items():
                write_parameter_file(document, path)
        except OSError as err:
            raise ConfigError(f"output folder {self.output_dir}: cannot write ({err.strerror or err})") from None


def plan_run(request: RunRequest) -> RunPlan:
    """Validate ``request`` and decide the run's nodes and parameter files (writes nothing)."""
    _check_request(request)
    parameters = _requested_parameters(request)
    experiment = parameters.experiment
    realtime = experiment.agent_node.stepping == "realtime"
    observing = experiment.fear_node.learn_from == "observe"
    _check_robots(request, realtime, observing)
    if not (realtime or observing):
        from fear_ros.envs.factory import check_env_id

        check_env_id(experiment.env)
    from fear_ros.rules.check import check_rules

    if observing:  # fear_node's own robot rule; there is no env and no agent to check
        from fear_ros.rules.parsing import ROBOT, parse_catastrophe

        parse_catastrophe(experiment.fear_node.catastrophe_rule, "catastrophe_rule", ROBOT)
        rules_note = None
    else:
        rules_note = check_rules(experiment)  # a bad catastrophe or reward rule stops the run here, not in a node
    if "robot_sim_node" in parameters.other_nodes:
        _check_robot_sim(parameters)
    if "shield_node" in parameters.other_nodes and request.robots > 1 and not observing:
        raise ConfigError(
            "--robots with a shield_node section needs observe mode (fear_node learn_from: observe, one shield per "
            "robot in front of its controller, e.g. config/robot_sim_fleet.yaml); a shielded agent is one robot"
        )
    output_dir = _output_dir(request, experiment)
    notes = [rules_note] if rules_note else []
    configured = Path(configured_output_dir(experiment))
    if request.output_dir is None and not request.resume and output_dir != configured.resolve():
        notes.append(f"{configured} holds a run already: this one goes to {output_dir}")
    bag_path = None
    if request.record:
        bag_path = Path(request.record).resolve()
        if bag_path.exists():
            raise ConfigError(f"--record: {bag_path} exists already; a bag is never overwritten")
    requested = parameters
    parameters = _run_parameters(request, parameters, output_dir, bag_path)
    nodes, files = _nodes_and_files(request, parameters, output_dir, bag_path is not None)
    # What --resume continues: the experiment as requested, without this launch's own additions (the
    # recorder, its extra subscriber to wait for, the step log), which a resumed run gets only if asked.
    files[output_dir / EXPERIMENT_FILE] = requested.to_dict()
    shield_note = shield_wiring_note(parameters)
    if shield_note:
        notes.append(shield_note)
    if observing and request.robots > 1 and "robot_sim_node" in parameters.other_nodes:
        notes.append(
            f"{request.robots} simulated robots in robot1..robot{request.robots}, one fear_node; robot1's simulator "
            "is the /clock, so state ages count from arrival (stamp_source: receive)"
        )
    if observing and not any(spec.executable == "robot_sim_node" for spec in nodes):
        notes.append(
            "observe mode without a robot_sim_node section: your robot and its controller must be running "
            "(state topics, command topic, catastrophe signal, /clock with use_sim_time)"
        )
    elif realtime and not any(spec.executable == "robot_sim_node" for spec in nodes):
        notes.append(
            "real-time config without a robot_sim_node section: no env node is started; your robot stack "
            "must publish the state topics, the catastrophe signal and /clock (with use_sim_time)"
        )
    return RunPlan(request, parameters, output_dir, nodes, files, bag_path, notes)


def _check_request(request: RunRequest) -> None:
    if request.robots < 1:
        raise ConfigError(f"robots must be at least 1, got {request.robots}")
    if request.respawn < 0 or (request.respawn and request.composed):
        raise ConfigError("--respawn takes a count >= 0 and restarts separate processes (no --composed)")
    if request.resume and request.overwrite:
        raise ConfigError("resume continues the run in the output folder, overwrite replaces it: choose one")
    if request.resume and not request.output_dir:
        raise ConfigError("resume needs the run folder to continue (--resume DIR, or output_dir:=DIR)")
    if request.config_path is None and not request.resume:
        raise ConfigError("an experiment file is needed (e.g. config/adventure_seeker.yaml)")


def _check_robots(request: RunRequest, realtime: bool, observing: bool) -> None:
    """What ``--robots N`` can run: lockstep env nodes (separate processes), or an observed fleet (either way)."""
    if request.robots == 1:
        return
    if observing:
        if request.composed and request.namespace:
            # Composed, only the robots' own nodes take a namespace (node_main.run_composed); fear_node would not.
            raise ConfigError("--robots --composed runs the fleet in the root namespace: no --namespace with it")
        return
    if realtime:
        raise ConfigError(
            "--robots with a real-time agent is not supported (one agent_node drives one robot); for a fleet "
            "that teaches one fear model use observe mode (fear_node learn_from: observe, config/robot_sim_fleet.yaml)"
        )
    if request.composed:
        raise ConfigError("--robots with lockstep env nodes runs them as separate processes (no --composed)")


def _requested_parameters(request: RunRequest) -> ParameterFile:
    """The experiment file (or the resumed run's) with every override applied, validated once."""
    if request.config_path is None:
        path = Path(request.output_dir) / EXPERIMENT_FILE
        if not path.is_file():
            raise ConfigError(f"resume {request.output_dir}: no {EXPERIMENT_FILE} there (is it a fear-ros run?)")
    else:
        path = Path(request.config_path)
        if not path.is_file():
            raise ConfigError(f"{path}: no such experiment file")
    document = read_parameter_file(path).to_dict()
    overrides: dict[str, dict[str, Any]] = {name: dict(values) for name, values in request.parameters.items()}
    named = {"total_steps": request.steps, "fear_factor": request.fear_factor}
    overrides.setdefault("agent_node", {}).update({k: v for k, v in named.items() if v is not None})
    if request.seed is not None:
        overrides.setdefault(COMMON_SECTION, {})["seed"] = request.seed
    for name, values in overrides.items():
        section = name if name == COMMON_SECTION else node_section(name)
        document.setdefault(section, {"ros__parameters": {}})["ros__parameters"].update(values)
    try:
        return parameter_file_from_dict(document)
    except ConfigError as err:
        raise ConfigError(f"{path} with the overrides: {err}") from None


def _check_robot_sim(parameters: ParameterFile) -> None:
    """The simulated robot's world parses (obstacles JSON) and gives the agent a /clock when it needs one."""
    from fear_ros.config import RobotSimNodeOptions, WorldConfig, coerce
    from fear_ros.robot_sim.world import World

    values = parameters.other_nodes["robot_sim_node"]
    World(coerce(WorldConfig, values, "/**/robot_sim_node"))
    options = coerce(RobotSimNodeOptions, values, "/**/robot_sim_node")
    if parameters.uses_sim_time("agent_node") and not options.publish_clock:
        raise ConfigError("agent_node runs on /clock (use_sim_time) but robot_sim_node has publish_clock: false")


def holds_run(folder: Path) -> bool:
    """Whether ``folder`` has the checkpoints or results of a run."""
    return any((folder / name).exists() for name in RUN_FILES)


def configured_output_dir(experiment: ExperimentConfig) -> str:
    """The config's own folder for the run: agent_node's, or in observe mode (no agent) fear_node's."""
    if experiment.fear_node.learn_from == "observe":
        return experiment.fear_node.output_dir
    return experiment.agent.output_dir


def _output_dir(request: RunRequest, experiment: ExperimentConfig) -> Path:
    """The run's folder: checked writable; a folder holding a run is numbered, refused, or continued."""
    if request.resume:
        folder = Path(request.output_dir).resolve()
        if not folder.is_dir():
            raise ConfigError(f"resume {folder}: no such run folder")
    elif request.output_dir is not None:
        folder = Path(request.output_dir).resolve()
        if holds_run(folder) and not request.overwrite:
            raise ConfigError(
                f"output folder {folder} holds a run already (checkpoints, metrics): --resume (resume:=true) "
                "continues it, --overwrite (overwrite:=true) starts over there, or choose another folder"
            )
    else:
        folder = base = Path(configured_output_dir(experiment)).resolve()
        number = 2
        while holds_run(folder) and not request.overwrite:  # as rl-baselines3-zoo numbers its runs
            folder = base.with_name(f"{base.name}_{number}")
            number += 1
    check_writable(folder)
    return folder


def check_writable(folder: Path) -> None:
    """The nearest existing folder on the way must be a folder we may write into."""
    existing = folder
    while not existing.exists():
        existing = existing.parent
    if not existing.is_dir():
        raise ConfigError(f"output folder {folder}: {existing} is not a folder")
    if not os.access(existing, os.W_OK | os.X_OK):
        raise ConfigError(f"output folder {folder}: {existing} is not writable")


def _run_parameters(
    request: RunRequest, parameters: ParameterFile, output_dir: Path, bag_path: Path | None
) -> ParameterFile:
    """The parameters every node of this run gets: one output folder, the deployment, the recorder."""
    experiment = parameters.experiment
    source = request.source or ("composed" if request.composed else "multi-process")
    experiment = dataclasses.replace(
        experiment,
        agent=dataclasses.replace(experiment.agent, output_dir=str(output_dir)),
        fear_node=dataclasses.replace(experiment.fear_node, output_dir=str(output_dir), resume=request.resume),
        agent_node=dataclasses.replace(experiment.agent_node, source=source, resume=request.resume),
        env_node=dataclasses.replace(experiment.env_node),
    )
    if experiment.agent_node.fear_sync == "exact":
        experiment.fear_node.fear_sync = "exact"  # the agent's exact snapshots need the trainer's order here too
    other_nodes = {name: dict(values) for name, values in parameters.other_nodes.items()}
    if request.step_log:
        experiment.env_node.step_log_path = str(output_dir / "env_steps.jsonl")
    if bag_path is not None:
        other_nodes["recorder_node"] = {**other_nodes.get("recorder_node", {}), "bag_path": str(bag_path)}
        # The first record waits for the recorder too, so the bag holds the run from its first message.
        experiment.env_node.wait_for_subscribers = max(experiment.env_node.wait_for_subscribers, 3)
    else:
        other_nodes.pop("recorder_node", None)
    observing = experiment.fear_node.learn_from == "observe"
    simulated_fleet = observing and request.robots > 1 and "robot_sim_node" in other_nodes
    if request.robots > 1:
        sources = robot_namespaces(request.robots)
        experiment.fear_node.record_sources = list(sources)
        experiment.agent_node.record_sources = list(sources)
    if simulated_fleet:
        # N simulators keep N clocks and only robot1's is /clock: header stamps of the others drift from it
        # (each started at its own moment, each falls behind on its own), so ages count from arrival.
        experiment.fear_node.stamp_source = "receive"
    if observing and request.steps is not None:
        experiment.fear_node.observe_ticks = request.steps  # --steps counts fear_node's ticks: there is no agent
    if "shield_node" in other_nodes:
        requested_shield = other_nodes["shield_node"]
        other_nodes["shield_node"] = shield_parameters(experiment, requested_shield)
        if request.robots > 1:
            other_nodes["shield_node"].update(fleet_shield_parameters(request.namespace, requested_shield))
        if simulated_fleet:
            other_nodes["shield_node"]["stamp_source"] = "receive"
    if "shield_node" in other_nodes:
        agent_behind_shield(experiment, other_nodes["shield_node"])
    return ParameterFile(experiment, other_nodes, {k: dict(v) for k, v in parameters.ros_parameters.items()})


def robot_namespaces(count: int) -> list[str]:
    """``robot1`` … ``robotN``: the namespaces of the env nodes of a many-robot run."""
    return [f"robot{k}" for k in range(1, count + 1)]


def _nodes_and_files(
    request: RunRequest, parameters: ParameterFile, output_dir: Path, record: bool
) -> tuple[list[NodeSpec], dict[Path, dict[str, Any]]]:
    """The node list (recorder first, the env side, fear_node, agent_node) and the files they read."""
    params_path = output_dir / PARAMS_FILE
    document = parameters.to_dict()
    files: dict[Path, dict[str, Any]] = {
        params_path: document,
        output_dir / RESUME_PARAMS_FILE: {
            node_section(name): {"ros__parameters": {"resume": True}} for name in ("fear_node", "agent_node")
        },
    }
    namespace = request.namespace
    nodes = [NodeSpec("recorder_node", join_namespace(namespace), params_path)] if record else []
    if parameters.experiment.fear_node.learn_from == "observe":
        # The robot, fear_node sampling it, the shield, then the controller that drives it: no env or agent node.
        # A fleet has every robot's own nodes in robot<i>/ on its own file, and the one fear_node above them.
        robots = robot_namespaces(request.robots) if request.robots > 1 else [""]
        robot_files = [params_path] * len(robots)
        if request.robots > 1:
            robot_files = [output_dir / f"params_{robot}.yaml" for robot in robots]
            for index, path in enumerate(robot_files):
                files[path] = fleet_robot_parameters(parameters, index)

        def each_robot(name: str) -> list[NodeSpec]:
            if name not in parameters.other_nodes:
                return []
            return [NodeSpec(name, join_namespace(namespace, r), f) for r, f in zip(robots, robot_files, strict=True)]

        nodes += each_robot("robot_sim_node")
        nodes.append(NodeSpec("fear_node", join_namespace(namespace), params_path))
        nodes += each_robot("shield_node") + each_robot("wander_node")
        return nodes, files
    if parameters.experiment.agent_node.stepping == "realtime":
        if "robot_sim_node" in parameters.other_nodes:  # else the user's robot stack is the env side
            nodes.append(NodeSpec("robot_sim_node", join_namespace(namespace), params_path))
    elif request.robots > 1:
        for index, robot in enumerate(robot_namespaces(request.robots)):
            # A node section beats -p on the command line, so each robot gets its own file (its env seed).
            robot_document = parameters.to_dict()
            env = robot_document[node_section("env_node")]["ros__parameters"]
            env["robot_index"] = index
            if request.step_log:
                env["step_log_path"] = str(output_dir / f"env_steps_{robot}.jsonl")
            robot_params = output_dir / f"params_{robot}.yaml"
            files[robot_params] = robot_document
            nodes.append(NodeSpec("env_node", join_namespace(namespace, robot), robot_params))
    else:
        nodes.append(NodeSpec("env_node", join_namespace(namespace), params_path))
    nodes.append(NodeSpec("fear_node", join_namespace(namespace), params_path))
    if "shield_node" in parameters.other_nodes:  # before the agent, so its first command is shielded
        nodes.append(NodeSpec("shield_node", join_namespace(namespace), params_path))
    nodes.append(NodeSpec("agent_node", join_namespace(namespace), params_path))
    return nodes, files
