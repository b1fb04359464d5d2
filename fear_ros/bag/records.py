"""A bag back into the env's records: which topics mean what (:class:`BagInput`), and how they are paired.

Three pairing rules, picked per bag (``pairing: auto``) or by configuration:

``sequence``  A bag written by fear_ros' recorder keeps the DDS publication sequence number of
    every message (``custom_data['fear_ros.sequence_ranges']``, see ``fear_ros.bag.storage``).
    Records are assembled by those numbers with the very :class:`StepAssembler` the live
    subscribers use: a record the recorder did not receive whole is lost and counted, and the next
    record carries ``gap_before``, so nothing is labelled across the gap.
``order``     A recording of the pipeline topics without sequence numbers (``ros2 bag record`` on a
    full ROS install): the n-th message of each per-step topic belongs to record n. That holds
    only if the recorder saw every record from the first one, so the four per-step topics must
    hold the same number of messages and the first record must be a reset; otherwise reading stops
    with an error instead of mis-pairing.
``timestamp`` Another robot stack (its own topic names, no per-step records): every observation
    message is one state, in log-time order. A catastrophe flag at time t belongs to the first
    observation at or after t: record i carries the flags received in (t_{i-1}, t_i], so the
    states labelled dangerous all came before the crash. With ``flag_mode: rising`` (a Bool
    published at a rate, e.g. a bumper) a catastrophe is a False -> True change, and observations
    while the flag stays True are skipped (the robot is still in the crash); with ``every`` each
    True message is one (topics that publish only on contact). Several flags between two
    observations count once. Episodes: a catastrophe ends one (``catastrophe_ends_episode``),
    the next observation starts the next; an observation gap longer than ``max_gap_s`` truncates
    (the tail is unlabelled); the end of a bag leaves its open episode unlabelled at the tail.
    The episode and reward topics are not used.

Episode boundaries for ``sequence`` and ``order`` come from the ``episode_event`` topic (reset,
terminated, truncated), exactly as online.
"""

from __future__ import annotations

import logging
from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import yaml
from rosbags.rosbag2 import Reader
from rosbags.rosbag2.errors import ReaderError

from fear_ros.bag.adapters import deserialize, flag_decoder, observation_decoder
from fear_ros.bag.recovery import bag_condition
from fear_ros.bag.storage import SEQUENCE_KEY, BagError, SequenceRanges
from fear_ros.config import BagInput, ConfigError
from fear_ros.core.stepping import StepAssembler
from fear_ros.records import EnvInfo, StepEvent, StepRecord
from msg_adapters import MessageRejected
from msg_adapters.env_info import msg_to_env_info
from msg_adapters.scalars import event_from_msg, reward_from_msg

_log = logging.getLogger(__name__)


@dataclass
class BagStats:
    """What reading a bag found, besides the records."""

    messages: dict[str, int] = field(default_factory=dict)
    lost_records: int = 0
    duplicates: int = 0
    rejected: Counter = field(default_factory=Counter)
    skipped_observations: int = 0


@dataclass
class BagRecording:
    """The records of one bag, in order, and how they were obtained."""

    path: Path
    pairing: str
    observation_shape: tuple[int, ...]
    observation_dtype: str
    env_info: EnvInfo | None
    records: list[StepRecord]
    stats: BagStats

    @property
    def catastrophes(self) -> int:
        return sum(record.catastrophe for record in self.records)

    def episodes(self) -> list[list[StepRecord]]:
        """Records grouped into episodes: one starts at a reset or after an episode's end."""
        episodes: list[list[StepRecord]] = []
        for record in self.records:
            if not episodes or record.event == StepEvent.RESET or episodes[-1][-1].event.ends_episode:
                episodes.append([])
            episodes[-1].append(record)
        return episodes


def resolve_topic(name: str, available: Sequence[str]) -> str | None:
    """The bag topic ``name`` refers to: an absolute name exactly, a relative one at the root or under one namespace."""
    if not name:
        return None
    if name.startswith("/"):
        return name if name in available else None
    if f"/{name}" in available:
        return f"/{name}"
    matches = [topic for topic in available if topic.endswith(f"/{name}")]
    if len(matches) > 1:
        raise BagError(f"topic {name!r} is ambiguous in this bag: {sorted(matches)}; give the absolute name")
    return matches[0] if matches else None


def read_custom_data(path: Path) -> dict[str, str]:
    """The ``custom_data`` of a bag's ``metadata.yaml`` (empty when it has none)."""
    metadata = yaml.safe_load((path / "metadata.yaml").read_text())
    return metadata["rosbag2_bagfile_information"].get("custom_data") or {}


def read_bag(path: str | Path, bag_input: BagInput | None = None) -> BagRecording:
    """Read one bag's records with the pairing rule of the module docstring."""
    bag_input = bag_input or BagInput()
    path = Path(path)
    check_readable(path)
    try:
        return _read_bag(path, bag_input)
    except ReaderError as err:  # damage the summary does not show (a chunk that fails its checks)
        raise BagError(f"{path} cannot be read ({err}); {recover_hint(path)}") from None


def recover_hint(path: Path) -> str:
    """The advice every bag command gives for a bag it cannot read."""
    return f"if its recording was cut short, `fear-ros bag-recover {path}` rebuilds it from what it holds"


def check_readable(path: str | Path) -> None:
    """Raise :class:`BagError` (one line, naming ``fear-ros bag-recover``) unless rosbags can open the bag.

    A bag whose completed splits are readable but whose last split never finished is read without
    that split, with a warning: those files were complete when the recorder died.
    """
    path = Path(path)
    condition = bag_condition(path)
    if condition.readable and condition.problem:
        _log.warning(
            "%s: %s; reading its completed files only (`fear-ros bag-recover %s` adds it)",
            path,
            condition.problem,
            path,
        )
    elif not condition.readable:
        hint = f"; {recover_hint(path)}" if condition.recoverable else ""
        raise BagError(f"{path} cannot be read: {condition.problem}{hint}")


def _read_bag(path: Path, bag_input: BagInput) -> BagRecording:
    with Reader(path) as reader:
        types: dict[str, str] = {}
        for connection in reader.connections:
            if types.setdefault(connection.topic, connection.msgtype) != connection.msgtype:
                raise BagError(f"topic {connection.topic} holds two message types in {path}")
        available = sorted(types)
        resolved = {
            part: resolve_topic(getattr(bag_input, f"{part}_topic"), available)
            for part in ("observation", "catastrophe", "episode", "reward", "env_info")
        }
        for part in ("observation", "catastrophe"):
            if resolved[part] is None:
                raise BagError(
                    f"{path}: no {part} topic {getattr(bag_input, f'{part}_topic')!r} among {available}; "
                    f"set bag_input.{part}_topic"
                )
        sequences = SequenceRanges.from_json(read_custom_data(path)[SEQUENCE_KEY]) if _has_sequences(path) else {}
        pairing = _choose_pairing(bag_input, resolved, sequences)
        wanted = {topic for topic in resolved.values() if topic}
        messages: dict[str, list[tuple[int, bytes]]] = {topic: [] for topic in wanted}
        connections = [c for c in reader.connections if c.topic in wanted]
        for connection, stamp, data in reader.messages(connections=connections):
            messages[connection.topic].append((stamp, data))
    stats = BagStats(messages={topic: len(items) for topic, items in messages.items()})
    env_info = _env_info(messages.get(resolved["env_info"], []), types.get(resolved["env_info"] or ""), stats)
    if pairing == "timestamp":
        return _pair_by_timestamp(path, bag_input, resolved, types, messages, env_info, stats)
    return _pair_exactly(path, bag_input, pairing, resolved, types, messages, sequences, env_info, stats)


def _has_sequences(path: Path) -> bool:
    return SEQUENCE_KEY in read_custom_data(path)


def _choose_pairing(bag_input: BagInput, resolved: dict[str, str | None], sequences: dict) -> str:
    per_step = ("observation", "catastrophe", "episode", "reward")
    exact_possible = all(resolved[part] for part in per_step)
    have_numbers = exact_possible and all(sequences.get(resolved[part]) for part in per_step)
    if bag_input.pairing == "auto":
        return "sequence" if have_numbers else "order" if exact_possible else "timestamp"
    if bag_input.pairing in ("sequence", "order") and not exact_possible:
        missing = [part for part in per_step if not resolved[part]]
        raise BagError(f"pairing {bag_input.pairing!r} needs the per-step topics; missing: {missing}")
    if bag_input.pairing == "sequence" and not have_numbers:
        raise BagError("pairing 'sequence' needs the recorder's sequence numbers, which this bag lacks")
    return bag_input.pairing


def _env_info(items: list[tuple[int, bytes]], msgtype: str | None, stats: BagStats) -> EnvInfo | None:
    if not items or msgtype != "std_msgs/msg/String":
        return None
    try:
        return msg_to_env_info(deserialize(items[0][1], msgtype))
    except MessageRejected as err:
        stats.rejected[err.kind] += 1
        return None


class _ObservationReader:
    """Decodes observations, fixing shape and dtype from env_info or from the first message."""

    def __init__(self, msgtype: str, env_info: EnvInfo | None, options: dict[str, Any]) -> None:
        self.msgtype = msgtype
        self.shape = env_info.observation_shape if env_info and not options else None
        self.dtype = env_info.observation_dtype if env_info and not options else None
        try:
            self.decode = observation_decoder(msgtype, self.shape, self.dtype, options)
        except ValueError as err:
            raise ConfigError(f"bag_input.observation_options for {msgtype}: {err}") from None

    def __call__(self, data: bytes) -> np.ndarray:
        value = self.decode(deserialize(data, self.msgtype))
        if self.shape is None:
            self.shape, self.dtype = tuple(value.shape), value.dtype.name
        elif tuple(value.shape) != tuple(self.shape) or value.dtype.name != self.dtype:
            raise MessageRejected(
                "size", f"observation {value.shape} {value.dtype} differs from the first one {self.shape} {self.dtype}"
            )
        return value


def _pair_exactly(
    path: Path,
    bag_input: BagInput,
    pairing: str,
    resolved: dict[str, str | None],
    types: dict[str, str],
    messages: dict[str, list[tuple[int, bytes]]],
    sequences: dict,
    env_info: EnvInfo | None,
    stats: BagStats,
) -> BagRecording:
    parts = {"observation": "observation", "reward": "reward", "catastrophe": "catastrophe", "event": "episode"}
    observations = _ObservationReader(types[resolved["observation"]], env_info, bag_input.options())
    flag = flag_decoder(types[resolved["catastrophe"]])
    decoders = {
        "observation": observations,
        "reward": lambda data: reward_from_msg(deserialize(data, types[resolved["reward"]])),
        "catastrophe": lambda data: flag(deserialize(data, types[resolved["catastrophe"]])),
        "event": lambda data: StepEvent(int(event_from_msg(deserialize(data, types[resolved["episode"]])))),
    }
    stream: list[tuple[int, str, int, bytes]] = []
    for part, key in parts.items():
        topic = resolved[key]
        items = messages[topic]
        numbers = list(SequenceRanges.expand(sequences[topic])) if pairing == "sequence" else range(1, len(items) + 1)
        if len(numbers) != len(items):
            raise BagError(f"{path}: {topic} holds {len(items)} messages but {len(numbers)} sequence numbers")
        if pairing == "sequence" and any(b <= a for a, b in zip(numbers, numbers[1:], strict=False)):
            raise BagError(f"{path}: sequence numbers on {topic} are not increasing (several publishers?)")
        stream.extend((stamp, part, number, data) for number, (stamp, data) in zip(numbers, items, strict=True))
    if pairing == "order":
        counts = {resolved[key]: len(messages[resolved[key]]) for key in parts.values()}
        if len(set(counts.values())) != 1:
            raise BagError(
                f"{path}: per-step topics hold different message counts {counts}; without sequence numbers the "
                "records cannot be paired exactly (record from the start, or use pairing 'timestamp')"
            )
    stream.sort(key=lambda item: item[0])
    assembler = StepAssembler(max_pending=len(stream) + 1)
    stamps: dict[int, int] = {}
    records: list[StepRecord] = []
    for stamp, part, number, data in stream:
        try:
            value = decoders[part](data)
        except MessageRejected as err:
            stats.rejected[err.kind] += 1
            continue
        if part == "observation":
            stamps[number] = stamp
        for record in assembler.add(part, number, value):
            record.stamp_ns = stamps.pop(record.index)
            records.append(record)
    if pairing == "order" and records and records[0].event != StepEvent.RESET:
        raise BagError(f"{path}: the first record is not a reset, so the recording missed the start; cannot pair")
    stats.lost_records, stats.duplicates = assembler.stats.lost, assembler.stats.duplicates
    return BagRecording(
        path, pairing, tuple(observations.shape or ()), observations.dtype or "", env_info, records, stats
    )


def _pair_by_timestamp(
    path: Path,
    bag_input: BagInput,
    resolved: dict[str, str | None],
    types: dict[str, str],
    messages: dict[str, list[tuple[int, bytes]]],
    env_info: EnvInfo | None,
    stats: BagStats,
) -> BagRecording:
    observations = _ObservationReader(types[resolved["observation"]], env_info, bag_input.options())
    flag = flag_decoder(types[resolved["catastrophe"]])
    # Flags sort before an observation with the same stamp: a flag at t belongs to the observation at t.
    events: list[tuple[int, int, bytes]] = [(stamp, 0, data) for stamp, data in messages[resolved["catastrophe"]]]
    events += [(stamp, 1, data) for stamp, data in messages[resolved["observation"]]]
    events.sort(key=lambda item: (item[0], item[1]))
    max_gap_ns = int(bag_input.max_gap_s * 1e9)
    records: list[StepRecord] = []
    level = pending = in_episode = False
    previous: StepRecord | None = None

    def emit(observation: np.ndarray, stamp: int, catastrophe: bool, event: StepEvent) -> StepRecord:
        record = StepRecord(len(records) + 1, observation, 0.0, catastrophe, event, stamp_ns=stamp)
        records.append(record)
        return record

    for stamp, kind, data in events:
        try:
            value = flag(deserialize(data, types[resolved["catastrophe"]])) if kind == 0 else observations(data)
        except MessageRejected as err:
            stats.rejected[err.kind] += 1
            continue
        if kind == 0:
            pending = pending or (value and (bag_input.flag_mode == "every" or not level))
            level = value
            continue
        if pending:
            pending = False
            if in_episode:
                ends = bag_input.catastrophe_ends_episode
                previous = emit(value, stamp, True, StepEvent.TERMINATED if ends else StepEvent.STEP)
                in_episode = not ends
            else:
                stats.skipped_observations += 1
            continue
        if level and bag_input.flag_mode == "rising":
            stats.skipped_observations += 1
            continue
        if in_episode and max_gap_ns and stamp - previous.stamp_ns > max_gap_ns:
            emit(previous.observation, previous.stamp_ns, False, StepEvent.TRUNCATED)
            in_episode = False
        previous = emit(value, stamp, False, StepEvent.STEP if in_episode else StepEvent.RESET)
        in_episode = True
    return BagRecording(
        path, "timestamp", tuple(observations.shape or ()), observations.dtype or "", env_info, records, stats
    )


def read_bags(paths: Sequence[str | Path], bag_input: BagInput | None = None) -> list[BagRecording]:
    """Read several bags; they must agree on the observation shape and dtype."""
    recordings = [read_bag(path, bag_input) for path in paths]
    layouts = {(r.observation_shape, r.observation_dtype) for r in recordings if r.records}
    if len(layouts) > 1:
        raise ConfigError(f"the bags hold observations of different shapes or dtypes: {sorted(layouts)}")
    return recordings
