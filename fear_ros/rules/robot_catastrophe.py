"""Catastrophe rules on a robot stack's messages, checked as they arrive and latched between agent ticks.

Times are integer nanoseconds chosen by the caller (the node passes its clock's ``now().nanoseconds``),
so the latching is tested without ROS. Each condition of the rule (``bool_topic``, ``min_range_below``,
``state``; grammar in :mod:`.parsing`) reads one topic. A message *shows* a catastrophe when, with it:

* a condition on its topic holds (under ``any``, which a list means);
* for ``all``, every condition holds on its topic's latest message, and one of them holds on this one.

What was seen is latched until :meth:`CatastropheRule.take`, so a catastrophe between two ticks is
never missed. :meth:`CatastropheRule.clear` (at an episode reset) also *disarms* each condition until
its topic delivers one message that shows no catastrophe: a bumper that stays true until the reset
may still have true messages in flight when the reset service answers, and those must not end the
new episode. (A robot reset into contact is therefore only counted once it is free again.)
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from sensor_msgs.msg import LaserScan
from std_msgs.msg import Bool

from fear_ros.config.fields import ConfigError
from fear_ros.rules.parsing import ROBOT, Combination, Condition, Rule, conditions, parse_catastrophe
from msg_adapters.composite import CompositeState, merged_topics, type_name
from msg_adapters.errors import MessageRejected
from msg_adapters.laser import min_range
from msg_adapters.scalars import flag_from_msg


@dataclass(frozen=True)
class MessagePredicate:
    """One condition on one topic: ``test(msg)`` is true when ``msg`` shows a catastrophe."""

    topic: str
    msg_type: type
    test: Callable[[Any], bool]
    description: str


def message_predicate(condition: Condition, state: CompositeState | None) -> MessagePredicate:
    """The predicate of a robot-world condition; a ``state`` condition reads the part holding its index."""
    options, where = condition.options, f"{condition.where} ({condition.kind})"
    if condition.kind == "bool_topic":
        topic = options["topic"]
        return MessagePredicate(topic, Bool, flag_from_msg, f"'{topic}' is true")
    if condition.kind == "min_range_below":
        topic, radius = options["topic"], options["radius"]
        return MessagePredicate(
            topic, LaserScan, lambda msg: min_range(msg) < radius, f"min range of '{topic}' < {radius:g} m"
        )
    if condition.kind == "state":
        return _state_predicate(options["index"], options["above"], options["below"], state, where)
    raise ConfigError(f"{where}: kind {condition.kind!r} does not run on robot messages")


def _state_predicate(
    index: int, above: float | None, below: float | None, state: CompositeState | None, where: str
) -> MessagePredicate:
    if state is None:
        raise ConfigError(f"{where}: a 'state' condition needs the robot's state_topics")
    part = next((p for p in state.parts.values() if p.offset <= index < p.offset + p.size), None)
    if part is None:
        raise ConfigError(f"{where}: index {index} is outside the state vector ({state.size} values)")
    at = index - part.offset
    adapter = part.adapter

    def test(msg: Any) -> bool:
        value = float(adapter.to_array(msg)[at])
        return value > above if above is not None else value < below

    bound = f"> {above:g}" if above is not None else f"< {below:g}"
    return MessagePredicate(part.topic, part.msg_type, test, f"state[{index}] (value {at} of '{part.topic}') {bound}")


class CatastropheRule:
    """Checks every incoming message against its rule and latches a catastrophe until :meth:`take`."""

    def __init__(self, rule: Rule, state: CompositeState | None = None) -> None:
        self.rule = rule
        leaves = conditions(rule)
        self.predicates = tuple(message_predicate(leaf, state) for leaf in leaves)
        self._index = {id(leaf): i for i, leaf in enumerate(leaves)}
        merged_topics([{p.topic: p.msg_type} for p in self.predicates])
        self.armed = [True] * len(self.predicates)  #: per condition: false from clear() until a negative message
        self.holds = [False] * len(self.predicates)  #: per condition: its topic's latest (armed) message shows it
        self.latched = False
        self.latched_stamp_ns: int | None = None  #: when the first catastrophe since the last take was seen
        self.latched_reason = ""

    @classmethod
    def from_config(cls, config: Any, state: CompositeState | None = None) -> CatastropheRule:
        """From the ``catastrophe_rule`` parameter (an object, a list = any, or the JSON text of either)."""
        return cls(parse_catastrophe(config, "catastrophe_rule", ROBOT), state)

    @property
    def topics(self) -> dict[str, type]:
        """Topic -> message class to subscribe to."""
        return {p.topic: p.msg_type for p in self.predicates}

    def update(self, topic: str, msg: Any, stamp_ns: int) -> bool:
        """Check ``msg``; ``True`` if it shows a catastrophe (then latched). Other topics are ignored.

        A disarmed condition (after :meth:`clear`) ignores positive messages and re-arms on a negative one.
        """
        fresh: set[int] = set()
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
            self.holds[i] = positive
            if positive:
                fresh.add(i)
        reason = self._shown(self.rule, fresh) if fresh else None
        if reason is None:
            return False
        if not self.latched:
            self.latched, self.latched_stamp_ns, self.latched_reason = True, int(stamp_ns), reason
        return True

    def _shown(self, rule: Rule, fresh: set[int]) -> str | None:
        """Why ``rule`` is shown by the message that made ``fresh`` hold, or ``None``."""
        if isinstance(rule, Condition):
            i = self._index[id(rule)]
            return self.predicates[i].description if i in fresh else None
        if rule.op == "any":
            return next((r for r in (self._shown(child, fresh) for child in rule.children) if r), None)
        if all(self._holds(child) for child in rule.children) and any(
            self._shown(child, fresh) for child in rule.children
        ):
            return " and ".join(self.predicates[self._index[id(leaf)]].description for leaf in conditions(rule))
        return None

    def _holds(self, rule: Rule) -> bool:
        if isinstance(rule, Condition):
            return self.holds[self._index[id(rule)]]
        results = [self._holds(child) for child in rule.children]
        return any(results) if isinstance(rule, Combination) and rule.op == "any" else all(results)

    def take(self) -> bool:
        """Whether a catastrophe was seen since the last call; clears the latch (conditions stay armed)."""
        latched = self.latched
        self.latched, self.latched_stamp_ns, self.latched_reason = False, None, ""
        return latched

    def clear(self) -> None:
        """At an episode reset: drop a latched catastrophe and disarm every condition (module docstring)."""
        self.latched, self.latched_stamp_ns, self.latched_reason = False, None, ""
        self.armed = [False] * len(self.predicates)
        self.holds = [False] * len(self.predicates)
