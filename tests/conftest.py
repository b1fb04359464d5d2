"""Test-session isolation for ROS: a private DDS domain, localhost-only discovery, no stray processes.

The environment is set at import time, before any test module imports rclpy, so this process and
every process a test starts (they inherit ``os.environ``) discover only each other.
"""

from __future__ import annotations

import fcntl
import os
import signal
import subprocess
import tempfile
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest

# Fast DDS derives its ports from the domain id; 1..100 stays well inside the valid range (0..232).
_DOMAIN_IDS = range(1, 101)
_domain_locks = []  # open lock files, held (and so the domain reserved) until this process exits


def _claim_domain_id() -> int:
    """Pick a domain id no other test session on this machine holds (start from the pid, lock a file)."""
    start = os.getpid() % len(_DOMAIN_IDS)
    for offset in range(len(_DOMAIN_IDS)):
        domain_id = _DOMAIN_IDS[(start + offset) % len(_DOMAIN_IDS)]
        lock = open(Path(tempfile.gettempdir()) / f"fear_ros-test-domain-{domain_id}.lock", "w")
        try:
            fcntl.flock(lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            lock.close()
            continue
        _domain_locks.append(lock)
        return domain_id
    return _DOMAIN_IDS[start]  # every id taken: share one rather than fail


ROS_DOMAIN_ID = _claim_domain_id()
os.environ["ROS_DOMAIN_ID"] = str(ROS_DOMAIN_ID)
os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
os.environ["ROS_STATIC_PEERS"] = ""
# Deprecated in Jazzy and, when set, overrides the discovery range above with a warning.
os.environ.pop("ROS_LOCALHOST_ONLY", None)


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
