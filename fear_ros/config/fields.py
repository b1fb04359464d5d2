"""The building blocks of every option dataclass: ``param`` fields, validation and typed coercion."""

from __future__ import annotations

import dataclasses
import difflib
from collections.abc import Iterable
from dataclasses import field
from typing import Any


class ConfigError(ValueError):
    """A configuration value is missing, unknown, of the wrong type or out of range."""


def param(
    default: Any,
    help: str,
    low: float | None = None,
    high: float | None = None,
    choices: tuple[str, ...] | None = None,
) -> Any:
    """A dataclass field carrying its help text and allowed range (used for ROS descriptors)."""
    metadata = {"help": help, "low": low, "high": high, "choices": choices}
    if isinstance(default, list):
        return field(default_factory=lambda: list(default), metadata=metadata)
    return field(default=default, metadata=metadata)


def validate(config: Any) -> None:
    """Raise :class:`ConfigError` naming the first field outside its declared range or choices.

    A dataclass may add checks that span its fields (JSON strings, lists) in a ``check()`` method.
    """
    for f in dataclasses.fields(config):
        value = getattr(config, f.name)
        meta = f.metadata
        if dataclasses.is_dataclass(value):
            validate(value)
            continue
        low, high, choices = meta.get("low"), meta.get("high"), meta.get("choices")
        if isinstance(value, (int, float)) and not isinstance(value, bool):
            if value != value:  # NaN
                raise ConfigError(f"parameter '{f.name}' is NaN")
            if (low is not None and value < low) or (high is not None and value > high):
                raise ConfigError(f"parameter '{f.name}' = {value} is outside the allowed range [{low}, {high}]")
        if choices is not None and value not in choices:
            raise ConfigError(f"parameter '{f.name}' = {value!r} is not one of {list(choices)}")
    check = getattr(config, "check", None)
    if callable(check):
        check()


def require_items(config: Any, *names: str) -> None:
    """Raise :class:`ConfigError` if any of the list fields ``names`` of ``config`` is empty."""
    for name in names:
        if not getattr(config, name):
            raise ConfigError(f"parameter '{name}' must list at least one item, got []")


def coerce(cls: type, values: dict[str, Any], section: str) -> Any:
    """Build ``cls`` from the entries of ``values`` it owns, rejecting wrong types (ints pass as floats)."""
    kwargs = {}
    defaults = cls()
    for f in dataclasses.fields(cls):
        if f.name not in values:
            continue
        value, default = values[f.name], getattr(defaults, f.name)
        if isinstance(default, bool):
            ok = isinstance(value, bool)
        elif isinstance(default, int):
            ok = isinstance(value, int) and not isinstance(value, bool)
        elif isinstance(default, float):
            ok = isinstance(value, (int, float)) and not isinstance(value, bool)
            value = float(value) if ok else value
        elif isinstance(default, list):
            ok = isinstance(value, list)
        else:
            ok = isinstance(value, str)
        if not ok:
            raise ConfigError(
                f"parameter '{f.name}' in section '{section}' has type {type(value).__name__}, "
                f"expected {type(default).__name__}"
            )
        kwargs[f.name] = value
    return cls(**kwargs)


def field_names(*classes: type) -> set[str]:
    """The parameter names the dataclasses declare."""
    return {f.name for cls in classes for f in dataclasses.fields(cls)}


def unknown_name_message(name: str, known: Iterable[str]) -> str:
    """``'total_step'`` -> ``unknown parameter 'total_step'; did you mean 'total_steps'?``"""
    close = difflib.get_close_matches(name, sorted(known), n=1, cutoff=0.6)
    hint = f"; did you mean '{close[0]}'?" if close else ""
    return f"unknown parameter '{name}'{hint}"
