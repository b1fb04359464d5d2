"""Start env_node, fear_node and agent_node on one experiment parameter file (full ROS 2 installs).

    ros2 launch fear_ros fear_pipeline.launch.py
    ros2 launch fear_ros fear_pipeline.launch.py config:=/abs/path/cartpole.yaml namespace:=robot1
    ros2 launch fear_ros fear_pipeline.launch.py fear_factor:=0 seed:=3 output_dir:=runs/dqn_seed3

Machines without ``ros2 launch`` use ``fear-ros launch config/<exp>.yaml`` (fear_ros/launcher.py),
which reads the same file. Like it, this writes the run's complete parameter file (the config with
the overrides) to ``<output_dir>/params.yaml`` and starts all three nodes on it. The run ends when
agent_node exits after ``total_steps``: the launch then shuts down, SIGINT reaches fear_node, and
it writes its final fear.pt on the way out.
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
#: Parameter-file section of every node, and of one node in any namespace (as fear_ros/config.py writes them).
COMMON_SECTION = "/**"

#: Optional overrides (empty = keep the parameter file's value): launch argument -> (section, type).
OVERRIDES = {
    "seed": (COMMON_SECTION, int),
    "fear_factor": ("/**/agent_node", float),
    "total_steps": ("/**/agent_node", int),
}


def node_section(name: str) -> str:
    return f"/**/{name}"


def normalized_sections(document: dict) -> dict:
    """The parameter file with plain node sections (``agent_node``) written ``/**/agent_node``.

    A plain name only matches the node in the root namespace; ``/**/`` matches it in any namespace.
    """
    sections = {}
    for key, body in document.items():
        key = node_section(key) if key in NODE_EXECUTABLES else key
        if key in sections:
            raise RuntimeError(f"the parameter file has both '{key}' and its plain form; keep one")
        sections[key] = {"ros__parameters": dict((body or {}).get("ros__parameters") or {})}
    for key in (COMMON_SECTION, *map(node_section, NODE_EXECUTABLES)):
        sections.setdefault(key, {"ros__parameters": {}})
    return sections


def launch_nodes(context, *args, **kwargs):
    """Write the run's parameter file (config + overrides), then start the nodes on it."""
    config = os.path.abspath(LaunchConfiguration("config").perform(context))
    if not os.path.isfile(config):
        raise RuntimeError(f"config:={config} is not a file")
    with open(config) as stream:
        document = yaml.safe_load(stream) or {}
    if not isinstance(document, dict):
        raise RuntimeError(f"config:={config} is not a ROS 2 parameter file (a mapping of node sections)")
    sections = normalized_sections(document)

    # Overrides go into the node sections themselves: rcl applies a node's own section after the
    # global ones, so a `/**` override (or a `-p`) would lose to a value the config sets for that node.
    def section(name: str) -> dict:
        return sections[name]["ros__parameters"]

    for argument, (name, cast) in OVERRIDES.items():
        text = LaunchConfiguration(argument).perform(context)
        if text:
            try:
                section(name)[argument] = cast(text)
            except ValueError:
                raise RuntimeError(f"{argument}:={text} is not a {cast.__name__}") from None
    agent = section(node_section("agent_node"))
    output_dir = LaunchConfiguration("output_dir").perform(context) or agent.get("output_dir") or FALLBACK_OUTPUT_DIR
    output_dir = os.path.abspath(output_dir)
    # fear_node's output_dir is not an experiment parameter: give it the agent's, so results share one folder.
    agent["output_dir"] = section(node_section("fear_node"))["output_dir"] = output_dir
    agent["source"] = "ros2 launch"
    os.makedirs(output_dir, exist_ok=True)
    params_path = os.path.join(output_dir, "params.yaml")
    with open(params_path, "w") as stream:
        yaml.safe_dump(sections, stream, sort_keys=False)

    nodes = {
        name: Node(
            package=PACKAGE,
            executable=name,
            name=name,
            namespace=LaunchConfiguration("namespace"),
            parameters=[params_path],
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
