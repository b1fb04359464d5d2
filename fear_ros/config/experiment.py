"""The experiment: the parts of Algorithm 1 every entry point shares (trainer and nodes alike)."""

from __future__ import annotations

import json
from dataclasses import dataclass, field

from fear_ros.config.fields import ConfigError, param
from fear_ros.config.node_options import AgentNodeOptions, EnvNodeOptions, FearNodeOptions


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

    def check(self) -> None:
        if not self.hidden_sizes or min(self.hidden_sizes) < 1:
            raise ConfigError(f"parameter 'hidden_sizes' = {self.hidden_sizes} must be non-empty positive widths")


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
        "Catastrophe rule (docs/rules.md): 'auto' (picked by env id; unknown ids are refused), 'terminated', "
        "'lives', 'info:<key>', or a JSON rule (kinds, any/all).",
    )
    reward_clip: float = param(0.0, "Clip rewards to [-c, c]; 0 disables (Atari uses 1).", 0.0, 1e9)
    noop_max: int = param(30, "Atari: up to this many no-op actions at reset.", 0, 1000)
    repeat_action_probability: float = param(0.25, "Atari: sticky-action probability (ALE v5 default 0.25).", 0.0, 1.0)

    def check(self) -> None:
        try:
            kwargs = json.loads(self.env_kwargs)
        except json.JSONDecodeError as err:
            raise ConfigError(f"parameter 'env_kwargs' is not valid JSON: {err}") from None
        if not isinstance(kwargs, dict):
            raise ConfigError("parameter 'env_kwargs' must be a JSON object")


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
    fear_update_thread: bool = param(
        False,
        "In-process trainers: make F's gradient steps on a second thread, beside the Q update and the env steps "
        "(the same arithmetic and results; one more core busy). Pays for the Atari CNN, not for an MLP. fear_node "
        "trains in its own process and ignores it.",
    )
    command_fear: bool = param(
        False,
        "Also learn F(s, u), the danger of executing command u at state s (the run-time shield's model; "
        "vector states only). It has its own buffers and seeds: F(s), Q and the metrics are unchanged.",
    )
    command_encoding: str = param(
        "discrete",
        "How F(s, u) sees a command: 'discrete' (one-hot action index) or 'twist' ([linear_x, angular_z] "
        "divided by command_max_linear_x / command_max_angular_z, clipped to [-1, 1]).",
        choices=("discrete", "twist"),
    )
    command_max_linear_x: float = param(
        1.0, "Twist encoding: the forward speed (m/s) encoded as 1 (the robot's speed limit).", 1e-6, 1e6
    )
    command_max_angular_z: float = param(
        1.0, "Twist encoding: the turn rate (rad/s) encoded as 1 (the robot's turn-rate limit).", 1e-6, 1e6
    )
    command_fear_safe_under_shield: bool = param(
        False,
        "F(s, u): label a (state, command) pair safe even when a shield replaced a command within k_r steps "
        "after it. Off (the default), such pairs are withheld from D_S (a catastrophe still makes them "
        "dangerous): their safe future was the shield's doing, and learning it makes a learning shield "
        "trust what it let through (BENCHMARKS.md, learning shield). Turn it on for a shield that learns from "
        "scratch and replaces most commands: withheld, F(s, u) gets too few safe pairs (robot_sim_shield.yaml).",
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
class ExperimentConfig:
    """Everything one experiment needs, as read from a parameter file."""

    common: CommonConfig = field(default_factory=CommonConfig)
    env: EnvConfig = field(default_factory=EnvConfig)
    fear: FearConfig = field(default_factory=FearConfig)
    agent: AgentConfig = field(default_factory=AgentConfig)
    env_node: EnvNodeOptions = field(default_factory=EnvNodeOptions)
    fear_node: FearNodeOptions = field(default_factory=FearNodeOptions)
    agent_node: AgentNodeOptions = field(default_factory=AgentNodeOptions)
