"""std_msgs scalars for one step: reward (Float32), catastrophe flag (Bool), episode event (UInt8)
and discrete action (Int32 or Int64).

Each pair validates in both directions, so a bad value fails at the publisher, where it is a bug,
and a bad message is refused at the subscriber, where it may come from any node.
"""

from __future__ import annotations

import math
from numbers import Integral, Real

import numpy as np
from std_msgs.msg import Bool, Float32, Int32, Int64, UInt8

from fear_ros.records import StepEvent
from msg_adapters.errors import MessageRejected, require_type

_FLOAT32_MAX = float(np.finfo(np.float32).max)


def reward_to_msg(reward: float) -> Float32:
    """Reward as Float32; rejects NaN/inf (``"nan"``) and values beyond float32 (``"range"``)."""
    return Float32(data=finite_reward(reward))


def reward_from_msg(msg: Float32) -> float:
    """The reward in ``msg``; rejects NaN/inf (``"nan"``)."""
    require_type(msg, Float32)
    return finite_reward(msg.data)


def flag_to_msg(flag: bool) -> Bool:
    """Catastrophe flag as Bool; only ``bool``/``np.bool_`` are accepted (``"dtype"``)."""
    return Bool(data=_strict_bool(flag))


def flag_from_msg(msg: Bool) -> bool:
    """The flag in ``msg``."""
    require_type(msg, Bool)
    return _strict_bool(msg.data)


def action_to_msg(action: int, num_actions: int, msg_type: type[Int32] | type[Int64] = Int32) -> Int32 | Int64:
    """Discrete action as Int32 (the action topic's type) or Int64; rejects actions outside ``[0, num_actions)``."""
    if msg_type not in (Int32, Int64):
        name = getattr(msg_type, "__name__", repr(msg_type))
        raise MessageRejected("type", f"actions travel as Int32 or Int64, not {name}")
    return msg_type(data=_action_index(action, num_actions))


def action_from_msg(msg: Int32 | Int64, num_actions: int) -> int:
    """The action in ``msg``; rejects actions outside ``[0, num_actions)`` (``"range"``)."""
    require_type(msg, Int32, Int64)
    return _action_index(msg.data, num_actions)


def event_to_msg(event: StepEvent | int) -> UInt8:
    """Episode event as UInt8; rejects values that are not a :class:`StepEvent` (``"range"``)."""
    return UInt8(data=int(step_event(event)))


def event_from_msg(msg: UInt8) -> StepEvent:
    """The :class:`StepEvent` in ``msg``; rejects unknown values (``"range"``)."""
    require_type(msg, UInt8)
    return step_event(msg.data)


def finite_reward(reward: object) -> float:
    """``reward`` as a float; refuses non-numbers (``"dtype"``), NaN/inf (``"nan"``), float32 overflow (``"range"``)."""
    if isinstance(reward, (bool, np.bool_)) or not isinstance(reward, Real):
        raise MessageRejected("dtype", f"a reward is a real number, got {type(reward).__name__}")
    value = float(reward)
    if not math.isfinite(value):
        raise MessageRejected("nan", f"reward must be finite, got {value}")
    if abs(value) > _FLOAT32_MAX:
        raise MessageRejected("range", f"reward {value} overflows float32")
    return value


def _strict_bool(flag: object) -> bool:
    # 0/1 integers are refused too: a number where a flag belongs is usually a wiring mistake.
    if not isinstance(flag, (bool, np.bool_)):
        raise MessageRejected("dtype", f"a flag is a bool, got {type(flag).__name__}")
    return bool(flag)


def _action_index(action: object, num_actions: int) -> int:
    if isinstance(num_actions, (bool, np.bool_)) or not isinstance(num_actions, Integral) or num_actions < 1:
        raise MessageRejected("range", f"num_actions must be a positive integer, got {num_actions!r}")
    if isinstance(action, (bool, np.bool_)) or not isinstance(action, Integral):
        raise MessageRejected("dtype", f"an action is an integer, got {type(action).__name__}")
    if not 0 <= action < num_actions:
        raise MessageRejected("range", f"action {action} outside [0, {num_actions})")
    return int(action)


def step_event(event: object) -> StepEvent:
    """``event`` as a :class:`StepEvent`; rejects non-integers (``"dtype"``) and unknown values (``"range"``)."""
    if isinstance(event, (bool, np.bool_)) or not isinstance(event, Integral):
        raise MessageRejected("dtype", f"an event is an integer, got {type(event).__name__}")
    try:
        return StepEvent(int(event))
    except ValueError:
        raise MessageRejected("range", f"unknown step event {event}; known: {[e.value for e in StepEvent]}") from None
