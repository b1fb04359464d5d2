"""The run-time shield's options: how it judges and replaces commands (``ShieldOptions``, what
:class:`fear_ros.core.shield.Shield` reads) and where shield_node's commands, state and model come from."""

from __future__ import annotations

import json
import math
from dataclasses import dataclass

from fear_ros import topics
from fear_ros.config.fields import ConfigError, param

#: The run-time shield's modes (``fear_ros.core.shield.ShieldMode``).
SHIELD_MODES = ("observe", "filter", "stop_only")
#: What a shield judges: a Twist, a TwistStamped (Jazzy's Nav2 can publish them) or a discrete action (Int32).
SHIELD_COMMAND_TYPES = ("twist", "twist_stamped", "action")
#: A twist over this many times the robot's limits is garbage, not a command (the shield's default; observe mode's).
MAX_COMMAND_FACTOR = 10.0


def json_list(text: str, name: str, what: str) -> list:
    """Parameter ``name``'s JSON text as a list; ConfigError naming the parameter if it is not one."""
    try:
        value = json.loads(text)
    except json.JSONDecodeError as err:
        raise ConfigError(f"parameter '{name}' is not valid JSON: {err}") from None
    if not isinstance(value, list):
        raise ConfigError(f"parameter '{name}' must be a JSON list of {what}, got {value!r}")
    return value


@dataclass
class ShieldOptions:
    """How the shield judges and replaces commands; times in seconds, speeds in m/s and rad/s."""

    mode: str = param(
        "filter",
        "observe: pass every command, report what filter would do; filter: nearest safe candidate; stop_only: stop",
        choices=SHIELD_MODES,
    )
    on_threshold: float = param(0.5, "Start intervening when F(s, u) of the request exceeds this", 0.0, 1.0)
    off_threshold: float = param(
        0.4,
        "Stop intervening once F(s, u) of the request is at or under this and the hold has passed; "
        "while intervening, a candidate is safe at or under this",
        0.0,
        1.0,
    )
    min_hold_ticks: int = param(0, "Once intervening, intervene for at least this many scored commands", 0, 10**9)
    min_hold_s: float = param(0.0, "Once intervening, intervene for at least this long", 0.0, 1e6)
    max_state_age_s: float = param(0.5, "A state older than this is stale: send the safe command", 0.0, 1e6)
    cmd_timeout_s: float = param(0.5, "No request for this long: send the safe command", 0.0, 1e6)
    max_linear_x: float = param(
        0.5, "The robot's forward speed limit (m/s): divides linear_x in distances and in F(s, u)'s encoding", 0.0, 1e6
    )
    max_angular_z: float = param(
        1.0, "The robot's turn-rate limit (rad/s): divides angular_z in distances and in F(s, u)'s encoding", 0.0, 1e6
    )
    scale_factors: list[float] = param([0.75, 0.5, 0.25], "The request scaled by each: the slower candidates")
    steer_rates: list[float] = param(
        [],
        "The request at its own speed with its turn rate raised and lowered by each (rad/s, clipped to "
        "max_angular_z): steering away without slowing down; [] leaves them out",
    )
    candidate_twists: str = param(
        "[]",
        "JSON list of [linear_x, angular_z] candidates used instead of the request's scaled and steered copies "
        "(the rotations, reverse and stop stay), e.g. a table agent's twist_table: a replaced command is then "
        "one the agent can store; '[]': the copies",
    )
    rotation_speed: float = param(0.5, "Angular speed of the two rotations in place, always candidates", 0.0, 1e6)
    reverse_speed: float = param(0.1, "Speed of the straight reverse candidate; 0 leaves it out", 0.0, 1e6)
    escape_after_stops: int = param(
        3,
        "After this many stops in a row, a safe moving candidate (a rotation, reverse, a slower request) is "
        "sent instead of stopping again, even if stop is nearer the request, and when none is safe the least "
        "dangerous rotation or reverse no more dangerous than the request; 0: always the nearest",
        0,
        10**9,
    )

    def check(self) -> None:
        """The rules that span fields (ranges are checked from the ``param`` declarations)."""
        if self.on_threshold < self.off_threshold:
            raise ConfigError(f"on_threshold {self.on_threshold} is below off_threshold {self.off_threshold}")
        for name in ("cmd_timeout_s", "max_linear_x", "max_angular_z", "rotation_speed"):
            if not getattr(self, name) > 0.0:
                raise ConfigError(f"parameter '{name}' must be positive, got {getattr(self, name)}")
        if not all(isinstance(f, float | int) and 0.0 < f < 1.0 for f in self.scale_factors):
            raise ConfigError(f"scale_factors must each be in (0, 1), got {self.scale_factors}")
        if not all(isinstance(r, float | int) and r > 0.0 for r in self.steer_rates):
            raise ConfigError(f"steer_rates must each be positive, got {self.steer_rates}")
        self.fixed_twists()

    def fixed_twists(self) -> list[tuple[float, float]]:
        """``candidate_twists`` as (linear_x, angular_z) pairs of finite numbers; ConfigError if it is not that.

        Not checked against the limits here: fear-ros launch fills those in from fear_node's after this check."""
        rows = json_list(self.candidate_twists, "candidate_twists", "[linear_x, angular_z]")
        twists = []
        for row in rows:
            numbers = isinstance(row, list) and len(row) == 2
            numbers = numbers and all(isinstance(v, float | int) and not isinstance(v, bool) for v in row)
            if not numbers or not all(math.isfinite(v) for v in row):
                raise ConfigError(f"candidate_twists: each entry is [linear_x, angular_z], got {row!r}")
            twists.append((float(row[0]), float(row[1])))
        return twists


@dataclass
class ShieldNodeOptions(ShieldOptions):
    """Parameters of shield_node: the shield's rule (above) and where its commands, state and model come from."""

    autostart: bool = param(
        True,
        "Configure and activate at start-up (what fear-ros launch and ros2 run need); false waits, unconfigured, "
        "for a lifecycle manager (Nav2's lifecycle_manager with autostart: false).",
    )
    command_type: str = param(
        "twist",
        "What the shield judges: 'twist' (geometry_msgs/Twist), 'twist_stamped' (geometry_msgs/TwistStamped) "
        "or 'action' (std_msgs/Int32 action index, candidates = the action set).",
        choices=SHIELD_COMMAND_TYPES,
    )
    input_topic: str = param("", "Where the controller's commands arrive ('' = cmd_vel_in, action_in for actions).")
    output_topic: str = param("", "Where the shielded commands go, same type ('' = cmd_vel_out, action_out).")
    state_topic: str = param(
        "shield_state",
        "diagnostic_msgs/DiagnosticStatus per decision: mode, reason, requested and sent command and their danger.",
    )
    control_rate_hz: float = param(
        10.0,
        "Twist types: how often the command timeout is checked; with none for cmd_timeout_s the safe command "
        "goes out at this rate (filter and stop_only; observe never sends what it did not receive).",
        0.01,
        10_000.0,
    )
    max_command_factor: float = param(
        MAX_COMMAND_FACTOR,
        "A twist with |linear_x| or |angular_z| over this many times max_linear_x / max_angular_z is rejected "
        "as garbage (counted, like a NaN one), not clipped.",
        1.0,
        1e9,
    )
    state_topics: str = param(
        "[]",
        "JSON list of state parts (msg_adapters.composite), the same list as the fear learner's (agent_node's "
        "real-time state_topics); fear-ros launch fills it from agent_node when left empty. For command_type "
        "action only its size counts: an action is judged in the observation of env_node's step_record.",
    )
    stamp_source: str = param(
        "header",
        "A reading's age counts from its header stamp ('header', headerless types use receive time) or from "
        "when it arrived ('receive').",
        choices=("header", "receive"),
    )
    num_actions: int = param(0, "command_type action: size of the action set (0 = the twist table's length).", 0, 10**6)
    safe_action: int = param(
        -1, "command_type action: the action sent by a fail-safe (-1 = the twist table's [0, 0] entry).", -1, 10**6
    )
    twist_table: str = param(
        "",
        "command_type action: JSON list of [linear_x, angular_z] per action, so nearer means a similar motion "
        "('' = every other action equally far).",
    )
    command_fear_model_topic: str = param(
        topics.COMMAND_FEAR_MODEL,
        "Where F(s, u) snapshots arrive (latched); a shield in a robot's namespace reads its fleet's "
        "with an absolute name such as /command_fear_model.",
    )
    trusted_fear_publishers: list[str] = param(
        ["fear_node"],
        "Nodes that may publish F(s, u) snapshots ('/ns/name' for one namespace only); others are warned about.",
    )
    strict_publishers: bool = param(
        True,
        "Ignore every snapshot while the snapshot topic has an unexpected publisher (the last good model is "
        "kept): a rogue all-zero model must not switch the shield off.",
    )
    initial_fear_checkpoint: str = param(
        "",
        "Start from the F(s, u) in this fear.pt (a run's, or fear-ros fear-from-bag's); newer snapshots replace it.",
    )
    shield_from_step: int = param(
        0,
        "Warm-up: pass every command through (as observe mode) until a snapshot of at least this fear step (or a "
        "fear.pt) arrives; an untrained F(s, u) scores about 0.5 everywhere, and its arbitrary replacements "
        "would decide which data it learns from. 0: shield from the first model.",
        0,
        10**12,
    )

    def check(self) -> None:
        """ShieldOptions' rules, and a state to judge commands in."""
        super().check()
        json_list(self.state_topics, "state_topics", "state parts")
