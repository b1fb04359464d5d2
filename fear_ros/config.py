"""Typed configuration shared by the reference trainer and the ROS nodes.

One experiment file in ``config/`` is a ROS 2 parameter file::

    /**:
      ros__parameters: {...}      # CommonConfig: read by every node
    env_node:
      ros__parameters: {...}      # EnvConfig
    fear_node:
      ros__parameters: {...}      # FearConfig
    agent_node:
      ros__parameters: {...}      # AgentConfig

Each section maps onto one dataclass below; the ROS nodes declare their parameters
from these dataclasses (``fear_ros.nodes.parameters``) and the trainer reads the same
file with :func:`load_experiment`, so names, defaults, ranges and help text live once.
"""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

#: ROS parameter-file section that applies to every node.
COMMON_SECTION = "/**"


def param(
    default: Any,
    help: str,
    low: float | None = None,
    high: float | None = None,
    choices: tuple[str, ...] | None = None,
) -> Any:
    """A dataclass field carrying its help text and allowed range (used for ROS descriptors)."""
    metadata = {"help": help, "low": low, "high": high, "choices": choices}
    if isinstance(default, list):
        return field(default_factory=lambda: list(default), metadata=metadata)
    return field(default=default, metadata=metadata)


@dataclass
class CommonConfig:
    """Parameters every node must agree on."""

    seed: int = param(0, "Master random seed: env, networks, exploration and sampling.", 0, 2**31 - 1)
    hidden_sizes: list[int] = param([128], "Hidden layer widths of the MLP shared by the Q-network and the fear model.")
    fear_sync_interval: int = param(
        100,
        "The agent's fear-model replica is refreshed every this many env steps "
        "(the fear node publishes a snapshot at the same steps).",
        1,
        1_000_000,
    )
    device: str = param(
        "auto", "Torch device: 'auto' (CUDA when present), 'cpu' or 'cuda'.", choices=("auto", "cpu", "cuda")
    )
    torch_threads: int = param(1, "torch.set_num_threads per process (1 keeps runs deterministic).", 1, 256)


@dataclass
class EnvConfig:
    """The environment and how its catastrophes are signalled."""

    env_id: str = param("fear_ros/AdventureSeeker-v0", "Gymnasium id (built-ins, ALE/<Game>-v5, or any registered id).")
    env_kwargs: str = param("{}", "JSON object of extra keyword arguments for gymnasium.make.")
    env_modules: list[str] = param(
        [""], "Python modules imported before gymnasium.make, so third-party envs can register ('' = none)."
    )
    max_episode_steps: int = param(
        0, "Time limit (truncation) in env steps; 0 keeps the environment's own limit.", 0, 100_000_000
    )
    catastrophe: str = param(
        "auto",
        "Catastrophe signal: 'auto' (built-in labelling by env id), 'terminated', 'lives', or 'info:<key>'.",
    )
    reward_clip: float = param(0.0, "Clip rewards to [-c, c]; 0 disables (Atari uses 1).", 0.0, 1e9)
    noop_max: int = param(30, "Atari: up to this many no-op actions at reset.", 0, 1000)
    repeat_action_probability: float = param(0.25, "Atari: sticky-action probability (ALE v5 default 0.25).", 0.0, 1.0)


@dataclass
class FearConfig:
    """The fear model F and its danger/safe buffers (Algorithm 1, D_D and D_S)."""

    fear_radius: int = param(5, "k_r: states this close before a catastrophe are dangerous.", 1, 100_000)
    danger_capacity: int = param(100_000, "Maximum states kept in the danger buffer D_D.", 1, 100_000_000)
    safe_capacity: int = param(100_000, "Maximum states kept in the safe buffer D_S.", 1, 100_000_000)
    buffer_policy: str = param(
        "fifo", "How a full danger/safe buffer makes room: 'fifo' or 'reservoir'.", choices=("fifo", "reservoir")
    )
    fear_batch_size: int = param(32, "Fear minibatch size, drawn half from D_D and half from D_S.", 2, 65_536)
    fear_learning_rate: float = param(1e-3, "Adam learning rate of the fear model.", 1e-8, 1.0)
    fear_warmup_steps: int = param(0, "Env steps before the first fear update.", 0, 100_000_000)
    fear_train_frequency: int = param(1, "One fear update every this many env steps.", 1, 1_000_000)
    holdout_fraction: float = param(
        0.1, "Share of labelled states kept out of training to measure fear accuracy.", 0.0, 0.5
    )


@dataclass
class AgentConfig:
    """The DQN learner with the intrinsic-fear target, and the run around it."""

    fear_factor: float = param(40.0, "lambda: penalty weight of F(s'); 0 gives the plain DQN baseline.", 0.0, 1e6)
    phase_in_steps: int = param(1000, "k_lambda: lambda_t = min(lambda, lambda * t / k_lambda).", 1, 1_000_000_000)
    gamma: float = param(0.99, "Discount factor.", 0.0, 1.0)
    learning_rate: float = param(1e-3, "Q-network learning rate.", 1e-8, 1.0)
    optimizer: str = param("adam", "Q-network optimiser: 'adam' or 'rmsprop'.", choices=("adam", "rmsprop"))
    batch_size: int = param(32, "Q-learning minibatch size.", 1, 65_536)
    replay_capacity: int = param(100_000, "Replay buffer capacity (transitions).", 1, 100_000_000)
    learning_starts: int = param(1000, "Env steps before the first Q update.", 0, 100_000_000)
    train_frequency: int = param(1, "One Q update every this many env steps.", 1, 1_000_000)
    target_update_interval: int = param(500, "Env steps between target-network syncs.", 1, 100_000_000)
    epsilon_start: float = param(1.0, "Initial exploration rate.", 0.0, 1.0)
    epsilon_end: float = param(0.05, "Final exploration rate.", 0.0, 1.0)
    epsilon_decay_steps: int = param(10_000, "Env steps over which epsilon decays linearly.", 1, 1_000_000_000)
    max_grad_norm: float = param(10.0, "Gradient-norm clip for the Q-network; 0 disables.", 0.0, 1e9)
    double_dqn: bool = param(False, "Use the Double DQN target (online argmax, target value).")
    catastrophe_is_terminal: bool = param(
        True, "A catastrophe ends bootstrapping (life loss as terminal, the usual DQN practice)."
    )
    total_steps: int = param(20_000, "Env steps to train for.", 1, 10_000_000_000)
    checkpoint_interval: int = param(10_000, "Env steps between checkpoints (0 = only at the end).", 0, 10_000_000_000)
    output_dir: str = param("runs/latest", "Where metrics.csv, summary.json, curves.png and checkpoints go.")


@dataclass
class EnvNodeOptions:
    """Parameters of env_node beyond the experiment's EnvConfig."""

    wait_for_subscribers: int = param(
        2,
        "Start the first episode once this many nodes take the records (step_record, or all four plain topics).",
        0,
        1000,
    )
    step_log_path: str = param("", "If set, append every published record as a JSON line here (tests, audits).")
    robot_index: int = param(
        0, "Offsets the env seed, so several env nodes (robots) sharing one experiment seed differ.", 0, 10_000
    )


@dataclass
class PublisherTrustOptions:
    """Who may publish on the topics where a rogue would do harm (``fear_ros.nodes.publisher_guard``)."""

    trusted_record_publishers: list[str] = param(
        ["env_node", "agent_node", "bag_env_node"],
        "Nodes that may publish the record topics (step_record, observation, reward, catastrophe, episode_event, "
        "env_info), one publisher each per topic ('/ns/name' for one namespace only); any other publisher is "
        "warned about.",
    )
    trusted_fear_publishers: list[str] = param(
        ["fear_node"], "Nodes that may publish danger and fear_model, one publisher each per topic."
    )
    strict_publishers: bool = param(
        False,
        "Ignore every message on a guarded topic while it has an unexpected publisher (a quarantine: "
        "graph introspection cannot tell one publisher's messages from another's; SROS2 authenticates them).",
    )


@dataclass
class FearNodeOptions(PublisherTrustOptions):
    """Parameters of fear_node beyond the experiment's FearConfig."""

    output_dir: str = param("runs/latest", "Directory for fear.pt (the danger and safe buffers and the model).")
    fear_checkpoint_interval: int = param(10_000, "Env steps between checkpoints (0 = only on exit).", 0, 10**12)
    initial_fear_checkpoint: str = param("", "Start from this fear.pt (buffers and model), e.g. a previous run.")
    resume: bool = param(
        False,
        "Continue from output_dir's fear.pt and danger log (after a crash; the launcher's --respawn sets it). "
        "Off: a previous danger log there is moved aside to danger_log.bin.prev.",
    )
    record_sources: list[str] = param(
        [""],
        "Topic prefixes of the env nodes to learn from, e.g. [robot1, robot2] ('' = this namespace); "
        "each keeps its own fear segments so danger labels never mix robots.",
    )


@dataclass
class AgentNodeOptions(PublisherTrustOptions):
    """Parameters of agent_node beyond the experiment's AgentConfig."""

    snapshot_timeout_s: float = param(
        10.0,
        "Lockstep: seconds to wait for the fear snapshot due at a sync step before training on the "
        "older replica (counted as a stale sync).",
        0.0,
        3600.0,
    )
    source: str = param("multi-process", "How this run is deployed, written into summary.json.")
    resume: bool = param(False, "Continue from output_dir's agent.pt (after a crash; --respawn sets it).")
    record_sources: list[str] = param(
        [""],
        "Topic prefixes of the env nodes this learner drives, e.g. [robot1, robot2] ('' = this namespace); "
        "one shared replay, one episode and transition chain per source.",
    )
    stepping: str = param(
        "lockstep",
        "'lockstep': one env step per action (env_node); 'realtime': tick a robot stack at control_rate_hz.",
        choices=("lockstep", "realtime"),
    )
    control_rate_hz: float = param(10.0, "Real-time: agent ticks per second of ROS time.", 0.01, 10_000.0)
    max_state_age_s: float = param(
        0.5, "Real-time: a state part older than this is stale; the safe command is sent instead.", 0.0, 3600.0
    )
    state_topics: str = param("[]", "Real-time: JSON list of state parts (see msg_adapters.composite).")
    catastrophe_rule: str = param('{"kind": "bool_topic", "topic": "bumper"}', "Real-time: JSON catastrophe rule.")
    reward_rule: str = param('{"kind": "float_topic", "topic": "reward"}', "Real-time: JSON reward rule.")
    twist_table: str = param("[[0.0, 0.0]]", "Real-time: JSON list of [linear_x, angular_z] per action index.")
    command_topic: str = param("cmd_vel", "Real-time: where geometry_msgs/Twist commands go.")
    reset_service: str = param("reset", "Real-time: std_srvs/Empty service called after an episode ends ('' = none).")
    reset_signal_topic: str = param("", "Real-time: without a service, wait for a std_msgs/Empty here ('' = none).")
    max_episode_ticks: int = param(0, "Real-time: time limit of an episode in ticks (0 = none).", 0, 10**9)
    tick_record_source: str = param(
        "ticks",
        "Real-time: the agent publishes its ticks as records under this prefix (ticks/step_record, ...) "
        "for fear_node (record_sources: [ticks]); a prefix keeps them apart from the robot's own topics.",
    )
    stamp_source: str = param(
        "header",
        "Real-time: a reading's age counts from its header stamp ('header', headerless types use "
        "receive time) or from when it arrived ('receive').",
        choices=("header", "receive"),
    )


@dataclass
class ExperimentConfig:
    """Everything one experiment needs, as read from a parameter file."""

    common: CommonConfig = field(default_factory=CommonConfig)
    env: EnvConfig = field(default_factory=EnvConfig)
    fear: FearConfig = field(default_factory=FearConfig)
    agent: AgentConfig = field(default_factory=AgentConfig)
    env_node: EnvNodeOptions = field(default_factory=EnvNodeOptions)
    fear_node: FearNodeOptions = field(default_factory=FearNodeOptions)
    agent_node: AgentNodeOptions = field(default_factory=AgentNodeOptions)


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

#: Parameters every rclpy node has; allowed in any section, not part of the dataclasses.
ROS_NODE_PARAMETERS = frozenset({"use_sim_time"})

#: Sections of other nodes an experiment file may carry (stand-in env nodes, tools); each such node
#: validates its own section when it starts.
OTHER_NODE_SECTIONS = ("robot_sim_node", "recorder_node", "bag_env_node")


def _section(document: dict[str, Any], section: str) -> dict[str, Any]:
    """The ``ros__parameters`` of a section, accepting the plain node name (``env_node``) too."""
    plain = section.removeprefix("/**/")
    if section in document and plain in document and section != plain:
        raise ConfigError(f"both '{section}' and '{plain}' sections given; keep one")
    body = document.get(section, document.get(plain)) or {}
    return body.get("ros__parameters", {}) or {}


class ConfigError(ValueError):
    """A configuration value is missing, unknown, of the wrong type or out of range."""


def validate(config: Any) -> None:
    """Raise :class:`ConfigError` naming the first field outside its declared range or choices."""
    for f in dataclasses.fields(config):
        value = getattr(config, f.name)
        meta = f.metadata
        if dataclasses.is_dataclass(value):
            validate(value)
            continue
        low, high, choices = meta.get("low"), meta.get("high"), meta.get("choices")
        if isinstance(value, (int, float)) and not isinstance(value, bool):
            if value != value:  # NaN
                raise ConfigError(f"parameter '{f.name}' is NaN")
            if (low is not None and value < low) or (high is not None and value > high):
                raise ConfigError(f"parameter '{f.name}' = {value} is outside the allowed range [{low}, {high}]")
        if choices is not None and value not in choices:
            raise ConfigError(f"parameter '{f.name}' = {value!r} is not one of {list(choices)}")
    if isinstance(config, EnvConfig):
        try:
            kwargs = json.loads(config.env_kwargs)
        except json.JSONDecodeError as err:
            raise ConfigError(f"parameter 'env_kwargs' is not valid JSON: {err}") from None
        if not isinstance(kwargs, dict):
            raise ConfigError("parameter 'env_kwargs' must be a JSON object")
        if not (config.catastrophe in ("auto", "terminated", "lives") or config.catastrophe.startswith("info:")):
            raise ConfigError(
                f"parameter 'catastrophe' = {config.catastrophe!r} "
                "must be 'auto', 'terminated', 'lives' or 'info:<key>'"
            )
    if isinstance(config, CommonConfig) and (not config.hidden_sizes or min(config.hidden_sizes) < 1):
        raise ConfigError(f"parameter 'hidden_sizes' = {config.hidden_sizes} must be non-empty positive widths")


def _coerce(cls: type, values: dict[str, Any], section: str) -> Any:
    """Build ``cls`` from the entries of ``values`` it owns, rejecting wrong types."""
    kwargs = {}
    defaults = cls()
    for f in dataclasses.fields(cls):
        if f.name not in values:
            continue
        value, default = values[f.name], getattr(defaults, f.name)
        if isinstance(default, bool):
            ok = isinstance(value, bool)
        elif isinstance(default, int):
            ok = isinstance(value, int) and not isinstance(value, bool)
        elif isinstance(default, float):
            ok = isinstance(value, (int, float)) and not isinstance(value, bool)
            value = float(value) if ok else value
        elif isinstance(default, list):
            ok = isinstance(value, list)
        else:
            ok = isinstance(value, str)
        if not ok:
            raise ConfigError(
                f"parameter '{f.name}' in section '{section}' has type {type(value).__name__}, "
                f"expected {type(default).__name__}"
            )
        kwargs[f.name] = value
    return cls(**kwargs)


def _part_class(part: str) -> type:
    annotation = {f.name: f.type for f in dataclasses.fields(ExperimentConfig)}[part]
    return globals()[annotation] if isinstance(annotation, str) else annotation


def experiment_from_dict(document: dict[str, Any]) -> ExperimentConfig:
    """Build and validate an :class:`ExperimentConfig` from a parsed ROS parameter file."""
    parts = {}
    for section in dict.fromkeys(SECTIONS.values()):
        values = _section(document, section)
        owners = [part for part, name in SECTIONS.items() if name == section]
        known = {f.name for part in owners for f in dataclasses.fields(_part_class(part))}
        unknown = sorted(set(values) - known - ROS_NODE_PARAMETERS)
        if unknown:
            raise ConfigError(f"unknown parameter(s) {unknown} in section '{section}'; known: {sorted(known)}")
        for part in owners:
            parts[part] = _coerce(_part_class(part), values, section)
    allowed = {*SECTIONS.values(), *OTHER_NODE_SECTIONS, *(f"/**/{name}" for name in OTHER_NODE_SECTIONS)}
    allowed |= {name.removeprefix("/**/") for name in SECTIONS.values()}
    unknown = sorted(set(document) - allowed)
    if unknown:
        raise ConfigError(f"unknown section(s) {unknown}; expected {sorted(set(SECTIONS.values()))}")
    config = ExperimentConfig(**parts)
    validate(config)
    return config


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


def load_experiment(path: str | Path) -> ExperimentConfig:
    """Read an experiment parameter file (``config/<exp>.yaml``)."""
    path = Path(path)
    try:
        document = yaml.safe_load(path.read_text()) or {}
    except yaml.YAMLError as err:
        raise ConfigError(f"{path}: not valid YAML: {err}") from None
    if not isinstance(document, dict):
        raise ConfigError(f"{path}: expected a mapping of node sections")
    try:
        return experiment_from_dict(document)
    except ConfigError as err:
        raise ConfigError(f"{path}: {err}") from None


def experiment_to_dict(config: ExperimentConfig) -> dict[str, Any]:
    """The parameter-file form of ``config`` (inverse of :func:`experiment_from_dict`)."""
    document: dict[str, Any] = {}
    for part, section in SECTIONS.items():
        document.setdefault(section, {"ros__parameters": {}})["ros__parameters"].update(
            dataclasses.asdict(getattr(config, part))
        )
    return document
