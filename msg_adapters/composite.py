"""Several topics as one state vector, by configuration: each message adapted, concatenated when all are fresh.

Nothing here imports rclpy: times are integer nanoseconds chosen by the caller (the node passes its
clock's ``now().nanoseconds``, which is sim time under ``use_sim_time``), so the staleness logic is
tested without ROS.

State (:class:`CompositeState`, config key ``state_topics``)
    A JSON list of parts, each ``{"topic": ..., "type": ..., <adapter options>}``; the state vector
    is the float32 concatenation of the parts' arrays in list order:

    ===============================  ==============================================================
    ``type``                         options (required unless a default is given)
    ===============================  ==============================================================
    ``sensor_msgs/msg/LaserScan``    ``num_beams``: sector minima / range_max (:mod:`.laser`)
    ``nav_msgs/msg/Odometry``        ``fields``: e.g. ``["vx", "vyaw"]`` (:mod:`.odometry`)
    ``sensor_msgs/msg/JointState``   ``names``; ``fields`` = ``["position", "velocity"]`` (:mod:`.joint_state`)
    ``sensor_msgs/msg/Imu``          ``fields``: e.g. ``["roll", "pitch", "vyaw"]`` (:mod:`.imu`)
    ``sensor_msgs/msg/Image``        ``size`` = ``[height, width]``; ``grayscale`` = false: resized,
                                     scaled to [0, 1] for uint8/uint16 (floats kept), flattened (C, H, W)
    ``std_msgs/msg/Float32MultiArray``  ``size``: number of values, flattened (:mod:`.arrays`)
    ===============================  ==============================================================

    Types may also be written ``pkg/Name``. Each part keeps its latest array and the time it was
    taken: the caller's receive time, or with ``stamp_source="header"`` the message's header stamp
    (headerless types use the receive time; a zero header stamp is then rejected). :meth:`latest`
    returns ``None`` while any part is missing or older than the staleness limit, so an agent never
    acts on stale data. A stamp in the future (clock skew) counts as fresh.

A part's message may also come as CDR bytes (an rclpy ``raw=True`` subscription's):
:meth:`CompositeState.update_serialized` decodes them at once (:mod:`.serialized`: the same values and
rejections as rclpy's message), :meth:`CompositeState.receive_serialized` keeps the newest per topic for
:meth:`CompositeState.read_received` to decode when the state is needed.

The robot's catastrophe and reward rules, and the interface that joins them with this state and
the twist table, live with the rule language (:mod:`fear_ros.rules`).

Configuration mistakes raise ``ValueError`` at construction; bad messages raise
:class:`~msg_adapters.errors.MessageRejected` from ``update``.
"""

from __future__ import annotations

import json
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np
from nav_msgs.msg import Odometry
from sensor_msgs.msg import Image, Imu, JointState, LaserScan
from std_msgs.msg import Bool, Float32, Float32MultiArray

from msg_adapters import arrays, image, serialized
from msg_adapters.errors import MessageRejected, is_message_of
from msg_adapters.imu import ImuAdapter
from msg_adapters.joint_state import JointStateAdapter
from msg_adapters.laser import LaserScanAdapter
from msg_adapters.odometry import OdometryAdapter

#: The message types this module reads, by their ROS 2 names.
MESSAGE_TYPES: dict[str, type] = {
    "sensor_msgs/msg/LaserScan": LaserScan,
    "nav_msgs/msg/Odometry": Odometry,
    "sensor_msgs/msg/JointState": JointState,
    "sensor_msgs/msg/Imu": Imu,
    "sensor_msgs/msg/Image": Image,
    "std_msgs/msg/Float32MultiArray": Float32MultiArray,
    "std_msgs/msg/Bool": Bool,
    "std_msgs/msg/Float32": Float32,
}


def message_type(name: str) -> type:
    """The message class named ``pkg/msg/Name`` (or ``pkg/Name``); ``ValueError`` unless in :data:`MESSAGE_TYPES`."""
    if isinstance(name, str) and name.count("/") == 1:
        package, _, base = name.partition("/")
        name = f"{package}/msg/{base}"
    if name not in MESSAGE_TYPES:
        raise ValueError(f"unsupported message type {name!r}; supported: {sorted(MESSAGE_TYPES)}")
    return MESSAGE_TYPES[name]


def type_name(msg_type: type) -> str:
    """The ROS 2 name (``pkg/msg/Name``) of a class in :data:`MESSAGE_TYPES`."""
    return next(name for name, cls in MESSAGE_TYPES.items() if cls is msg_type)


def header_stamp_ns(msg: Any) -> int | None:
    """``msg.header.stamp`` in nanoseconds, or ``None`` for a message type without a header."""
    header = getattr(msg, "header", None)
    if header is None:
        return None
    return int(header.stamp.sec) * 1_000_000_000 + int(header.stamp.nanosec)


class StateAdapter(Protocol):
    """What a state part needs from an adapter: its message class, a fixed size, a float32 vector."""

    msg_type: type

    @property
    def size(self) -> int: ...

    def to_array(self, msg: Any) -> np.ndarray: ...


class ImageStateAdapter:
    """An Image as a flat float32 vector: resized (and optionally grey), uint8/uint16 scaled to [0, 1]."""

    msg_type = Image

    def __init__(self, size: Sequence[int], grayscale: bool = False, channels: int = 3) -> None:
        if isinstance(size, str) or len(size) != 2 or not all(isinstance(s, int) and s > 0 for s in size):
            raise ValueError(f"image size must be [height, width] positive integers, got {size!r}")
        self.shape = (int(size[0]), int(size[1]))
        self.grayscale = bool(grayscale)
        self.channels = 1 if grayscale else int(channels)

    @property
    def size(self) -> int:
        """Length of :meth:`to_array`'s result."""
        return self.shape[0] * self.shape[1] * self.channels

    def to_array(self, msg: Image) -> np.ndarray:
        """Resized (C, H, W) image, flattened; a channel count other than configured is ``"size"``."""
        values = image.resize(msg, self.shape, grayscale=self.grayscale, channels_first=True)
        if values.size != self.size:
            raise MessageRejected("size", f"image gives {values.size} values after resizing, expected {self.size}")
        flat = values.reshape(-1).astype(np.float32)
        if values.dtype in (np.uint8, np.uint16):
            flat /= np.float32(np.iinfo(values.dtype).max)
        arrays.require_finite(flat, "image")
        return flat


class ArrayStateAdapter:
    """A Float32MultiArray of ``size`` finite values, flattened."""

    msg_type = Float32MultiArray

    def __init__(self, size: int) -> None:
        if isinstance(size, bool) or not isinstance(size, int) or size < 1:
            raise ValueError(f"array size must be a positive integer, got {size!r}")
        self._size = size

    @property
    def size(self) -> int:
        """Length of :meth:`to_array`'s result."""
        return self._size

    def to_array(self, msg: Float32MultiArray) -> np.ndarray:
        """The values as an owned float32 vector (rejections as :func:`.arrays.to_array`)."""
        values = arrays.to_array(msg, copy=True).reshape(-1)
        if values.size != self._size:
            raise MessageRejected("size", f"expected {self._size} values, got {values.size}")
        return values


# Part config -> adapter, with the option keys each type accepts (required ones have no default).
_PART_OPTIONS: dict[type, tuple[dict[str, Any], Callable[..., StateAdapter]]] = {
    LaserScan: ({"num_beams": None}, lambda num_beams: LaserScanAdapter(num_beams)),
    Odometry: ({"fields": None}, lambda fields: OdometryAdapter(fields)),
    JointState: (
        {"names": None, "fields": ["position", "velocity"]},
        lambda names, fields: JointStateAdapter(names, fields),
    ),
    Imu: ({"fields": None}, lambda fields: ImuAdapter(fields)),
    Image: (
        {"size": None, "grayscale": False, "channels": 3},
        lambda size, grayscale, channels: ImageStateAdapter(size, grayscale, channels),
    ),
    Float32MultiArray: ({"size": None}, lambda size: ArrayStateAdapter(size)),
}


@dataclass
class StatePart:
    """One topic of the state: its adapter and where its values sit in the state vector."""

    topic: str
    adapter: StateAdapter
    offset: int = 0

    @property
    def msg_type(self) -> type:
        return self.adapter.msg_type

    @property
    def size(self) -> int:
        return self.adapter.size

    @classmethod
    def from_config(cls, entry: Mapping[str, Any]) -> StatePart:
        """A part from ``{"topic": ..., "type": ..., <options>}`` (options in the module docstring)."""
        if not isinstance(entry, Mapping):
            raise ValueError(f"a state part is an object with 'topic' and 'type', got {entry!r}")
        topic = _required_topic(entry, "state part")
        msg_type = message_type(entry.get("type"))
        if msg_type not in _PART_OPTIONS:
            raise ValueError(f"{type_name(msg_type)} cannot be a state part; use one of {_part_type_names()}")
        options, build = _PART_OPTIONS[msg_type]
        kwargs = _options(entry, options, f"state part '{topic}' ({type_name(msg_type)})", ("topic", "type"))
        return cls(topic, build(**kwargs))


@dataclass
class _Reading:
    values: np.ndarray
    stamp_ns: int


@dataclass
class _Unread:
    raw: bytes
    stamp_ns: int


class CompositeState:
    """The latest array of each configured topic, concatenated into one state vector when all are fresh."""

    def __init__(self, parts: Sequence[StatePart], stamp_source: str = "receive") -> None:
        if not parts:
            raise ValueError("a composite state needs at least one part")
        if stamp_source not in ("receive", "header"):
            raise ValueError(f"stamp_source must be 'receive' or 'header', got {stamp_source!r}")
        topics = [part.topic for part in parts]
        if len(set(topics)) != len(topics):
            raise ValueError(f"state parts repeat a topic: {topics}")
        offset = 0
        self.parts: dict[str, StatePart] = {}
        for part in parts:
            part.offset = offset
            offset += part.size
            self.parts[part.topic] = part
        self.size = offset
        self.stamp_source = stamp_source
        self._readings: dict[str, _Reading] = {}
        self._unread: dict[str, _Unread] = {}
        #: Serialized messages replaced by a newer one of their topic before :meth:`read_received` read them.
        self.unread_replaced = 0

    @classmethod
    def from_config(cls, config: str | Sequence[Mapping[str, Any]], stamp_source: str = "receive") -> CompositeState:
        """From the ``state_topics`` list (or its JSON text)."""
        entries = _parsed(config, "state_topics")
        if isinstance(entries, Mapping) or not isinstance(entries, Sequence):
            raise ValueError(f"state_topics must be a list of parts, got {entries!r}")
        return cls([StatePart.from_config(entry) for entry in entries], stamp_source)

    @property
    def topics(self) -> dict[str, type]:
        """Topic -> message class to subscribe to."""
        return {topic: part.msg_type for topic, part in self.parts.items()}

    def update(self, topic: str, msg: Any, stamp_ns: int) -> bool:
        """Store ``msg`` as ``topic``'s latest, taken at ``stamp_ns`` (receive time, ns); ``False`` if not a part.

        A rejected message (:class:`MessageRejected`) leaves the previous reading in place, which then
        ages towards staleness.
        """
        part = self.parts.get(topic)
        if part is None:
            return False
        if not is_message_of(msg, part.msg_type):
            raise MessageRejected("type", f"'{topic}' carries {type_name(part.msg_type)}, got {type(msg).__name__}")
        values = part.adapter.to_array(msg)
        stamp = int(stamp_ns)
        if self.stamp_source == "header":
            header = header_stamp_ns(msg)
            if header == 0:
                raise MessageRejected("range", f"'{topic}' has a zero header stamp, but stamp_source is 'header'")
            stamp = stamp if header is None else header
        self._readings[topic] = _Reading(values, stamp)
        return True

    def update_serialized(self, topic: str, raw: bytes, stamp_ns: int) -> bool:
        """:meth:`update` with ``topic``'s message as CDR bytes (a raw subscription's), decoded by
        :mod:`.serialized` without building rclpy's message; bytes that do not decode are ``"layout"``."""
        part = self.parts.get(topic)
        if part is None:
            return False
        return self.update(topic, serialized.decode(raw, part.msg_type), stamp_ns)

    def prepare_serialized(self) -> None:
        """Build every part's decoder now (:func:`.serialized.prepare`), so the first read is not the slow one."""
        for part in self.parts.values():
            serialized.prepare(part.msg_type)

    def receive_serialized(self, topic: str, raw: bytes, stamp_ns: int) -> bool:
        """Keep ``raw`` (CDR bytes) as ``topic``'s newest message, received at ``stamp_ns``, to be decoded by
        :meth:`read_received`; ``False`` if not a part, ``"type"`` unless bytes.

        For a reader that needs the state less often than it arrives (the shield, once per command): it decodes
        only the messages it uses, and a message's decode never delays what runs right after its arrival. An
        unread message of the same topic is replaced (counted in :attr:`unread_replaced`).
        """
        if topic not in self.parts:
            return False
        if not isinstance(raw, (bytes, bytearray, memoryview)):
            raise MessageRejected("type", f"'{topic}': expected serialized bytes, got {type(raw).__name__}")
        if topic in self._unread:
            self.unread_replaced += 1
        self._unread[topic] = _Unread(bytes(raw), int(stamp_ns))
        return True

    def read_received(self) -> list[tuple[str, MessageRejected]]:
        """Decode every unread message into its part's reading (:meth:`update_serialized`); the rejections.

        A rejected message leaves the previous reading in place, as in :meth:`update`: the state then ages
        from that reading's stamp, so bad input ends in staleness, never in a reading made of it.
        """
        unread, self._unread = self._unread, {}
        rejected = []
        for topic, message in unread.items():
            try:
                self.update_serialized(topic, message.raw, message.stamp_ns)
            except MessageRejected as err:
                rejected.append((topic, err))
        return rejected

    def stale_topics(self, now_ns: int, max_age_ns: int) -> list[str]:
        """Parts with no reading or one older than ``max_age_ns`` at ``now_ns``, in configuration order."""
        return [
            topic
            for topic in self.parts
            if topic not in self._readings or now_ns - self._readings[topic].stamp_ns > max_age_ns
        ]

    def latest(self, now_ns: int, max_age_ns: int) -> np.ndarray | None:
        """The state vector (a new float32 array of :attr:`size`), or ``None`` if any part is missing or stale."""
        if self.stale_topics(now_ns, max_age_ns):
            return None
        return np.concatenate([self._readings[topic].values for topic in self.parts])

    def oldest_stamp_ns(self) -> int | None:
        """Stamp of the oldest reading, ``None`` until every part has one (what :meth:`latest` is as old as)."""
        if len(self._readings) < len(self.parts):
            return None
        return min(reading.stamp_ns for reading in self._readings.values())

    def clear(self) -> None:
        """Forget every reading (after a reset, so no pre-reset data reaches the new episode)."""
        self._readings.clear()
        self._unread.clear()


# --- config helpers ---------------------------------------------------------------------------------


def _parsed(config: Any, key: str) -> Any:
    if not isinstance(config, str):
        return config
    try:
        return json.loads(config)
    except json.JSONDecodeError as err:
        raise ValueError(f"{key} is not valid JSON: {err}") from None


def _required_topic(entry: Mapping[str, Any], what: str) -> str:
    topic = entry.get("topic")
    if not isinstance(topic, str) or not topic:
        raise ValueError(f"{what} needs a non-empty 'topic', got {dict(entry)!r}")
    return topic


def _options(entry: Mapping[str, Any], options: dict[str, Any], where: str, fixed: tuple[str, ...]) -> dict[str, Any]:
    """``entry``'s option values (defaults filled in); ``ValueError`` for unknown or missing keys."""
    unknown = sorted(set(entry) - set(options) - set(fixed))
    if unknown:
        raise ValueError(f"{where}: unknown key(s) {unknown}; known: {sorted(options)}")
    missing = sorted(name for name, default in options.items() if default is None and name not in entry)
    if missing:
        raise ValueError(f"{where}: missing key(s) {missing}")
    return {name: entry.get(name, default) for name, default in options.items()}


def merged_topics(maps: Sequence[Mapping[str, type]]) -> dict[str, type]:
    """One topic -> message class map; ``ValueError`` when two consumers read a topic as different types."""
    merged: dict[str, type] = {}
    for mapping in maps:
        for topic, msg_type in mapping.items():
            if merged.setdefault(topic, msg_type) is not msg_type:
                raise ValueError(
                    f"topic '{topic}' is configured as both {type_name(merged[topic])} and {type_name(msg_type)}"
                )
    return merged


def _part_type_names() -> list[str]:
    return [type_name(cls) for cls in _PART_OPTIONS]
