"""The one reader and writer of ROS 2 parameter files: experiment files, a run's params.yaml, overrides.

One experiment file in ``config/`` is a ROS 2 parameter file::

    /**:
      ros__parameters: {...}      # CommonConfig: read by every node
    /**/env_node:
      ros__parameters: {...}      # EnvConfig + EnvNodeOptions
    /**/fear_node:
      ros__parameters: {...}      # FearConfig + FearNodeOptions
    /**/agent_node:
      ros__parameters: {...}      # AgentConfig + AgentNodeOptions
    /**/robot_sim_node:           # optional: other nodes of the run (the simulated robot, the shield, ...)
      ros__parameters: {...}

Everything a file says survives a read and a write — the dataclass fields, the ROS built-ins such as
``use_sim_time``, the other nodes' sections — so no writer can drop a key another one keeps.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from fear_ros.config.bag_input import BAG_INPUT_SECTION, BagInput, bag_input_from_dict
from fear_ros.config.experiment import (
    AgentConfig,
    CommonConfig,
    EnvConfig,
    ExperimentConfig,
    FearConfig,
)
from fear_ros.config.fields import ConfigError, coerce, field_names, unknown_name_message, validate
from fear_ros.config.node_options import (
    AgentNodeOptions,
    BagEnvNodeOptions,
    EnvNodeOptions,
    FearNodeOptions,
    RecorderOptions,
    RobotSimNodeOptions,
    WanderNodeOptions,
    WorldConfig,
)
from fear_ros.config.shield_options import ShieldNodeOptions

#: ROS parameter-file section that applies to every node.
COMMON_SECTION = "/**"

#: Parameter-file section of each part of the experiment. ``/**/env_node`` (not ``env_node``)
#: so the section still applies when a node runs in a namespace (``-r __ns:=/robot1``).
#: A node's section holds its experiment part and its node options (two dataclasses, one section).
SECTIONS: dict[str, str] = {
    "common": COMMON_SECTION,
    "env": "/**/env_node",
    "fear": "/**/fear_node",
    "agent": "/**/agent_node",
    "env_node": "/**/env_node",
    "fear_node": "/**/fear_node",
    "agent_node": "/**/agent_node",
}

PART_CLASSES: dict[str, type] = {
    "common": CommonConfig,
    "env": EnvConfig,
    "fear": FearConfig,
    "agent": AgentConfig,
    "env_node": EnvNodeOptions,
    "fear_node": FearNodeOptions,
    "agent_node": AgentNodeOptions,
}

#: Parameters every rclpy node has; allowed in any section, not part of the dataclasses.
ROS_NODE_PARAMETERS = frozenset({"use_sim_time"})

#: Sections of other nodes an experiment file may carry (stand-in env nodes, tools). Those with
#: dataclasses here are checked when the file is read; the others when their node starts.
OTHER_NODE_SECTIONS = ("robot_sim_node", "recorder_node", "bag_env_node", "shield_node", "wander_node")
OTHER_NODE_OPTIONS: dict[str, tuple[type, ...]] = {
    "robot_sim_node": (RobotSimNodeOptions, WorldConfig),
    "recorder_node": (RecorderOptions,),
    "bag_env_node": (BagEnvNodeOptions, BagInput),
    "wander_node": (WanderNodeOptions,),
    "shield_node": (ShieldNodeOptions,),
}


def node_section(name: str) -> str:
    """``agent_node`` -> ``/**/agent_node``: the section that reaches the node in any namespace."""
    return f"/**/{name}"


@dataclass
class ParameterFile:
    """A whole parameter file, typed: the experiment, other nodes' sections, and ROS built-ins per section."""

    experiment: ExperimentConfig = field(default_factory=ExperimentConfig)
    #: ``robot_sim_node`` -> its ``ros__parameters`` (checked against its dataclasses where they are known).
    other_nodes: dict[str, dict[str, Any]] = field(default_factory=dict)
    #: Section (``/**``, ``/**/agent_node``) -> the ROS built-in parameters it sets, e.g. ``use_sim_time``.
    ros_parameters: dict[str, dict[str, Any]] = field(default_factory=dict)
    #: The file's ``bag_input`` section (the topics of its bags, for ``fear-ros fear-from-bag``): not a
    #: node section, so it is left out of :meth:`to_dict`, which rcl reads (it refuses such a section).
    bag_input: dict[str, Any] | None = None

    def to_dict(self) -> dict[str, Any]:
        """The file as ``yaml.safe_load`` would give it back (inverse of :func:`parameter_file_from_dict`)."""
        document = experiment_to_dict(self.experiment)
        for name, values in self.other_nodes.items():
            document[node_section(name)] = {"ros__parameters": dict(values)}
        for section, values in self.ros_parameters.items():
            document.setdefault(section, {"ros__parameters": {}})["ros__parameters"].update(values)
        return document

    def node_parameters(self, name: str) -> dict[str, Any]:
        """The parameters of one node's own section as written by :meth:`to_dict` (a copy)."""
        return dict(self.to_dict().get(node_section(name), {}).get("ros__parameters", {}))

    def uses_sim_time(self, name: str) -> bool:
        """Whether node ``name`` runs on ``/clock`` (its own section wins over ``/**``)."""
        own = self.ros_parameters.get(node_section(name), {})
        return bool(own.get("use_sim_time", self.ros_parameters.get(COMMON_SECTION, {}).get("use_sim_time", False)))


def _section(document: dict[str, Any], section: str) -> dict[str, Any]:
    """The ``ros__parameters`` of a section, accepting the plain node name (``env_node``) too."""
    plain = section.removeprefix("/**/")
    if section in document and plain in document and section != plain:
        raise ConfigError(f"both '{section}' and '{plain}' sections given; keep one")
    body = document.get(section, document.get(plain)) or {}
    if not isinstance(body, dict) or not isinstance(body.get("ros__parameters", {}) or {}, dict):
        raise ConfigError(f"section '{section}' must be a mapping with a 'ros__parameters' mapping")
    return dict(body.get("ros__parameters", {}) or {})


def _reject_unknown(values: dict[str, Any], known: set[str], section: str) -> None:
    unknown = sorted(set(values) - known - ROS_NODE_PARAMETERS)
    if unknown:
        hints = "; ".join(unknown_name_message(name, known) for name in unknown)
        raise ConfigError(f"section '{section}': {hints}")


def parameter_file_from_dict(document: dict[str, Any]) -> ParameterFile:
    """Build and validate a :class:`ParameterFile` from a parsed ROS parameter file."""
    allowed = {*SECTIONS.values(), *map(node_section, OTHER_NODE_SECTIONS)}
    allowed |= {name.removeprefix("/**/") for name in allowed} | {BAG_INPUT_SECTION}
    unknown = sorted(set(document) - allowed)
    if unknown:
        raise ConfigError(f"unknown section(s) {unknown}; expected {sorted(set(SECTIONS.values()))}")
    parts: dict[str, Any] = {}
    ros_parameters: dict[str, dict[str, Any]] = {}
    for section in dict.fromkeys(SECTIONS.values()):
        values = _section(document, section)
        owners = [part for part, name in SECTIONS.items() if name == section]
        _reject_unknown(values, field_names(*(PART_CLASSES[part] for part in owners)), section)
        for part in owners:
            parts[part] = coerce(PART_CLASSES[part], values, section)
        builtins = {key: values[key] for key in ROS_NODE_PARAMETERS if key in values}
        if builtins:
            ros_parameters[section] = builtins
    other_nodes: dict[str, dict[str, Any]] = {}
    for name in OTHER_NODE_SECTIONS:
        if node_section(name) in document or name in document:
            other_nodes[name] = values = _section(document, node_section(name))
            classes = OTHER_NODE_OPTIONS.get(name)
            if classes:
                _reject_unknown(values, field_names(*classes), node_section(name))
                for cls in classes:
                    validate(coerce(cls, values, node_section(name)))
    bag_input = document.get(BAG_INPUT_SECTION)
    if bag_input is not None:
        bag_input_from_dict(bag_input)
    experiment = ExperimentConfig(**parts)
    validate(experiment)
    return ParameterFile(experiment, other_nodes, ros_parameters, bag_input)


def read_yaml_mapping(path: str | Path) -> dict[str, Any]:
    """A YAML file that must hold a mapping; :class:`ConfigError` in one line otherwise."""
    path = Path(path)
    try:
        document = yaml.safe_load(path.read_text()) or {}
    except FileNotFoundError:
        raise ConfigError(f"{path}: no such file") from None
    except (OSError, UnicodeDecodeError) as err:
        raise ConfigError(f"{path}: cannot be read ({err})") from None
    except yaml.YAMLError as err:
        raise ConfigError(f"{path}: not valid YAML: {err}") from None
    if not isinstance(document, dict):
        raise ConfigError(f"{path}: expected a mapping of node sections")
    return document


def read_parameter_file(path: str | Path) -> ParameterFile:
    """Read an experiment parameter file (``config/<exp>.yaml``), every key checked."""
    document = read_yaml_mapping(path)
    try:
        return parameter_file_from_dict(document)
    except ConfigError as err:
        raise ConfigError(f"{path}: {err}") from None


class _NoAliasDumper(yaml.SafeDumper):
    """rcl refuses YAML aliases (``&id001``), which PyYAML writes for an object used twice."""

    def ignore_aliases(self, data: Any) -> bool:
        return True


def dump_parameters(document: dict[str, Any]) -> str:
    """A parameter document as YAML that rcl reads (no aliases, sections in the given order)."""
    return yaml.dump(document, Dumper=_NoAliasDumper, sort_keys=False)


def write_parameter_file(document: ParameterFile | dict[str, Any], path: str | Path) -> Path:
    """Write ``document`` where rcl (``--params-file``) and :func:`read_parameter_file` can read it."""
    if isinstance(document, ParameterFile):
        document = document.to_dict()
    path = Path(path)
    path.write_text(dump_parameters(document))
    return path


def experiment_from_dict(document: dict[str, Any]) -> ExperimentConfig:
    """Build and validate an :class:`ExperimentConfig` from a parsed ROS parameter file."""
    return parameter_file_from_dict(document).experiment


def load_experiment(path: str | Path) -> ExperimentConfig:
    """The experiment of a parameter file (``config/<exp>.yaml``)."""
    return read_parameter_file(path).experiment


def load_bag_input(config_path: str | Path | None, overrides: dict[str, Any] | None = None) -> BagInput:
    """The ``bag_input`` section of a parameter file (if any), with ``overrides`` applied on top."""
    values: dict[str, Any] = {}
    if config_path is not None:
        document = read_yaml_mapping(config_path)
        values.update(document.get(BAG_INPUT_SECTION) or {})
    values.update({k: v for k, v in (overrides or {}).items() if v is not None})
    return bag_input_from_dict(values)


def experiment_to_dict(config: ExperimentConfig) -> dict[str, Any]:
    """The parameter-file form of ``config`` (inverse of :func:`experiment_from_dict`)."""
    document: dict[str, Any] = {}
    for part, section in SECTIONS.items():
        document.setdefault(section, {"ros__parameters": {}})["ros__parameters"].update(
            dataclasses.asdict(getattr(config, part))
        )
    return document


def with_overrides(
    config: ExperimentConfig,
    steps: int | None = None,
    fear_factor: float | None = None,
    seed: int | None = None,
    output_dir: str | None = None,
) -> ExperimentConfig:
    """``config`` with the command-line overrides every entry point offers (None keeps a value); validated."""
    agent_changes = {"total_steps": steps, "fear_factor": fear_factor, "output_dir": output_dir}
    agent = dataclasses.replace(config.agent, **{k: v for k, v in agent_changes.items() if v is not None})
    common = config.common if seed is None else dataclasses.replace(config.common, seed=seed)
    config = dataclasses.replace(config, agent=agent, common=common)
    validate(config)
    return config
