"""Options of the nodes beyond the experiment: deployment, robot interface, trust, the simulated robot."""

from __future__ import annotations

import json
import math
from dataclasses import dataclass

from fear_ros import topics
from fear_ros.config.fields import ConfigError, param, require_items

#: Bag storage formats (rosbag2 plugins) the recorder writes.
BAG_STORAGES = ("mcap", "sqlite3")
#: The bag writer closes its pending chunk (sqlite3: commits) once this many bytes are pending ...
BAG_CHUNK_BYTES = 512 * 1024
#: ... or this many seconds have passed: together, at most what a SIGKILL of the recorder loses.
BAG_FLUSH_INTERVAL_S = 1.0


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
        "each keeps its own fear segments so danger labels never mix robots. In observe mode: the robots' prefixes.",
    )
    learn_from: str = param(
        "records",
        "'records': label the step records of env nodes or of agent_node's ticks; 'observe': sample robots that "
        "something else drives (state_topics, command_topic, catastrophe_rule) on a control-rate clock, no agent.",
        choices=("records", "observe"),
    )
    observe_ticks: int = param(0, "Observe mode: stop after this many control ticks (0 = until stopped).", 0, 10**12)
    fear_sync: str = param(
        "pipelined",
        "'exact': train each record's fear update before taking the next record (the in-process trainer's order, "
        "what agent_node's fear_sync exact needs; fear-ros launch sets it when agent_node's is exact); "
        "'pipelined': label and score each record as it arrives, and every record queued behind it, before the "
        "next fear update, so a danger score never waits behind a backlog of training (one update per executor "
        "turn; at most 1000 steps owed: older ones are skipped, counted).",
        choices=("exact", "pipelined"),
    )
    control_rate_hz: float = param(10.0, "Observe mode: ticks per second of ROS time.", 0.01, 10_000.0)
    max_state_age_s: float = param(
        0.5, "Observe mode: a state part older than this is stale; stale ticks are never labelled.", 0.0, 3600.0
    )
    state_topics: str = param("[]", "Observe mode: JSON list of state parts (as agent_node's real-time ones).")
    catastrophe_rule: str = param(
        '{"kind": "bool_topic", "topic": "bumper"}',
        "Observe mode: JSON catastrophe rule (docs/rules.md); a catastrophe ends the segment, the next one "
        "starts once the rule's signal has cleared (the robot was reset).",
    )
    command_topic: str = param("cmd_vel", "Observe mode: the robot's command topic, what it executes.")
    request_topic: str = param(
        "",
        "Observe mode, a shield (or any command filter) in front of the robot: the controller's own command "
        "topic, the filter's input (e.g. cmd_vel_in). A tick whose executed command is not what the controller "
        "asked for was replaced, and F(s, u) labels no state before it safe (command_fear_safe_under_shield). "
        "Empty: no filter is known.",
    )
    command_stamped: bool = param(
        False, "Observe mode: the command and request topics carry geometry_msgs/TwistStamped (else Twist)."
    )
    command_timeout_s: float = param(
        0.5,
        "Observe mode: with no command for this long the robot is taken to execute zero (its base times out).",
        0.0,
        3600.0,
    )
    stamp_source: str = param(
        "header",
        "Observe mode: a reading's age counts from its header stamp ('header', headerless types use "
        "receive time) or from when it arrived ('receive').",
        choices=("header", "receive"),
    )

    def check(self) -> None:
        require_items(self, "record_sources")


@dataclass
class AgentNodeOptions(PublisherTrustOptions):
    """Parameters of agent_node beyond the experiment's AgentConfig."""

    fear_sync: str = param(
        "pipelined",
        "Lockstep: 'exact' waits at each sync step for fear_node's snapshot of that very step (the in-process "
        "trainer's learning, bit for bit); 'pipelined' trains on the newest snapshot it has and never waits, "
        "and acts before each step's Q update so the env steps while it runs.",
        choices=("exact", "pipelined"),
    )
    snapshot_timeout_s: float = param(
        10.0,
        "fear_sync exact: seconds to wait for the fear snapshot due at a sync step before training on the "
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
    catastrophe_rule: str = param(
        '{"kind": "bool_topic", "topic": "bumper"}',
        "Real-time: JSON catastrophe rule: bool_topic, min_range_below, state; a list = any; any/all (docs/rules.md).",
    )
    reward_rule: str = param(
        '{"kind": "float_topic", "topic": "reward"}',
        "Real-time: JSON reward rule: float_topic, forward_speed or angular_progress (docs/rules.md).",
    )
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
    action_topic: str = param(
        topics.ACTION,
        "Lockstep: where the actions go (std_msgs/Int32, under each record source); behind a discrete shield its "
        "input, action_in (fear-ros launch sets it).",
    )
    executed_command_topic: str = param(
        "",
        "Real-time: the geometry_msgs/Twist topic the robot obeys, behind a shield its output (cmd_vel); the twist "
        "heard there after a tick is what its record and the replay learn ('' = what the agent sent; fear-ros "
        "launch sets it behind a shield).",
    )
    executed_action_tolerance: float = param(
        0.05,
        "Real-time: an executed twist is a twist-table action if this close to it (per axis divided by the "
        "table's largest magnitude); else the replay learns no action for the tick.",
        0.0,
        10.0,
    )
    replaced_command_learning: str = param(
        "executed",
        "When the shield replaced the agent's command, the replay stores (s, a, r, s') with the executed a "
        "('executed'; none if no action of the set ran) or with the proposed a ('proposed', as if unshielded).",
        choices=("executed", "proposed"),
    )
    replaced_command_penalty: float = param(
        0.0,
        "When the shield replaced the agent's command, also store (s, proposed a, r - this, s') (HIRL's "
        "blocker; with 'proposed' its one transition gets it); 0 = none. Size it to a few steps' task reward: "
        "on robot_sim 0.1 worked and 1.0 drowned the task.",
        0.0,
        1e6,
    )

    def check(self) -> None:
        require_items(self, "record_sources")


#: A full circle: the laser's default field of view.
_TWO_PI = 2.0 * math.pi

DEFAULT_OBSTACLES = json.dumps(
    [
        {"box": [-0.5, -0.5, 0.5, 0.5]},
        {"circle": [1.25, 0.4, 0.2]},
        {"circle": [-0.4, 1.25, 0.2]},
        {"circle": [-1.25, -0.4, 0.2]},
        {"circle": [0.4, -1.25, 0.2]},
    ]
)


@dataclass
class WorldConfig:
    """The room, the robot and its laser (defaults: a 4 m room around a 1 m box, a TurtleBot-sized robot)."""

    room_width: float = param(4.0, "Room extent along x in metres (walls at ±width/2).", 0.5, 1000.0)
    room_height: float = param(4.0, "Room extent along y in metres (walls at ±height/2).", 0.5, 1000.0)
    obstacles: str = param(
        DEFAULT_OBSTACLES,
        'JSON list of obstacles: {"circle": [x, y, radius]} or {"box": [x_min, y_min, x_max, y_max]} (metres).',
    )
    robot_radius: float = param(0.15, "Radius of the robot's disc in metres: the collision footprint.", 0.01, 10.0)
    max_linear_speed: float = param(0.5, "Commands are clipped to ±this forward speed (m/s).", 0.0, 100.0)
    max_angular_speed: float = param(2.0, "Commands are clipped to ±this turn rate (rad/s).", 0.0, 100.0)
    num_beams: int = param(360, "Laser beams per scan.", 1, 100_000)
    scan_fov: float = param(_TWO_PI, "Laser field of view in radians, centred on the robot's heading.", 1e-3, _TWO_PI)
    range_min: float = param(0.12, "Laser minimum range in metres; closer objects read -inf (REP 117).", 0.0, 1000.0)
    range_max: float = param(3.5, "Laser maximum range in metres; no return within it reads +inf.", 0.01, 1000.0)
    scan_noise_std: float = param(0.0, "Standard deviation of Gaussian range noise in metres (seeded).", 0.0, 10.0)
    reward_per_lap: float = param(10.0, "Task reward for one counter-clockwise lap around the room centre.", -1e6, 1e6)
    reset_clearance: float = param(
        0.2, "A reset pose keeps at least this much free space (metres) beyond the robot's radius.", 0.0, 100.0
    )


@dataclass
class RobotSimNodeOptions:
    """How robot_sim_node runs the world (the world itself is :class:`WorldConfig`)."""

    seed: int = param(0, "Seed of the reset poses and the laser noise.", 0, 2**31 - 1)
    rate_hz: float = param(10.0, "Simulation steps per simulated second (dt = 1 / rate_hz).", 1.0, 10_000.0)
    real_time_factor: float = param(
        1.0, "Simulated seconds per wall-clock second; 0 steps as fast as possible.", 0.0, 10_000.0
    )
    cmd_timeout_s: float = param(
        0.5, "Simulated seconds a cmd_vel is held; after that the robot gets zero velocity.", 0.0, 3600.0
    )
    auto_reset_after_s: float = param(
        0.0, "After a collision, reset by itself after this many simulated seconds (0: only on 'reset').", 0.0, 1e6
    )
    publish_clock: bool = param(True, "Publish /clock (turn off for all but one simulator sharing a graph).")
    odom_frame_id: str = param("odom", "frame_id of odom (the fixed frame the pose is in).")
    base_frame_id: str = param("base_link", "child_frame_id of odom (the robot's body frame).")
    scan_frame_id: str = param("base_scan", "frame_id of scan (the laser sits at the robot's centre).")


@dataclass
class WanderNodeOptions:
    """wander_node: a scripted controller that knows nothing about fear (``fear_ros.robot_sim.wander``)."""

    seed: int = param(0, "Seed of the stretch lengths and turn directions.", 0, 2**31 - 1)
    rate_hz: float = param(10.0, "Commands per second of ROS time (use_sim_time honoured).", 0.01, 10_000.0)
    command_topic: str = param("cmd_vel", "Where the geometry_msgs/Twist commands go.")
    forward_speed: float = param(0.25, "Forward speed of a straight stretch (m/s).", -100.0, 100.0)
    turn_speed: float = param(1.5, "Turn rate of a turn (rad/s); the direction is drawn per turn.", 0.0, 100.0)
    turn_speeds: list[float] = param(
        [], "Turn rates to draw from, one per turn (uniformly, rad/s), in place of turn_speed; empty: turn_speed."
    )
    turn_forward_speed: float = param(0.0, "Forward speed while turning (m/s; 0 turns in place).", -100.0, 100.0)
    mean_forward_ticks: float = param(20.0, "Mean length of a straight stretch in ticks (geometric).", 1.0, 1e9)
    mean_turn_ticks: float = param(5.0, "Mean length of a turn in ticks (geometric).", 1.0, 1e9)

    def check(self) -> None:
        if any(not 0.0 <= rate <= 100.0 for rate in self.turn_speeds):
            raise ConfigError(f"parameter 'turn_speeds' = {self.turn_speeds}: each rate is in [0, 100] rad/s")


#: What the recorder writes by default: everything the pipeline publishes except ``fear_model``
#: (a full parameter vector per snapshot: 7 MB for the Atari CNN every 1,000 steps). Add it to
#: ``topics`` to record the snapshots too.
DEFAULT_RECORDED_TOPICS = [
    topics.OBSERVATION,
    topics.REWARD,
    topics.CATASTROPHE,
    topics.EPISODE_EVENT,
    topics.ENV_INFO,
    topics.ACTION,
    topics.DANGER,
    topics.DIAGNOSTICS,
]


@dataclass
class RecorderOptions:
    """Parameters of recorder_node."""

    bag_path: str = param("", "Bag directory to create (it must not exist yet).")
    storage: str = param("mcap", "Storage format: 'mcap' (Jazzy's default) or 'sqlite3'.", choices=BAG_STORAGES)
    topics: list[str] = param(
        DEFAULT_RECORDED_TOPICS, "Topics to record (relative names resolve in the node's namespace)."
    )
    split_size_mb: float = param(0.0, "Start a new storage file after this many MB of messages (0 = never).", 0.0, 1e9)
    split_duration_s: float = param(0.0, "Start a new storage file after this many seconds (0 = never).", 0.0, 1e9)
    chunk_size_kb: int = param(
        BAG_CHUNK_BYTES // 1024,
        "Flush once this many KiB of messages are pending (at most what a kill loses).",
        1,
        1024,
    )
    flush_interval_s: float = param(
        BAG_FLUSH_INTERVAL_S,
        "Flush pending messages after this many seconds (at most what a kill loses).",
        0.01,
        3600.0,
    )

    def check(self) -> None:
        require_items(self, "topics")


@dataclass
class BagEnvNodeOptions:
    """Parameters of bag_env_node (the bag's topics are described by BagInput's parameters)."""

    bag_path: str = param("", "Bag directory to replay.")
    mode: str = param(
        "lockstep",
        "'lockstep' (next record once the previous one's danger score arrived) or 'realtime' (recorded timing).",
        choices=("lockstep", "realtime"),
    )
    rate: float = param(1.0, "Realtime: replay speed relative to the recording.", 1e-3, 1e6)
    wait_for_subscribers: int = param(
        1, "Start once this many nodes take the records (step_record, or all four plain topics).", 0, 1000
    )
    danger_log_path: str = param("", "If set, write one CSV row per record with its danger score here.")
