"""Reward rules on a robot stack's messages: accumulated as messages arrive, one agent tick's reward per :meth:`take`.

Kinds (config key ``reward_rule``, grammar in :mod:`.parsing`):

* ``{"kind": "float_topic", "topic": "reward"}``: the *sum* of the ``std_msgs/Float32`` values
  received since the last tick (a publisher of per-step rewards loses nothing to a slower agent);
  a value that would take the sum beyond float32 is rejected (``"range"``) and left out of it;
* ``{"kind": "forward_speed", "topic": "odom", "scale": 1.0}``: ``scale`` × the mean
  ``twist.linear.x`` (m/s) of the Odometry messages since the last tick (0 if none);
* ``{"kind": "angular_progress", "topic": "odom", "center": [0, 0], "reward_per_lap": 1.0}``:
  the counter-clockwise angle the Odometry position swept around ``center`` since the last
  tick, in laps × ``reward_per_lap`` (clockwise is negative). The first message after
  :meth:`clear` gives 0.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any, Protocol

import numpy as np
from nav_msgs.msg import Odometry
from std_msgs.msg import Float32

from fear_ros.rules.parsing import parse_reward
from msg_adapters.errors import MessageRejected
from msg_adapters.odometry import OdometryAdapter
from msg_adapters.scalars import reward_from_msg

_FLOAT32_MAX = float(np.finfo(np.float32).max)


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


def reward_rule_from_config(config: Any) -> RewardRule:
    """A reward rule from the ``reward_rule`` object or its JSON text (kinds in the module docstring)."""
    rule = parse_reward(config)
    options = rule.options
    if rule.kind == "float_topic":
        return FloatTopicReward(options["topic"])
    if rule.kind == "forward_speed":
        return ForwardSpeedReward(options["topic"], options["scale"])
    return AngularProgressReward(options["topic"], options["center"], options["reward_per_lap"])
