"""A robot's topics as one agent interface, by configuration: state vector, catastrophe, reward, actions.

Nothing here imports rclpy: times are integer nanoseconds chosen by the caller (the node passes its
clock's ``now().nanoseconds``, which is sim time under ``use_sim_time``), so the staleness and
latching logic is tested without ROS.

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

Catastrophe (:class:`CatastropheRule`, config key ``catastrophe_rule``)
    One predicate or a JSON list of them (a catastrophe when *any* holds), checked on every message
    as it arrives and latched until :meth:`CatastropheRule.take`, so a catastrophe between two agent
    ticks is never missed:

    * ``{"kind": "bool_topic", "topic": "bumper"}``: a ``std_msgs/Bool`` reads true;
    * ``{"kind": "min_range_below", "topic": "scan", "radius": 0.25}``: the nearest cleaned range of
      a LaserScan (:func:`.laser.min_range`, metres) is below ``radius``.

    :meth:`CatastropheRule.clear` (at an episode reset) also *disarms* each predicate until its
    topic delivers one message that shows no catastrophe: a bumper that stays true until the reset
    may still have true messages in flight when the reset service answers, and those must not end
    the new episode. (A robot reset into contact is therefore only counted once it is free again.)

Reward (config key ``reward_rule``; :meth:`take` gives the reward of one agent tick)
    * ``{"kind": "float_topic", "topic": "reward"}``: the *sum* of the ``std_msgs/Float32`` values
      received since the last tick (a publisher of per-step rewards loses nothing to a slower agent);
      a value that would take the sum beyond float32 is rejected (``"range"``) and left out of it;
    * ``{"kind": "forward_speed", "topic": "odom", "scale": 1.0}``: ``scale`` × the mean
      ``twist.linear.x`` (m/s) of the Odometry messages since the last tick (0 if none);
    * ``{"kind": "angular_progress", "topic": "odom", "center": [0, 0], "reward_per_lap": 1.0}``:
      the counter-clockwise angle the Odometry position swept around ``center`` since the last
      tick, in laps × ``reward_per_lap`` (clockwise is negative). The first message after
      :meth:`clear` gives 0.

Actions (config key ``twist_table``): a JSON list of ``[linear_x, angular_z]`` pairs, see
:class:`.twist.TwistTable`.

Configuration mistakes raise ``ValueError`` at construction; bad messages raise
:class:`~msg_adapters.errors.MessageRejected` from ``update``.
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np
from nav_msgs.msg import Odometry
from sensor_msgs.msg import Image, Imu, JointState, LaserScan
from std_msgs.msg import Bool, Float32, Float32MultiArray

from msg_adapters import arrays, image
from msg_adapters.errors import MessageRejected
from msg_adapters.imu import ImuAdapter
from msg_adapters.joint_state import JointStateAdapter
from msg_adapters.laser import LaserScanAdapter, min_range
from msg_adapters.odometry import OdometryAdapter
from msg_adapters.scalars import flag_from_msg, reward_from_msg
from msg_adapters.twist import TwistTable

_FLOAT32_MAX = float(np.finfo(np.float32).max)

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
        if type(msg) is not part.msg_type:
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


# --- catastrophe ------------------------------------------------------------------------------------


@dataclass(frozen=True)
class CatastrophePredicate:
    """One condition on one topic: ``test(msg)`` is true when ``msg`` shows a catastrophe."""

    topic: str
    msg_type: type
    test: Callable[[Any], bool]
    description: str

    @classmethod
    def from_config(cls, entry: Mapping[str, Any]) -> CatastrophePredicate:
        """From ``{"kind": "bool_topic" | "min_range_below", "topic": ..., ...}`` (module docstring)."""
        if not isinstance(entry, Mapping):
            raise ValueError(f"a catastrophe predicate is an object with 'kind' and 'topic', got {entry!r}")
        kind = entry.get("kind")
        topic = _required_topic(entry, "catastrophe predicate")
        where = f"catastrophe predicate {kind!r} on '{topic}'"
        if kind == "bool_topic":
            _options(entry, {}, where, ("kind", "topic"))
            return cls(topic, Bool, flag_from_msg, f"'{topic}' is true")
        if kind == "min_range_below":
            radius = _options(entry, {"radius": None}, where, ("kind", "topic"))["radius"]
            if isinstance(radius, bool) or not isinstance(radius, (int, float)) or not radius > 0:
                raise ValueError(f"{where}: radius must be a positive number of metres, got {radius!r}")
            return cls(topic, LaserScan, lambda msg: min_range(msg) < radius, f"min range of '{topic}' < {radius} m")
        raise ValueError(f"unknown catastrophe kind {kind!r}; expected 'bool_topic' or 'min_range_below'")


class CatastropheRule:
    """Checks every incoming message against its predicates and latches a catastrophe until :meth:`take`."""

    def __init__(self, predicates: Sequence[CatastrophePredicate]) -> None:
        if not predicates:
            raise ValueError("a catastrophe rule needs at least one predicate")
        self.predicates = tuple(predicates)
        _merged_topics([{p.topic: p.msg_type} for p in self.predicates])
        self.armed = [True] * len(self.predicates)  #: per predicate: false from clear() until a negative message
        self.latched = False
        self.latched_stamp_ns: int | None = None  #: when the first catastrophe since the last take was seen
        self.latched_reason = ""

    @classmethod
    def from_config(cls, config: str | Mapping[str, Any] | Sequence[Mapping[str, Any]]) -> CatastropheRule:
        """From the ``catastrophe_rule`` object, a list of them (any), or the JSON text of either."""
        entries = _parsed(config, "catastrophe_rule")
        entries = [entries] if isinstance(entries, Mapping) else entries
        if not isinstance(entries, Sequence) or isinstance(entries, str):
            raise ValueError(f"catastrophe_rule must be an object or a list of objects, got {entries!r}")
        return cls([CatastrophePredicate.from_config(entry) for entry in entries])

    @property
    def topics(self) -> dict[str, type]:
        """Topic -> message class to subscribe to."""
        return {p.topic: p.msg_type for p in self.predicates}

    def update(self, topic: str, msg: Any, stamp_ns: int) -> bool:
        """Check ``msg``; ``True`` if it shows a catastrophe (then latched). Other topics are ignored.

        A disarmed predicate (after :meth:`clear`) ignores positive messages and re-arms on a negative one.
        """
        hit = False
        for i, predicate in enumerate(self.predicates):
            if predicate.topic != topic:
                continue
            if type(msg) is not predicate.msg_type:
                raise MessageRejected(
                    "type", f"'{topic}' carries {type_name(predicate.msg_type)}, got {type(msg).__name__}"
                )
            positive = predicate.test(msg)
            if not self.armed[i]:
                self.armed[i] = not positive
                continue
            if positive:
                hit = True
                if not self.latched:
                    self.latched, self.latched_stamp_ns, self.latched_reason = (
                        True,
                        int(stamp_ns),
                        predicate.description,
                    )
        return hit

    def take(self) -> bool:
        """Whether a catastrophe was seen since the last call; clears the latch (predicates stay armed)."""
        latched = self.latched
        self.latched, self.latched_stamp_ns, self.latched_reason = False, None, ""
        return latched

    def clear(self) -> None:
        """At an episode reset: drop a latched catastrophe and disarm every predicate (module docstring)."""
        self.latched, self.latched_stamp_ns, self.latched_reason = False, None, ""
        self.armed = [False] * len(self.predicates)


# --- reward -----------------------------------------------------------------------------------------


class RewardRule(Protocol):
    """Accumulates a reward from messages; :meth:`take` returns one agent tick's reward and restarts."""

    topics: dict[str, type]

    def update(self, topic: str, msg: Any, stamp_ns: int) -> bool: ...

    def take(self) -> float: ...

    def clear(self) -> None: ...


class FloatTopicReward:
    """The sum of ``std_msgs/Float32`` rewards received since the last :meth:`take`."""

    def __init__(self, topic: str) -> None:
        self.topics = {topic: Float32}
        self.topic = topic
        self.total = 0.0

    def update(self, topic: str, msg: Any, stamp_ns: int) -> bool:
        if topic != self.topic:
            return False
        reward = reward_from_msg(msg)
        total = self.total + reward
        # Every value fits float32, but a sum may not: the tick's record and the replay buffer hold float32.
        if abs(total) > _FLOAT32_MAX:
            raise MessageRejected("range", f"reward {reward} would take the sum since the last tick beyond float32")
        self.total = total
        return True

    def take(self) -> float:
        total, self.total = self.total, 0.0
        return total

    def clear(self) -> None:
        self.total = 0.0


class ForwardSpeedReward:
    """``scale`` × mean ``twist.linear.x`` of the Odometry messages since the last :meth:`take` (0 if none)."""

    def __init__(self, topic: str, scale: float = 1.0) -> None:
        self.topics = {topic: Odometry}
        self.topic = topic
        self.scale = float(scale)
        self._speeds = OdometryAdapter(["vx"])
        self.total, self.count = 0.0, 0

    def update(self, topic: str, msg: Any, stamp_ns: int) -> bool:
        if topic != self.topic:
            return False
        self.total += float(self._speeds.to_array(msg)[0])
        self.count += 1
        return True

    def take(self) -> float:
        reward = self.scale * self.total / self.count if self.count else 0.0
        self.clear()
        return reward

    def clear(self) -> None:
        self.total, self.count = 0.0, 0


class AngularProgressReward:
    """Counter-clockwise laps swept around ``center`` by the Odometry position, × ``reward_per_lap``."""

    def __init__(self, topic: str, center: Sequence[float] = (0.0, 0.0), reward_per_lap: float = 1.0) -> None:
        self.topics = {topic: Odometry}
        self.topic = topic
        self.center = (float(center[0]), float(center[1]))
        self.reward_per_lap = float(reward_per_lap)
        self._positions = OdometryAdapter(["x", "y"])
        self.previous_angle: float | None = None
        self.swept = 0.0

    def update(self, topic: str, msg: Any, stamp_ns: int) -> bool:
        if topic != self.topic:
            return False
        x, y = (float(v) for v in self._positions.to_array(msg))
        angle = math.atan2(y - self.center[1], x - self.center[0])
        if self.previous_angle is not None:
            self.swept += wrap_angle(angle - self.previous_angle)
        self.previous_angle = angle
        return True

    def take(self) -> float:
        swept, self.swept = self.swept, 0.0
        return self.reward_per_lap * swept / (2.0 * math.pi)

    def clear(self) -> None:
        self.previous_angle, self.swept = None, 0.0


def wrap_angle(angle: float) -> float:
    """``angle`` wrapped into [-π, π)."""
    return (angle + math.pi) % (2.0 * math.pi) - math.pi


def reward_rule_from_config(config: str | Mapping[str, Any]) -> RewardRule:
    """A reward rule from the ``reward_rule`` object or its JSON text (kinds in the module docstring)."""
    entry = _parsed(config, "reward_rule")
    if not isinstance(entry, Mapping):
        raise ValueError(f"reward_rule must be an object with 'kind' and 'topic', got {entry!r}")
    kind = entry.get("kind")
    topic = _required_topic(entry, "reward rule")
    where = f"reward rule {kind!r} on '{topic}'"
    if kind == "float_topic":
        _options(entry, {}, where, ("kind", "topic"))
        return FloatTopicReward(topic)
    if kind == "forward_speed":
        scale = _options(entry, {"scale": 1.0}, where, ("kind", "topic"))["scale"]
        return ForwardSpeedReward(topic, _finite_number(scale, f"{where}: scale"))
    if kind == "angular_progress":
        options = _options(entry, {"center": [0.0, 0.0], "reward_per_lap": 1.0}, where, ("kind", "topic"))
        center = options["center"]
        if isinstance(center, str) or not isinstance(center, Sequence) or len(center) != 2:
            raise ValueError(f"{where}: center must be [x, y], got {center!r}")
        center = [_finite_number(c, f"{where}: center") for c in center]
        return AngularProgressReward(
            topic, center, _finite_number(options["reward_per_lap"], f"{where}: reward_per_lap")
        )
    raise ValueError(f"unknown reward kind {kind!r}; expected 'float_topic', 'forward_speed' or 'angular_progress'")


# --- everything together ----------------------------------------------------------------------------


@dataclass
class RobotInterface:
    """State, catastrophe, reward and actions of one robot, built from the four JSON parameters."""

    state: CompositeState
    catastrophe: CatastropheRule
    reward: RewardRule
    actions: TwistTable
    topics: dict[str, type] = field(init=False)

    def __post_init__(self) -> None:
        self.topics = _merged_topics([self.state.topics, self.catastrophe.topics, self.reward.topics])

    @classmethod
    def from_json(
        cls,
        state_topics: str,
        catastrophe_rule: str,
        reward_rule: str,
        twist_table: str,
        stamp_source: str = "receive",
    ) -> RobotInterface:
        """From the ROS string parameters of the same names; ``ValueError`` names the faulty one."""
        return cls(
            CompositeState.from_config(state_topics, stamp_source),
            CatastropheRule.from_config(catastrophe_rule),
            reward_rule_from_config(reward_rule),
            TwistTable.from_json(twist_table),
        )

    def update(self, topic: str, msg: Any, stamp_ns: int) -> None:
        """Give ``msg`` to the state, the catastrophe rule and the reward rule.

        Each consumer that accepts it is updated even if another rejects it; the first
        :class:`MessageRejected` is raised afterwards, for the node to count.
        """
        first_error: MessageRejected | None = None
        for consumer in (self.catastrophe, self.reward, self.state):
            try:
                consumer.update(topic, msg, stamp_ns)
            except MessageRejected as error:
                first_error = first_error or error
        if first_error is not None:
            raise first_error

    def clear(self) -> None:
        """Forget readings, latched catastrophes and accumulated reward (at an episode reset)."""
        self.state.clear()
        self.catastrophe.clear()
        self.reward.clear()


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


def _finite_number(value: Any, what: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise ValueError(f"{what} must be a finite number, got {value!r}")
    return float(value)


def _merged_topics(maps: Sequence[Mapping[str, type]]) -> dict[str, type]:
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
