"""Start env_node, fear_node and agent_node on one experiment parameter file (full ROS 2 installs).

    ros2 launch fear_ros fear_pipeline.launch.py
    ros2 launch fear_ros fear_pipeline.launch.py config:=/abs/path/cartpole.yaml namespace:=robot1
    ros2 launch fear_ros fear_pipeline.launch.py fear_factor:=0 seed:=3 output_dir:=runs/dqn_seed3

Machines without ``ros2 launch`` use ``fear-ros launch config/<exp>.yaml`` (fear_ros/launcher.py),
which reads the same file. The run ends when agent_node exits after ``total_steps``: the launch
then shuts down, SIGINT reaches fear_node, and it writes its final fear.pt on the way out.
"""

# ruff would sort `launch` as first-party (this folder is called launch/); it is ROS 2's launch package.
import os  # noqa: I001

import yaml
from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, OpaqueFunction, RegisterEventHandler, Shutdown
from launch.event_handlers import OnProcessExit
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node

PACKAGE = "fear_ros"
#: The console scripts of setup.py, one node each; the node name is the executable's name, so the
#: parameter-file sections ``/**/env_node`` etc. match in any namespace.
NODE_EXECUTABLES = ("env_node", "fear_node", "agent_node")
DEFAULT_CONFIG = "adventure_seeker.yaml"
#: AgentConfig.output_dir's default, used when the parameter file names none.
FALLBACK_OUTPUT_DIR = "runs/latest"

#: Optional overrides (empty = keep the parameter file's value): launch argument -> (nodes, type).
OVERRIDES = {
    "seed": (NODE_EXECUTABLES, int),
    "fear_factor": (("agent_node",), float),
    "total_steps": (("agent_node",), int),
}


def config_output_dir(config_path: str) -> str:
    """The agent's ``output_dir`` in a parameter file (fear_node has none there, so it gets this one)."""
    with open(config_path) as stream:
        document = yaml.safe_load(stream) or {}
    for section in ("/**/agent_node", "agent_node"):
        parameters = (document.get(section) or {}).get("ros__parameters") or {}
        if parameters.get("output_dir"):
            return str(parameters["output_dir"])
    return FALLBACK_OUTPUT_DIR


def launch_nodes(context, *args, **kwargs):
    """The three nodes and the shutdown rule, once the launch arguments are known."""
    config = os.path.abspath(LaunchConfiguration("config").perform(context))
    if not os.path.isfile(config):
        raise RuntimeError(f"config:={config} is not a file")
    output_dir = LaunchConfiguration("output_dir").perform(context) or config_output_dir(config)
    # Later parameter entries win over the file: results of fear_node and agent_node go to one folder.
    extra = {name: {} for name in NODE_EXECUTABLES}
    extra["fear_node"]["output_dir"] = extra["agent_node"]["output_dir"] = os.path.abspath(output_dir)
    extra["agent_node"]["source"] = "ros2 launch"
    for argument, (targets, cast) in OVERRIDES.items():
        text = LaunchConfiguration(argument).perform(context)
        if not text:
            continue
        try:
            value = cast(text)
        except ValueError:
            raise RuntimeError(f"{argument}:={text} is not a {cast.__name__}") from None
        for name in targets:
            extra[name][argument] = value

    nodes = {
        name: Node(
            package=PACKAGE,
            executable=name,
            name=name,
            namespace=LaunchConfiguration("namespace"),
            parameters=[config, extra[name]] if extra[name] else [config],
            output="screen",
        )
        for name in NODE_EXECUTABLES
    }
    # agent_node exits by itself after total_steps; env_node and fear_node run until told to stop.
    # Any node exiting ends the run, as fear-ros launch does, so a crash never leaves the others waiting.
    handlers = [
        RegisterEventHandler(OnProcessExit(target_action=node, on_exit=[Shutdown(reason=f"{name} exited")]))
        for name, node in nodes.items()
    ]
    return [*nodes.values(), *handlers]


def generate_launch_description():
    default_config = os.path.join(get_package_share_directory(PACKAGE), "config", DEFAULT_CONFIG)
    arguments = [
        DeclareLaunchArgument(
            "config", default_value=default_config, description="Experiment parameter file (config/<exp>.yaml)."
        ),
        DeclareLaunchArgument(
            "namespace", default_value="", description="Namespace of all three nodes and their topics, e.g. robot1."
        ),
        DeclareLaunchArgument(
            "output_dir",
            default_value="",
            description="Folder for metrics.csv, summary.json, curves.png, agent.pt and fear.pt "
            "(empty: the config's agent_node output_dir, relative to the current directory).",
        ),
        DeclareLaunchArgument("seed", default_value="", description="Override the experiment seed (empty: config)."),
        DeclareLaunchArgument(
            "fear_factor", default_value="", description="Override lambda; 0 is the DQN baseline (empty: config)."
        ),
        DeclareLaunchArgument("total_steps", default_value="", description="Override total_steps (empty: config)."),
    ]
    return LaunchDescription([*arguments, OpaqueFunction(function=launch_nodes)])
