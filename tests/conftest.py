"""Test-session isolation for ROS: a private DDS domain, localhost-only discovery, no stray processes.

The environment is set at import time, before any test module imports rclpy, so this process and
every process a test starts (they inherit ``os.environ``) discover only each other.
"""

from __future__ import annotations

import os
import signal
import subprocess
from collections.abc import Callable, Iterator

import pytest

from fear_ros.ros_domain import isolate_this_process

ROS_DOMAIN_ID = isolate_this_process()


@pytest.fixture
def ros_env() -> dict[str, str]:
    """A copy of this session's environment (private domain, localhost discovery) for child processes."""
    return dict(os.environ)


@pytest.fixture
def processes() -> Iterator[Callable[..., subprocess.Popen]]:
    """Start processes that are stopped at teardown: SIGINT to the process group, then SIGKILL.

    Call it like ``subprocess.Popen`` (``env`` defaults to this session's environment). Each
    process gets its own session, so a node and anything it starts are stopped together.
    """
    started: list[tuple[subprocess.Popen, bool]] = []

    def start(args, **kwargs) -> subprocess.Popen:
        kwargs.setdefault("env", dict(os.environ))
        kwargs.setdefault("start_new_session", True)
        proc = subprocess.Popen(args, **kwargs)
        started.append((proc, kwargs["start_new_session"]))
        return proc

    yield start

    for proc, own_group in started:
        if proc.poll() is None:
            _stop(proc, own_group, signal.SIGINT)
    for proc, own_group in started:
        try:
            proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            _stop(proc, own_group, signal.SIGKILL)
            proc.wait(timeout=10)


def _stop(proc: subprocess.Popen, own_group: bool, sig: int) -> None:
    """Signal the process's group when it leads one (children included), else the process alone."""
    try:
        if own_group:
            os.killpg(proc.pid, sig)
        else:
            proc.send_signal(sig)
    except ProcessLookupError:
        pass
