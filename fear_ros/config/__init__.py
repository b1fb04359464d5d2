"""Every option of fear_ros, typed, in one package; the one reader and writer of parameter files.

- :mod:`fear_ros.config.fields`: ``param`` fields (help, range, choices), validation, coercion.
- :mod:`fear_ros.config.experiment`: the experiment (``CommonConfig``, ``EnvConfig``, ``FearConfig``,
  ``AgentConfig``) that the trainer and the nodes share.
- :mod:`fear_ros.config.node_options`: each node's deployment options (and the simulated robot's).
- :mod:`fear_ros.config.bag_input`: which topics of a bag hold states, catastrophes and episodes.
- :mod:`fear_ros.config.parameter_file`: ROS 2 parameter files in and out, nothing dropped.

The ROS nodes declare their parameters from these dataclasses (``fear_ros.nodes.parameters``), so
names, defaults, ranges and help text live once.
"""

from fear_ros.config.bag_input import BAG_INPUT_SECTION, BagInput, bag_input_from_dict
from fear_ros.config.experiment import AgentConfig, CommonConfig, EnvConfig, ExperimentConfig, FearConfig
from fear_ros.config.fields import ConfigError, coerce, field_names, param, unknown_name_message, validate
from fear_ros.config.node_options import (
    BAG_CHUNK_BYTES,
    BAG_FLUSH_INTERVAL_S,
    BAG_STORAGES,
    DEFAULT_RECORDED_TOPICS,
    AgentNodeOptions,
    BagEnvNodeOptions,
    EnvNodeOptions,
    FearNodeOptions,
    PublisherTrustOptions,
    RecorderOptions,
    RobotSimNodeOptions,
    WorldConfig,
)
from fear_ros.config.parameter_file import (
    COMMON_SECTION,
    OTHER_NODE_SECTIONS,
    ROS_NODE_PARAMETERS,
    SECTIONS,
    ParameterFile,
    dump_parameters,
    experiment_from_dict,
    experiment_to_dict,
    load_bag_input,
    load_experiment,
    node_section,
    parameter_file_from_dict,
    read_parameter_file,
    read_yaml_mapping,
    with_overrides,
    write_parameter_file,
)
from fear_ros.config.shield_options import (
    MAX_COMMAND_FACTOR,
    SHIELD_COMMAND_TYPES,
    SHIELD_MODES,
    ShieldNodeOptions,
    ShieldOptions,
)

#: Old name of :func:`fear_ros.config.fields.coerce` (fear_ros.bag.records uses it).
_coerce = coerce

__all__ = [
    "BAG_CHUNK_BYTES",
    "BAG_FLUSH_INTERVAL_S",
    "BAG_INPUT_SECTION",
    "BAG_STORAGES",
    "DEFAULT_RECORDED_TOPICS",
    "BagEnvNodeOptions",
    "BagInput",
    "RecorderOptions",
    "bag_input_from_dict",
    "load_bag_input",
    "COMMON_SECTION",
    "OTHER_NODE_SECTIONS",
    "ROS_NODE_PARAMETERS",
    "SECTIONS",
    "AgentConfig",
    "AgentNodeOptions",
    "CommonConfig",
    "ConfigError",
    "EnvConfig",
    "EnvNodeOptions",
    "ExperimentConfig",
    "FearConfig",
    "FearNodeOptions",
    "ParameterFile",
    "PublisherTrustOptions",
    "RobotSimNodeOptions",
    "SHIELD_COMMAND_TYPES",
    "SHIELD_MODES",
    "MAX_COMMAND_FACTOR",
    "ShieldNodeOptions",
    "ShieldOptions",
    "WorldConfig",
    "coerce",
    "dump_parameters",
    "experiment_from_dict",
    "experiment_to_dict",
    "field_names",
    "load_experiment",
    "node_section",
    "param",
    "parameter_file_from_dict",
    "read_parameter_file",
    "read_yaml_mapping",
    "unknown_name_message",
    "validate",
    "with_overrides",
    "write_parameter_file",
]
