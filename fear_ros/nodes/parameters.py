"""Declare ROS parameters from the config dataclasses (one source for names, defaults, ranges, help)."""

from __future__ import annotations

import dataclasses
from typing import Any, TypeVar

from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor
from rclpy.exceptions import InvalidParameterTypeException, InvalidParameterValueException
from rclpy.node import Node

from fear_ros.config import ConfigError, validate

ConfigT = TypeVar("ConfigT")

_INT64_MAX = 2**63 - 1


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
        try:
            node.declare_parameter(field.name, default, descriptor_for(field, default))
        except InvalidParameterValueException as err:
            meta = field.metadata
            raise ConfigError(
                f"parameter '{field.name}' is outside the allowed range [{meta.get('low')}, {meta.get('high')}] ({err})"
            ) from None
        except InvalidParameterTypeException as err:
            raise ConfigError(f"parameter '{field.name}' must be of type {type(default).__name__} ({err})") from None
        value = node.get_parameter(field.name).value
        values[field.name] = list(value) if isinstance(default, list) else value
    config = cls(**values)
    validate(config)
    return config
