"""The commands a bag holds, paired with its records: what F(s, u) learns offline.

The command executed at record i's state is the one record i+1 carries (a fear_ros recording), else
the last command logged on ``bag_input.command_topic`` before record i+1 (a ``cmd_vel`` Twist or
TwistStamped, or an Int32 action). :func:`label_pairs` labels each (state, command) pair with F(s)'s
k_r rule; a transition whose command is unknown interrupts the pair window, as a lost record does.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from fear_ros.bag.adapters import ACTION_COMMAND_TYPES, command_decoder, deserialize
from fear_ros.bag.records import BagRecording, resolve_topic
from fear_ros.bag.storage import BagError
from fear_ros.config import (
    ExperimentConfig,
)
from fear_ros.core.buffers import FearBuffers
from fear_ros.core.command_fear import CommandEncoding, label_pair
from fear_ros.records import StepEvent, StepRecord
from msg_adapters import MessageRejected

_SCORE_CHUNK = 4096
#: Second seed word of the episode split (the core's named streams are its own).
_SPLIT_STREAM = 0x6261_6701


@dataclass
class BagCommands:
    """The command messages of one bag: their type, and (log time, command) in log-time order."""

    msgtype: str
    items: list[tuple[int, Any]]
    rejected: int = 0


def read_commands(recording: BagRecording, topic: str, num_actions: int = 0) -> BagCommands | None:
    """The executed commands of ``recording``'s bag on ``topic``; None when the bag has no such topic."""
    from rosbags.rosbag2 import Reader

    with Reader(recording.path) as reader:
        types = {c.topic: c.msgtype for c in reader.connections}
        resolved = resolve_topic(topic, sorted(types))
        if resolved is None:
            return None
        msgtype = types[resolved]
        try:
            decode = command_decoder(msgtype, num_actions)
        except MessageRejected as err:
            raise BagError(f"{recording.path}: command topic {resolved}: {err}") from None
        commands = BagCommands(msgtype, [])
        connections = [c for c in reader.connections if c.topic == resolved]
        for _, stamp, data in reader.messages(connections=connections):
            try:
                commands.items.append((stamp, decode(deserialize(data, msgtype))))
            except MessageRejected:
                commands.rejected += 1
    commands.items.sort(key=lambda item: item[0])
    return commands


def command_encoding_for(msgtype: str, config: ExperimentConfig, num_actions: int) -> CommandEncoding:
    """A Twist command is encoded over the config's twist limits; an action index one-hot over the env's actions."""
    if msgtype in ACTION_COMMAND_TYPES:
        return CommandEncoding.discrete(num_actions)
    return CommandEncoding.twist(config.fear.command_max_linear_x, config.fear.command_max_angular_z)


def executed_commands(episode: Sequence[StepRecord], commands: BagCommands | None, kind: str) -> list[Any]:
    """For each record but the last: the command executed from its state to the next record (None: unknown).

    A record that carries its command (``StepRecord.command``, a fear_ros recording) says it; otherwise
    the last command logged at or before the next record's time (the one in effect when it was observed).
    """
    stamps = np.array([stamp for stamp, _ in commands.items], dtype=np.int64) if commands else np.zeros(0, np.int64)
    result: list[Any] = []
    for following in episode[1:]:
        carried = getattr(following, "command", None)
        value = getattr(carried, "twist" if kind == "twist" else "action", None) if carried is not None else None
        if value is None and len(stamps):
            position = int(np.searchsorted(stamps, following.stamp_ns, side="right")) - 1
            value = commands.items[position][1] if position >= 0 else None
        result.append(value)
    return result


def label_pairs(buffers: FearBuffers, encoding: CommandEncoding, episode: Sequence[StepRecord], commands: list) -> None:
    """Feed one episode's (state, executed command) pairs to ``buffers`` with the k_r rule, as
    :meth:`CommandFearLearner.observe` does online; an unknown command or a lost record interrupts."""
    for record, following, command in zip(episode[:-1], episode[1:], commands, strict=True):
        if following.gap_before or command is None:
            buffers.interrupt()
            continue
        state = np.asarray(record.observation, np.float32).reshape(1, -1)
        row = np.concatenate([state, encoding.encode(_as_batch(command, encoding))], axis=1)[0]
        terminated, truncated = following.event == StepEvent.TERMINATED, following.event == StepEvent.TRUNCATED
        label_pair(buffers, row, following.catastrophe, terminated, truncated)
    if episode and not episode[-1].event.ends_episode:
        buffers.interrupt()


def _as_batch(command: Any, encoding: CommandEncoding) -> np.ndarray:
    if encoding.kind == "discrete":
        return np.asarray([int(command)])
    return np.asarray(command, dtype=np.float32).reshape(1, 2)
