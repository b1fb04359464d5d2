"""Start the run an experiment parameter file describes (full ROS 2 installs).

    ros2 launch fear_ros fear_pipeline.launch.py
    ros2 launch fear_ros fear_pipeline.launch.py config:=/abs/path/robot_sim.yaml total_steps:=300
    ros2 launch fear_ros fear_pipeline.launch.py fear_factor:=0 seed:=3 output_dir:=runs/dqn_seed3
    ros2 launch fear_ros fear_pipeline.launch.py config:=.../cartpole.yaml robots:=4 namespace:=fleet

The nodes and their parameter file come from ``fear_ros.run_plan.plan_run``, the same plan
``fear-ros launch`` starts: env_node (or robot_sim_node for a real-time config with a simulated
robot, or several env nodes for ``robots:=N``), fear_node, shield_node when the config has its
section, agent_node, and recorder_node with ``record:=DIR``; in observe mode (fear_node
``learn_from: observe``) the robot, fear_node, the shield and the controller (wander_node), no agent,
and with ``robots:=N`` those of every robot in robot1..robotN around the one fear_node.
The plan writes ``<output_dir>/params.yaml`` and checks everything first (keys, env id, output
folder), so a bad argument stops the launch with one message. The run ends when agent_node exits
after ``total_steps`` (observe mode: fear_node after ``observe_ticks``): the launch then shuts down,
SIGINT reaches the others, and fear_node writes its final fear.pt on the way out.
"""

# ruff would sort `launch` as first-party (this folder is called launch/); it is ROS 2's launch package.
import os  # noqa: I001
import sys

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, LogInfo, OpaqueFunction, RegisterEventHandler, Shutdown
from launch.event_handlers import OnProcessExit
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node

from fear_ros.config import ConfigError
from fear_ros.run_plan import PACKAGE, RunRequest, plan_run

DEFAULT_CONFIG = "adventure_seeker.yaml"

#: Every launch argument (all optional: empty keeps the config's value) and what it does.
ARGUMENTS = {
    "config": f"Experiment parameter file (empty: the installed config/{DEFAULT_CONFIG}, or with resume:=true "
    "the run's own <output_dir>/experiment.yaml).",
    "namespace": "Namespace of the whole pipeline and its topics, e.g. robot1.",
    "output_dir": "Folder for metrics.csv, summary.json, curves.png, agent.pt and fear.pt (empty: the config's "
    "agent_node output_dir, in observe mode fear_node's, relative to the current directory, numbered _2, _3 when "
    "it holds a run).",
    "seed": "Override the experiment seed.",
    "fear_factor": "Override lambda; 0 is the DQN baseline.",
    "total_steps": "Override total_steps.",
    "robots": "Robots in namespaces robot1..robotN (empty: 1): lockstep env nodes, or with an observe config "
    "(config/robot_sim_fleet.yaml) each robot's simulator, controller and shield, and one fear_node for all.",
    "record": "Also record the run to this bag folder (must not exist).",
    "resume": "true: continue the run in output_dir from its checkpoints.",
    "overwrite": "true: start a new run in an output_dir that holds one.",
}
#: Optional typed arguments (empty = the parameter file's value): launch argument -> RunRequest field, type.
TYPED_ARGUMENTS = {
    "total_steps": ("steps", int),
    "fear_factor": ("fear_factor", float),
    "seed": ("seed", int),
    "robots": ("robots", int),
}
TYPE_NAMES = {int: "an integer", float: "a number"}
#: Boolean arguments: launch argument -> RunRequest field.
FLAG_ARGUMENTS = {"resume": "resume", "overwrite": "overwrite"}
#: A node whose exit must not end the run: losing the recording must not take training down.
KEEP_RUNNING_WITHOUT = frozenset({"recorder_node"})


def run_request(context) -> RunRequest:
    """The launch arguments as a run request, typed; RuntimeError names a bad one."""

    def argument(name: str) -> str:
        return LaunchConfiguration(name).perform(context).strip()

    fields = {}
    for name, (field, cast) in TYPED_ARGUMENTS.items():
        text = argument(name)
        if text:
            try:
                fields[field] = cast(text)
            except ValueError:
                raise RuntimeError(f"{name}:={text} is not {TYPE_NAMES[cast]}") from None
    for name, field in FLAG_ARGUMENTS.items():
        text = argument(name).lower()
        if text not in ("", "true", "false"):
            raise RuntimeError(f"{name}:={text} must be true or false")
        fields[field] = text == "true"
    # No config:= with resume:=true continues the run's own experiment (<output_dir>/experiment.yaml),
    # as fear-ros launch --resume does; the installed default would replan it as another experiment.
    config = argument("config")
    if config:
        config = os.path.abspath(config)
        if not os.path.isfile(config):
            raise RuntimeError(f"config:={config} is not a file")
    elif not fields["resume"]:
        config = os.path.join(get_package_share_directory(PACKAGE), "config", DEFAULT_CONFIG)
    output_dir = argument("output_dir")
    return RunRequest(
        config_path=config or None,
        output_dir=os.path.abspath(output_dir) if output_dir else None,
        record=os.path.abspath(argument("record")) if argument("record") else None,
        namespace=argument("namespace"),
        source="ros2 launch",
        **fields,
    )


def launch_nodes(context, *args, **kwargs):
    """Plan the run, write its parameter files, then start the plan's nodes on them."""
    unknown = sorted(set(context.launch_configurations) - set(ARGUMENTS))
    if unknown:  # a warning, not an error: a launch file that includes this one may set its own
        print(f"[fear_pipeline] ignoring launch argument(s) {unknown}; known: {sorted(ARGUMENTS)}", file=sys.stderr)
    try:
        plan = plan_run(run_request(context))
        plan.write()
    except ConfigError as err:
        raise RuntimeError(str(err)) from None
    nodes = {
        spec.label: Node(
            package=PACKAGE,
            executable=spec.executable,
            name=spec.executable,  # the parameter file's sections are /**/<executable>
            namespace=spec.namespace,
            parameters=[str(spec.params_file)],
            output="screen",
        )
        for spec in plan.nodes
    }
    # agent_node exits by itself after total_steps; the others run until told to stop. Any of them
    # exiting ends the run, as fear-ros launch does, so a crash never leaves the others waiting.
    handlers = [
        RegisterEventHandler(OnProcessExit(target_action=node, on_exit=[Shutdown(reason=f"{label} exited")]))
        for label, node in nodes.items()
        if label not in KEEP_RUNNING_WITHOUT
    ]
    # What fear-ros launch prints before starting (a numbered folder, the catastrophe rule it picked, wiring).
    notes = [LogInfo(msg=f"[fear_ros] {note}") for note in plan.notes]
    return [*notes, *nodes.values(), *handlers]


def generate_launch_description():
    arguments = [DeclareLaunchArgument(name, default_value="", description=text) for name, text in ARGUMENTS.items()]
    return LaunchDescription([*arguments, OpaqueFunction(function=launch_nodes)])
