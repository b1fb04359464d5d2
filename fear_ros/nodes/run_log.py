"""What a node tells whoever started it (``ros2 run``): what it waits for, when learning starts, a
progress line now and then, and where its results went. INFO lines on the node's own logger.

Shared by env_node, fear_node and agent_node (real-time mode included), so the lines read alike.
Progress is logged on a steady-clock timer rather than every N steps: cheap (nothing on the hot
path) and readable at any step rate, from 10 Hz robots to thousands of CartPole steps a second.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import Any

from rclpy.clock import Clock, ClockType
from rclpy.node import Node

from fear_ros.config import ConfigError

#: Environment variable: seconds of wall time between progress lines (default 10).
PROGRESS_INTERVAL_ENV = "FEAR_ROS_PROGRESS_S"
DEFAULT_PROGRESS_INTERVAL_S = 10.0


def progress_interval_s() -> float:
    """The progress interval from ``FEAR_ROS_PROGRESS_S`` (tests shorten it), else 10 s."""
    text = os.environ.get(PROGRESS_INTERVAL_ENV, "")
    if not text:
        return DEFAULT_PROGRESS_INTERVAL_S
    try:
        seconds = float(text)
    except ValueError:
        seconds = 0.0
    if not seconds > 0:
        raise ConfigError(f"{PROGRESS_INTERVAL_ENV} must be a positive number of seconds, got {text!r}")
    return seconds


def format_values(values: dict[str, Any]) -> str:
    """``{"step": "10/50", "episodes": 2}`` -> ``"step 10/50, episodes 2"`` (None shown as ``-``)."""
    return ", ".join(f"{name} {'-' if value is None else value}" for name, value in values.items())


def resolved_paths(paths: Iterable[str | Path]) -> list[str]:
    """The absolute paths of those files in ``paths`` that exist (what a run actually wrote)."""
    return [str(Path(path).resolve()) for path in paths if Path(path).is_file()]


class RunLog:
    """The human-facing log lines of one node.

    ``progress()`` returns the values of a progress line, or None while there is nothing to report
    (still waiting); a line identical to the previous one is not repeated (an idle node stays quiet).
    """

    def __init__(self, node: Node, progress: Callable[[], dict[str, Any] | None]) -> None:
        self.logger = node.get_logger()
        self.progress = progress
        self.announced: set[str] = set()
        self.last_line: str | None = None
        # Wall time, not ROS time: with use_sim_time a paused /clock must not silence the node.
        node.create_timer(progress_interval_s(), self.log_progress, clock=Clock(clock_type=ClockType.STEADY_TIME))

    def info(self, message: str) -> None:
        self.logger.info(message)

    def once(self, key: str, message: Callable[[], str], warning: bool = False) -> None:
        """Log ``message()`` (as a warning if asked) the first time ``key`` is passed (cheap on every step)."""
        if key in self.announced:
            return
        self.announced.add(key)
        # rclpy refuses one call site logging at two severities: two calls.
        if warning:
            self.logger.warning(message())
        else:
            self.logger.info(message())

    def log_progress(self) -> None:
        values = self.progress()
        if values is None:
            return
        line = format_values(values)
        if line != self.last_line:
            self.last_line = line
            self.logger.info(f"progress: {line}")

    def results(self, summary: str, paths: Iterable[str | Path]) -> None:
        """The closing line: ``summary`` and the absolute paths of the files written."""
        written = resolved_paths(paths)
        self.logger.info(f"{summary}; results: {', '.join(written) if written else 'none written'}")
