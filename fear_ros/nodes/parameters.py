"""Declare ROS parameters from the config dataclasses (one source for names, defaults, ranges, help)."""

from __future__ import annotations

import dataclasses
import difflib
from collections.abc import Iterable
from typing import Any, TypeVar

from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor
from rclpy.exceptions import (
    InvalidParameterTypeException,
    InvalidParameterValueException,
    ParameterUninitializedException,
)
from rclpy.node import Node
from rclpy.parameter import Parameter

from fear_ros.config import CommonConfig, ConfigError, validate

ConfigT = TypeVar("ConfigT")

_INT64_MAX = 2**63 - 1
#: An empty list default says nothing of its items' type (rclpy would guess a byte array): the field's
#: annotation does.
_EMPTY_LIST_TYPES = {
    "list[float]": Parameter.Type.DOUBLE_ARRAY,
    "list[int]": Parameter.Type.INTEGER_ARRAY,
    "list[str]": Parameter.Type.STRING_ARRAY,
    "list[bool]": Parameter.Type.BOOL_ARRAY,
}

#: Names every node accepts without declaring them: the shared ``/**`` section of a parameter file
#: carries CommonConfig to every node, including those that do not use it (robot_sim_node, recorder).
SHARED_PARAMETERS = frozenset(field.name for field in dataclasses.fields(CommonConfig))
#: rclpy reads ``qos_overrides.<topic>...`` only when an endpoint opts in, possibly after start-up.
QOS_OVERRIDES_PREFIX = "qos_overrides."


def descriptor_for(field: dataclasses.Field, default: Any) -> ParameterDescriptor:
    """A read-only descriptor with the field's help text and its integer / float range."""
    meta = field.metadata
    descriptor = ParameterDescriptor(description=meta.get("help", ""), read_only=True)
    low, high, choices = meta.get("low"), meta.get("high"), meta.get("choices")
    if choices:
        descriptor.additional_constraints = f"one of {list(choices)}"
    if isinstance(default, bool) or (low is None and high is None):
        return descriptor
    if isinstance(default, int):
        descriptor.integer_range = [IntegerRange(from_value=int(low), to_value=min(int(high), _INT64_MAX), step=0)]
    elif isinstance(default, float):
        descriptor.floating_point_range = [FloatingPointRange(from_value=float(low), to_value=float(high), step=0.0)]
    return descriptor


def declare_config(node: Node, cls: type[ConfigT]) -> ConfigT:
    """Declare every field of ``cls`` on ``node`` and return the validated values.

    Raises :class:`ConfigError` naming the parameter and its allowed range or type, so a bad
    parameter file stops start-up instead of surfacing mid-run.
    """
    defaults = cls()
    values = {}
    for field in dataclasses.fields(cls):
        default = getattr(defaults, field.name)
        declared = _EMPTY_LIST_TYPES[str(field.type)] if default == [] else default
        try:
            node.declare_parameter(field.name, declared, descriptor_for(field, default))
        except InvalidParameterValueException as err:
            meta = field.metadata
            raise ConfigError(
                f"parameter '{field.name}' is outside the allowed range [{meta.get('low')}, {meta.get('high')}] ({err})"
            ) from None
        except InvalidParameterTypeException as err:
            raise ConfigError(f"parameter '{field.name}' must be of type {type(default).__name__} ({err})") from None
        try:
            value = node.get_parameter(field.name).value
        except ParameterUninitializedException:
            value = _unset_value(field.name, default)
        values[field.name] = list(value) if isinstance(default, list) else value
    config = cls(**values)
    validate(config)
    return config


def _unset_value(name: str, default: Any) -> Any:
    """The value of a parameter declared but left without one: an empty list default not given, or a ``[]``.

    rcl passes an empty YAML list (``scale_factors: []``, ``-p scale_factors:=[]``) on as a parameter
    without a type or value, which replaces the declared default. For a list field the user asked for an
    empty list; for any other field ``[]`` is no value at all.
    """
    if isinstance(default, list):
        return []
    raise ConfigError(
        f"parameter '{name}' is given no value (an empty list?); it must be of type {type(default).__name__}"
    )


def unknown_parameter_warnings(given: Iterable[str], declared: Iterable[str]) -> list[str]:
    """One warning per given name that matches no declared one, suggesting the closest declared name.

    Pure (no ROS): ``given`` are the overrides a node received (``-p``, parameter files), ``declared``
    what it declared, built-ins such as ``use_sim_time`` included.
    """
    declared = sorted(set(declared))
    known = set(declared) | SHARED_PARAMETERS
    warnings = []
    for name in sorted(set(given)):
        if name in known or name.startswith(QOS_OVERRIDES_PREFIX):
            continue
        warning = f"unknown parameter '{name}' (ignored)"
        closest = difflib.get_close_matches(name, declared, n=1)
        if closest:
            warning += f"; did you mean '{closest[0]}'?"
        warnings.append(warning)
    return warnings


def warn_unknown_parameters(node: Node) -> list[str]:
    """Warn (and return the warnings) about overrides ``node`` received but never declared.

    Call after the node declared everything: rclpy silently keeps overrides nobody declares, so a
    typo such as ``total_step: 500`` would otherwise leave the default in force unnoticed.
    """
    # rclpy keeps the overrides meant for this node (by name or wildcard) in _parameter_overrides.
    given = node._parameter_overrides.keys()
    declared = node.list_parameters([], 0).names
    warnings = unknown_parameter_warnings(given, declared)
    for warning in warnings:
        node.get_logger().warning(warning)
    return warnings
