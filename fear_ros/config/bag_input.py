"""Which topics of a bag hold the states, catastrophes and episodes (``fear-ros fear-from-bag``, replay)."""

from __future__ import annotations

import json
from dataclasses import dataclass
from typing import Any

from fear_ros import topics
from fear_ros.config.fields import ConfigError, coerce, field_names, param, unknown_name_message, validate

#: Section of a parameter file that describes the bag's topics (read by ``fear-ros fear-from-bag``).
BAG_INPUT_SECTION = "bag_input"


@dataclass
class BagInput:
    """Which bag topics hold the states, the catastrophe flags and the episodes, and how to pair them."""

    observation_topic: str = param(
        topics.OBSERVATION,
        "Topic of the states (Float32MultiArray or another numeric MultiArray, Image, LaserScan, Odometry); "
        "a relative name also matches it under one namespace.",
    )
    observation_options: str = param(
        "{}",
        'JSON object of adapter options, e.g. {"num_beams": 24} for a LaserScan: the observation is then decoded '
        "like a state_topics part of the real-time robot interface ('{}' = the bag adapters' defaults).",
    )
    catastrophe_topic: str = param(topics.CATASTROPHE, "Topic of the catastrophe flags (std_msgs/Bool).")
    episode_topic: str = param(
        topics.EPISODE_EVENT, "Topic of fear_ros episode events (UInt8); used by the sequence and order pairings."
    )
    reward_topic: str = param(topics.REWARD, "Topic of the rewards (Float32); used by the sequence and order pairings.")
    env_info_topic: str = param(topics.ENV_INFO, "Topic of the env description (String, JSON); optional.")
    command_topic: str = param(
        "cmd_vel",
        "Topic of the executed commands (Twist, TwistStamped, or an Int32 action); when the bag has it, "
        "fear-from-bag also learns F(s, u). The command of a state is the last one logged before the next state.",
    )
    pairing: str = param(
        "auto",
        "How messages form records: 'sequence', 'order', 'timestamp', or 'auto' (sequence numbers when the bag "
        "has them, else order when it has the episode topic, else timestamps).",
        choices=("auto", "sequence", "order", "timestamp"),
    )
    flag_mode: str = param(
        "rising",
        "Timestamp pairing: 'rising' (a False -> True change is one catastrophe) or 'every' (each True message).",
        choices=("rising", "every"),
    )
    catastrophe_ends_episode: bool = param(True, "Timestamp pairing: a catastrophe ends the episode (terminal).")
    max_gap_s: float = param(
        0.0, "Timestamp pairing: a longer gap between observations truncates the episode (0 = never).", 0.0, 1e9
    )

    def options(self) -> dict[str, Any]:
        """``observation_options`` parsed; raises :class:`ConfigError` unless it is a JSON object."""
        try:
            options = json.loads(self.observation_options or "{}")
        except json.JSONDecodeError as err:
            raise ConfigError(f"bag_input.observation_options is not valid JSON: {err}") from None
        if not isinstance(options, dict):
            raise ConfigError("bag_input.observation_options must be a JSON object")
        return options


def bag_input_from_dict(values: dict[str, Any]) -> BagInput:
    """A validated :class:`BagInput` from a ``bag_input`` mapping (unknown names and wrong types rejected)."""
    values = dict(values or {})
    known = field_names(BagInput)
    unknown = sorted(set(values) - known)
    if unknown:
        hints = "; ".join(unknown_name_message(name, known) for name in unknown)
        raise ConfigError(f"section '{BAG_INPUT_SECTION}': {hints}")
    if isinstance(values.get("observation_options"), dict):
        values["observation_options"] = json.dumps(values["observation_options"])
    bag_input = coerce(BagInput, values, BAG_INPUT_SECTION)
    validate(bag_input)
    bag_input.options()
    return bag_input
