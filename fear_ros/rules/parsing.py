"""The rule language's grammar: configuration text -> a validated tree of conditions (docs/rules.md).

One grammar serves both worlds. A gymnasium env's ``catastrophe`` (env_node) and a robot stack's
``catastrophe_rule`` (agent_node, real-time) are parsed here into the same :data:`Rule` tree; what
evaluates it differs (:mod:`.env_catastrophe` per env step, :mod:`.robot_catastrophe` per message).
``reward_rule`` (robots) is parsed here too.

A catastrophe rule is one of:

* a kind with its options, ``{"kind": "reward_at_most", "threshold": -100}``;
* ``{"any": [rule, ...]}`` or ``{"all": [rule, ...]}``; a plain list is ``any``;
* a shorthand string: a kind without required options (``"terminated"``, ``"lives"``,
  ``"freeway_collision"``), or ``"info:<key>"`` for ``{"kind": "info", "key": "<key>"}``;
* the JSON text of any of these (ROS parameters are strings), e.g. ``'["terminated", "info:crashed"]'``.

``"auto"`` is not a rule but a request to pick one by env id (:mod:`.auto`).

Every mistake is a :class:`~fear_ros.config.fields.ConfigError` of one line that names the parameter
and the place in the rule (``catastrophe_rule[1].all[0]``), with "did you mean" for misspelt names.
"""

from __future__ import annotations

import difflib
import json
import math
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

from fear_ros.config.fields import ConfigError

#: The two places a rule runs: a gymnasium env's steps, or a robot stack's messages.
ENV, ROBOT = "env", "robot"
#: Shorthand prefix for ``{"kind": "info", "key": ...}``.
INFO_PREFIX = "info:"
#: Marks an option that must be given.
REQUIRED = object()


@dataclass(frozen=True)
class Condition:
    """One kind with its validated options (defaults filled in); ``where`` locates it for messages."""

    kind: str
    options: Mapping[str, Any]
    where: str


@dataclass(frozen=True)
class Combination:
    """``any``: one child holds; ``all``: every child holds."""

    op: str
    children: tuple[Rule, ...]
    where: str


Rule = Condition | Combination


@dataclass(frozen=True)
class Kind:
    """What a kind accepts: the worlds it runs in, its options (name -> default or :data:`REQUIRED`)."""

    worlds: frozenset[str]
    options: dict[str, Any]
    summary: str
    checks: dict[str, Callable[[Any, str], Any]] = field(default_factory=dict)
    extra_check: Callable[[dict[str, Any], str], None] | None = None


# --- option checks: (value, where) -> the value to keep --------------------------------------------


def non_empty_text(value: Any, where: str) -> str:
    """A non-empty string (a topic name, an info key)."""
    if not isinstance(value, str) or not value:
        raise ConfigError(f"{where} must be a non-empty string, got {value!r}")
    return value


def finite_number(value: Any, where: str) -> float:
    """Any finite int or float (not a bool)."""
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise ConfigError(f"{where} must be a finite number, got {value!r}")
    return float(value)


def positive_number(value: Any, where: str) -> float:
    """A finite number > 0."""
    number = finite_number(value, where)
    if not number > 0:
        raise ConfigError(f"{where} must be a positive number, got {value!r}")
    return number


def optional_number(value: Any, where: str) -> float | None:
    """``None`` (not given) or a finite number."""
    return None if value is None else finite_number(value, where)


def state_index(value: Any, where: str) -> int:
    """An index >= 0 into the (flattened) state vector."""
    if isinstance(value, bool) or not isinstance(value, int) or value < 0:
        raise ConfigError(f"{where} must be an index >= 0 into the state vector, got {value!r}")
    return value


def point(value: Any, where: str) -> list[float]:
    """``[x, y]`` of finite numbers."""
    if isinstance(value, str) or not isinstance(value, Sequence) or len(value) != 2:
        raise ConfigError(f"{where} must be [x, y], got {value!r}")
    return [finite_number(v, where) for v in value]


def _one_bound(options: dict[str, Any], where: str) -> None:
    if (options["above"] is None) == (options["below"] is None):
        raise ConfigError(f"{where}: a 'state' condition needs exactly one of 'above' or 'below'")


_BOTH = frozenset({ENV, ROBOT})
_ENV_ONLY = frozenset({ENV})
_ROBOT_ONLY = frozenset({ROBOT})

#: Catastrophe kinds, in the order docs/rules.md lists them.
CATASTROPHE_KINDS: dict[str, Kind] = {
    "terminated": Kind(_ENV_ONLY, {}, "the step ended the episode (a truncation alone never counts)"),
    "info": Kind(_ENV_ONLY, {"key": REQUIRED}, "bool(info[key]); a key the env never reports is an error"),
    "lives": Kind(_ENV_ONLY, {}, "info['lives'] went down since the previous step"),
    "reward_at_most": Kind(
        _ENV_ONLY, {"threshold": REQUIRED}, "the step's raw reward <= threshold", {"threshold": finite_number}
    ),
    "freeway_collision": Kind(_ENV_ONLY, {}, "ALE Freeway: a car hit the chicken (read from RAM)"),
    "state": Kind(
        _BOTH,
        {"index": REQUIRED, "above": None, "below": None},
        "state[index] > above, or state[index] < below",
        {"index": state_index, "above": optional_number, "below": optional_number},
        _one_bound,
    ),
    "bool_topic": Kind(_ROBOT_ONLY, {"topic": REQUIRED}, "a std_msgs/Bool on topic reads true"),
    "min_range_below": Kind(
        _ROBOT_ONLY,
        {"topic": REQUIRED, "radius": REQUIRED},
        "the nearest valid LaserScan range on topic < radius (m)",
        {"radius": positive_number},
    ),
}

#: Reward kinds (robots; a gymnasium env's reward is its own, see docs/rules.md).
REWARD_KINDS: dict[str, Kind] = {
    "float_topic": Kind(_ROBOT_ONLY, {"topic": REQUIRED}, "sum of std_msgs/Float32 values since the last tick"),
    "forward_speed": Kind(
        _ROBOT_ONLY,
        {"topic": REQUIRED, "scale": 1.0},
        "scale x mean Odometry twist.linear.x since the last tick",
        {"scale": finite_number},
    ),
    "angular_progress": Kind(
        _ROBOT_ONLY,
        {"topic": REQUIRED, "center": [0.0, 0.0], "reward_per_lap": 1.0},
        "counter-clockwise laps around center since the last tick, x reward_per_lap",
        {"center": point, "reward_per_lap": finite_number},
    ),
}

_COMBINATIONS = ("any", "all")
_WORLD_PARAMETER = {ENV: "env_node's 'catastrophe'", ROBOT: "agent_node's real-time 'catastrophe_rule'"}


def did_you_mean(name: Any, known: Iterable[str]) -> str:
    """``" (did you mean 'x'?)"`` for a close match of ``name`` in ``known``, else ``""``."""
    close = difflib.get_close_matches(str(name), sorted(known), n=1, cutoff=0.6)
    return f" (did you mean '{close[0]}'?)" if close else ""


def parse_json(config: Any, key: str) -> Any:
    """``config`` decoded when it is JSON text (starts with ``{`` or ``[``), else as given."""
    if isinstance(config, str) and config.lstrip()[:1] in ("{", "["):
        try:
            return json.loads(config)
        except json.JSONDecodeError as err:
            raise ConfigError(f"parameter '{key}' is not valid JSON ({err}): {config!r}") from None
    return config


def parse_catastrophe(config: Any, key: str, world: str) -> Rule:
    """The catastrophe rule in ``config`` (a rule, its JSON text or a shorthand) for ``world``.

    Args:
        config: What the parameter holds.
        key: The parameter's name, for messages (``catastrophe`` or ``catastrophe_rule``).
        world: :data:`ENV` or :data:`ROBOT`; a kind of the other world is an error saying so.
    """
    config = parse_json(config, key)
    if config == "auto":
        raise ConfigError(f"parameter '{key}': 'auto' stands alone for a gymnasium env, it is not a rule here")
    return _parse(config, f"parameter '{key}'", world)


def _parse(entry: Any, where: str, world: str) -> Rule:
    if isinstance(entry, str):
        return _shorthand(entry, where, world)
    if isinstance(entry, Mapping):
        combination = [op for op in _COMBINATIONS if op in entry]
        if combination:
            op = combination[0]
            if len(entry) != 1:
                raise ConfigError(f"{where}: {{'{op}': [...]}} takes no other key, got {sorted(entry)}")
            return _combination(op, entry[op], f"{where}.{op}", world)
        return _condition(entry, where, world)
    if isinstance(entry, Sequence):
        return _combination("any", entry, where, world)
    raise ConfigError(
        f"{where}: a rule is a kind object, a list, {{'any' | 'all': [...]}} or a shorthand; got {entry!r}"
    )


def _combination(op: str, children: Any, where: str, world: str) -> Rule:
    if isinstance(children, (str, Mapping)) or not isinstance(children, Sequence):
        raise ConfigError(f"{where} must be a list of rules, got {children!r}")
    if not children:
        raise ConfigError(f"{where}: a rule needs at least one condition, got an empty list")
    parsed = tuple(_parse(child, f"{where}[{i}]", world) for i, child in enumerate(children))
    return parsed[0] if len(parsed) == 1 else Combination(op, parsed, where)


def _shorthand(text: str, where: str, world: str) -> Condition:
    if text == "auto":
        raise ConfigError(f"{where}: 'auto' stands alone as env_node's whole 'catastrophe', it cannot be combined")
    if text.startswith(INFO_PREFIX):
        return _condition({"kind": "info", "key": text[len(INFO_PREFIX) :]}, where, world)
    kind = CATASTROPHE_KINDS.get(text)
    if kind is None:
        hint = did_you_mean(text, [*CATASTROPHE_KINDS, "auto"]) or f" (an info key? write 'info:{text}')"
        raise ConfigError(
            f"{where}: unknown catastrophe {text!r}{hint} (shorthands: 'terminated', 'lives', "
            f"'freeway_collision', 'info:<key>'; kinds: {list(CATASTROPHE_KINDS)})"
        )
    required = [name for name, default in kind.options.items() if default is REQUIRED]
    if required:
        raise ConfigError(f"{where}: kind {text!r} needs {required}: write {{'kind': {text!r}, ...}}")
    return _condition({"kind": text}, where, world)


def _condition(entry: Mapping[str, Any], where: str, world: str) -> Condition:
    return Condition(*_kind_and_options(entry, where, world, CATASTROPHE_KINDS, "catastrophe"), where)


def _kind_and_options(
    entry: Mapping[str, Any], where: str, world: str, kinds: dict[str, Kind], what: str
) -> tuple[str, dict[str, Any]]:
    name = entry.get("kind")
    if name not in kinds:
        hint = did_you_mean(name, kinds) if isinstance(name, str) else ""
        raise ConfigError(f"{where}: unknown {what} kind {name!r}{hint}; kinds: {list(kinds)}")
    kind = kinds[name]
    where = f"{where} ({name})"
    if world not in kind.worlds:
        other = next(iter(kind.worlds))
        raise ConfigError(
            f"{where}: kind {name!r} runs on {'gymnasium env steps' if other == ENV else 'robot messages'} "
            f"({_WORLD_PARAMETER[other]}), not here"
        )
    for option in entry:
        if option != "kind" and option not in kind.options:
            hint = did_you_mean(option, kind.options)
            known = sorted(kind.options) or "none"
            raise ConfigError(f"{where}: unknown option {option!r}{hint}; options: {known}")
    missing = [option for option, default in kind.options.items() if default is REQUIRED and option not in entry]
    if missing:
        raise ConfigError(f"{where}: missing option(s) {missing}")
    options = {option: entry.get(option, default) for option, default in kind.options.items()}
    for option, value in options.items():
        check = kind.checks.get(option, non_empty_text if option in ("topic", "key") else None)
        if check is not None:
            options[option] = check(value, f"{where}: '{option}'")
    if kind.extra_check is not None:
        kind.extra_check(options, where)
    return name, options


def parse_reward(config: Any, key: str = "reward_rule") -> Condition:
    """The robot reward rule in ``config`` (an object or its JSON text); kinds in :data:`REWARD_KINDS`."""
    entry = parse_json(config, key)
    if not isinstance(entry, Mapping):
        raise ConfigError(f"parameter '{key}' must be an object {{'kind': ..., 'topic': ...}}, got {entry!r}")
    return Condition(*_kind_and_options(entry, key, ROBOT, REWARD_KINDS, "reward"), key)


def conditions(rule: Rule) -> list[Condition]:
    """The rule's conditions, depth first (the order they are evaluated and described)."""
    if isinstance(rule, Condition):
        return [rule]
    return [leaf for child in rule.children for leaf in conditions(child)]


def describe(rule: Rule) -> str:
    """The rule as short text, e.g. ``terminated and reward_at_most(threshold=-100.0)``."""
    if isinstance(rule, Condition):
        if rule.kind == "info":
            return f"info:{rule.options['key']}"
        shown = {name: value for name, value in rule.options.items() if value is not None}
        return rule.kind + (f"({', '.join(f'{k}={v!r}' for k, v in shown.items())})" if shown else "")
    joined = f" {'or' if rule.op == 'any' else 'and'} ".join(
        f"({describe(child)})" if isinstance(child, Combination) else describe(child) for child in rule.children
    )
    return joined
