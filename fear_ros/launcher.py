"""Start the three nodes — as separate processes (default) or composed in one — and see a run through.

With ``record`` set, recorder_node runs as a fourth process (or fourth composed node) and writes the
run to a rosbag2 bag; env_node then also waits for the recorder's subscriptions before the first
episode, and the recorder is stopped last, so the bag holds the whole run.

For machines without ``ros2 launch``; users with a full ROS 2 install can use
``launch/fear_pipeline.launch.py`` instead. Both read the same experiment parameter file.
"""

from __future__ import annotations

import dataclasses
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import yaml

from fear_ros.config import (
    OTHER_NODE_SECTIONS,
    ConfigError,
    ExperimentConfig,
    experiment_to_dict,
    load_experiment,
    with_overrides,
)

NODE_MODULES = {
    "env_node": "fear_ros.nodes.env_node",
    "fear_node": "fear_ros.nodes.fear_node",
    "agent_node": "fear_ros.nodes.agent_node",
}

#: The recorder, started only for ``--record``.
RECORDER_MODULE = "fear_ros.nodes.recorder_node"

#: The simulated robot stack a real-time experiment file may configure (a ``robot_sim_node`` section).
ROBOT_SIM_MODULE = "fear_ros.nodes.robot_sim_node"

#: How long nodes get after SIGINT before they are killed. Their checkpoints take well under a second;
#: the rest is Python tearing torch down, ~2-4 s per process when 10 of them share 2 cores.
STOP_GRACE_S = 20.0

#: Parameter file (in the run's output dir) that a respawned node gets on top of params.yaml.
RESUME_PARAMS = "params_resume.yaml"


@dataclasses.dataclass
class LaunchRequest:
    """What ``fear-ros launch`` was asked to do."""

    config_path: str
    output_dir: str | None = None
    steps: int | None = None
    fear_factor: float | None = None
    seed: int | None = None
    composed: bool = False
    progress: bool = True
    step_log: bool = False
    record: str | None = None
    robots: int = 1
    respawn: int = 0  #: restarts allowed per crashed node (0: a crash stops the run)


def prepare_run(request: LaunchRequest) -> tuple[ExperimentConfig, Path, Path]:
    """Apply the command-line overrides; write the run's complete parameter file into its output dir."""
    config = with_overrides(
        load_experiment(request.config_path), request.steps, request.fear_factor, request.seed, request.output_dir
    )
    if request.robots < 1:
        raise ConfigError(f"--robots must be at least 1, got {request.robots}")
    if request.respawn < 0 or (request.respawn and request.composed):
        raise ConfigError("--respawn takes a count >= 0 and restarts separate processes (no --composed)")
    if request.robots > 1 and (request.composed or config.agent_node.stepping == "realtime"):
        raise ConfigError("--robots runs lockstep env nodes as separate processes (no --composed, no real-time)")
    output_dir = Path(config.agent.output_dir).resolve()
    output_dir.mkdir(parents=True, exist_ok=True)
    document = experiment_to_dict(config)
    original = yaml.safe_load(Path(request.config_path).read_text()) or {}
    for name in OTHER_NODE_SECTIONS:  # e.g. the simulated robot's own section travels with the run
        section = original.get(f"/**/{name}", original.get(name))
        if section is not None:
            document[f"/**/{name}"] = section
    document["/**/fear_node"]["ros__parameters"]["output_dir"] = str(output_dir)
    document["/**/agent_node"]["ros__parameters"]["output_dir"] = str(output_dir)
    document["/**/agent_node"]["ros__parameters"]["source"] = "composed" if request.composed else "multi-process"
    if request.step_log:
        document["/**/env_node"]["ros__parameters"]["step_log_path"] = str(output_dir / "env_steps.jsonl")
    if request.record:
        bag_path = Path(request.record).resolve()
        if bag_path.exists():
            raise ConfigError(f"--record: {bag_path} exists already; a bag is never overwritten")
        document["/**/recorder_node"] = {"ros__parameters": {"bag_path": str(bag_path)}}
        # The first record waits for the recorder too, so the bag holds the run from its first message.
        document["/**/env_node"]["ros__parameters"]["wait_for_subscribers"] = 3
    if request.robots > 1:
        sources = robot_namespaces(request.robots)
        # Separate lists: a shared one would be written as a YAML alias, which rcl refuses.
        document["/**/fear_node"]["ros__parameters"]["record_sources"] = list(sources)
        document["/**/agent_node"]["ros__parameters"]["record_sources"] = list(sources)
    params_path = output_dir / "params.yaml"
    params_path.write_text(yaml.safe_dump(document, sort_keys=False))
    # Given after params.yaml to a respawned node: the later file wins, so it resumes from its checkpoint.
    resume = {f"/**/{name}": {"ros__parameters": {"resume": True}} for name in ("fear_node", "agent_node")}
    (output_dir / RESUME_PARAMS).write_text(yaml.safe_dump(resume, sort_keys=False))
    for index, namespace in enumerate(robot_namespaces(request.robots) if request.robots > 1 else []):
        # A node section beats -p on the command line, so each robot gets its own file (its env seed).
        document["/**/env_node"]["ros__parameters"]["robot_index"] = index
        if request.step_log:
            document["/**/env_node"]["ros__parameters"]["step_log_path"] = str(
                output_dir / f"env_steps_{namespace}.jsonl"
            )
        (output_dir / f"params_{namespace}.yaml").write_text(yaml.safe_dump(document, sort_keys=False))
    return config, output_dir, params_path


def robot_namespaces(count: int) -> list[str]:
    """``robot1`` … ``robotN``: the namespaces of the env nodes of a many-robot run."""
    return [f"robot{k}" for k in range(1, count + 1)]


def launch(request: LaunchRequest) -> dict[str, Any]:
    """Run the pipeline to completion (or Ctrl-C / SIGTERM); return the agent's summary."""
    config, output_dir, params_path = prepare_run(request)
    ros_args = ["--ros-args", "--params-file", str(params_path)]
    record = bool(request.record)
    if request.composed:
        _run_composed(config, ros_args, request.progress, record)
    else:
        commands = node_commands(config, output_dir, params_path, request.robots, record)
        _run_processes(config, commands, request.progress, request.respawn, output_dir / RESUME_PARAMS)
    summary_path = output_dir / "summary.json"
    if not summary_path.exists():
        raise RuntimeError(f"the agent wrote no {summary_path}; see the node logs above")
    summary = json.loads(summary_path.read_text())
    summary["output_dir"] = str(output_dir)
    if record:
        summary["bag"] = str(Path(request.record).resolve())
    return summary


def _run_composed(config: ExperimentConfig, ros_args: list[str], progress: bool, record: bool = False) -> None:
    """All three nodes (and the recorder) in this process on one executor (``node_main.make_executor``)."""
    from fear_ros.core.progress import PROGRESS_INTERVAL, TrainingProgress
    from fear_ros.nodes.agent_node import AgentNode
    from fear_ros.nodes.env_node import EnvNode
    from fear_ros.nodes.fear_node import FearNode
    from fear_ros.nodes.node_main import run_nodes

    bar = TrainingProgress(config.agent.total_steps, enabled=progress, description="composed")
    nodes: dict[str, Any] = {}

    def build(cls):
        def factory():
            nodes[cls.__name__] = cls()
            return nodes[cls.__name__]

        return factory

    reported_step = 0

    def report(final: bool = False) -> bool:
        # stop_when runs between every two callbacks: refresh the bar only as often as the trainer does.
        nonlocal reported_step
        agent = nodes.get("AgentNode")
        if agent is not None and agent.agent is not None and (final or agent.step - reported_step >= PROGRESS_INTERVAL):
            reported_step = agent.step
            bar.update(
                agent.step,
                len(agent.recorder.catastrophe_steps),
                agent.agent.fear_factor(agent.step),
                agent.recorder.recent_return(),
            )
        return False

    try:
        factories = [build(EnvNode), build(FearNode), build(AgentNode)]
        if record:
            from fear_ros.nodes.recorder_node import RecorderNode

            factories.insert(0, build(RecorderNode))  # closed last: run_nodes closes in reverse order
        code = run_nodes(factories, ["fear_ros", *ros_args], stop_when=report)
    finally:  # run_nodes turns SIGTERM and Ctrl-C into a clean stop
        report(final=True)
        bar.close()
    if code:
        raise RuntimeError(f"composed pipeline failed with exit code {code}")


def node_commands(
    config: ExperimentConfig, output_dir: Path, params_path: Path, robots: int, record: bool
) -> dict[str, list[str]]:
    """The process of every node: env node(s) (or the stand-in robot), fear_node, agent_node, recorder."""

    def command(module: str, params: Path, *extra: str) -> list[str]:
        return [sys.executable, "-m", module, "--ros-args", "--params-file", str(params), *extra]

    commands = {"recorder_node": command(RECORDER_MODULE, params_path)} if record else {}
    if config.agent_node.stepping == "realtime":
        # With a robot_sim_node section the simulated robot is started; otherwise your robot stack is running.
        if "/**/robot_sim_node" in yaml.safe_load(params_path.read_text()):
            commands["robot_sim_node"] = command(ROBOT_SIM_MODULE, params_path)
    elif robots > 1:
        for namespace in robot_namespaces(robots):
            commands[f"env_node@{namespace}"] = command(
                NODE_MODULES["env_node"], output_dir / f"params_{namespace}.yaml", "-r", f"__ns:=/{namespace}"
            )
    else:
        commands["env_node"] = command(NODE_MODULES["env_node"], params_path)
    commands["fear_node"] = command(NODE_MODULES["fear_node"], params_path)
    commands["agent_node"] = command(NODE_MODULES["agent_node"], params_path)
    return commands


def _run_processes(
    config: ExperimentConfig,
    commands: dict[str, list[str]],
    progress: bool,
    respawn: int = 0,
    resume_params: Path | None = None,
) -> None:
    """One process per node; the launcher watches the agent's diagnostics for the progress bar.

    With ``respawn`` > 0 a node that crashes (any exit but 0, SIGINT or SIGTERM) is started again, up
    to ``respawn`` times, with ``resume_params`` on top: fear_node and agent_node resume from their
    checkpoints (and fear_node from its danger log), env_node starts a new episode.
    """
    import rclpy
    from diagnostic_msgs.msg import DiagnosticArray
    from rclpy.executors import ExternalShutdownException

    from fear_ros.core.progress import TrainingProgress
    from fear_ros.nodes import topics
    from fear_ros.nodes.diagnostics import status_values
    from fear_ros.nodes.qos import DIAGNOSTICS_QOS
    from fear_ros.ros_domain import apply_training_defaults

    apply_training_defaults()  # before the children start: they inherit the domain and discovery range
    record = "recorder_node" in commands
    processes = {name: subprocess.Popen(command, env=os.environ.copy()) for name, command in commands.items()}
    bar = TrainingProgress(config.agent.total_steps, enabled=progress, description="multi-process")
    stop_requested = False

    def request_stop(signum, frame) -> None:
        nonlocal stop_requested
        stop_requested = True

    previous = {sig: signal.signal(sig, request_stop) for sig in (signal.SIGINT, signal.SIGTERM)}
    rclpy.init(args=["fear_ros_launcher"], signal_handler_options=rclpy.signals.SignalHandlerOptions.NO)
    node = rclpy.create_node("fear_ros_launcher")

    def on_diagnostics(msg: DiagnosticArray) -> None:
        for status in msg.status:
            if status.name == "fear_ros/agent_node":
                values = status_values(status)
                recent = values.get("recent_return")
                bar.update(
                    int(values["step"]),
                    int(values["catastrophes"]),
                    float(values["fear_factor"]),
                    float(recent) if recent else None,
                )

    node.create_subscription(DiagnosticArray, topics.DIAGNOSTICS, on_diagnostics, DIAGNOSTICS_QOS)
    respawns = dict.fromkeys(processes, 0)
    try:
        while not stop_requested and not _agent_done(processes["agent_node"]):
            crashed = [name for name, p in processes.items() if p.poll() not in (None, 0)]
            if any(respawns[name] >= respawn for name in crashed):
                break  # a node failed for good: stop the others
            for name in crashed:
                respawns[name] += 1
                print(
                    f"[fear_ros] {name} exited with {processes[name].returncode}: respawn {respawns[name]}/{respawn}",
                    file=sys.stderr,
                )
                resume = ["--ros-args", "--params-file", str(resume_params)] if resume_params else []
                processes[name] = subprocess.Popen(commands[name] + resume, env=os.environ.copy())
            rclpy.spin_once(node, timeout_sec=0.1)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        bar.close()
        node.destroy_node()
        rclpy.try_shutdown()
        for sig, handler in previous.items():
            signal.signal(sig, handler)
        nodes = {name: process for name, process in processes.items() if name != "recorder_node"}
        codes = stop_processes(nodes)
        if record:  # after the others, so it has received everything they published
            codes.update(stop_processes({"recorder_node": processes["recorder_node"]}))
    failed = {name: code for name, code in codes.items() if code not in (0, -signal.SIGINT, -signal.SIGTERM)}
    if failed:
        raise RuntimeError(f"node(s) exited with errors: {failed}")


def _agent_done(agent: subprocess.Popen) -> bool:
    """The agent finished its run (exit 0); a crashed agent is not done (it may be respawned)."""
    return agent.poll() == 0


def stop_processes(processes: dict[str, subprocess.Popen], grace_s: float = STOP_GRACE_S) -> dict[str, int]:
    """SIGINT every live node (they checkpoint on the way out), then kill whatever outlives the grace."""
    for process in processes.values():
        if process.poll() is None:
            process.send_signal(signal.SIGINT)
    deadline = time.monotonic() + grace_s
    for process in processes.values():
        try:
            process.wait(timeout=max(deadline - time.monotonic(), 0.01))
        except subprocess.TimeoutExpired:
            process.kill()
            process.wait()
    return {name: process.returncode for name, process in processes.items()}
