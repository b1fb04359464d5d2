"""Test-session isolation for ROS: a private DDS domain, localhost-only discovery, no stray processes.

The environment is set at import time, before any test module imports rclpy, so this process and
every process a test starts (they inherit ``os.environ``) discover only each other.

No process outlives the test that started it: this session is its descendants' subreaper (Linux), so
a node orphaned by a killed launcher becomes its child, and :func:`no_leftover_processes` stops every
child a test leaves behind. One hung run's orphans would otherwise keep publishing as ``/fear_node``
into every later test of the session.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import os
import re
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from typing import Any

import pytest

from fear_ros.ros_domain import isolate_this_process

ROS_DOMAIN_ID = isolate_this_process()

_PR_SET_CHILD_SUBREAPER = 36  # linux/prctl.h
SUBREAPER = sys.platform == "linux" and (
    ctypes.CDLL(ctypes.util.find_library("c") or None).prctl(_PR_SET_CHILD_SUBREAPER, 1) == 0
)


#: Helpers multiprocessing starts once and keeps for the whole session; they ignore SIGTERM, so stopping one
#: cost the 10-s SIGKILL wait after every test whose code used a spawn context (AsyncVectorEnv, a process pool).
_SESSION_HELPERS = (b"multiprocessing.resource_tracker", b"multiprocessing.forkserver")


def _is_session_helper(pid: int) -> bool:
    try:
        command = open(f"/proc/{pid}/cmdline", "rb").read()
    except OSError:
        return False
    return any(helper in command for helper in _SESSION_HELPERS)


def _children() -> set[int]:
    """This process's running children (orphans adopted as subreaper among them; zombies and multiprocessing's
    session helpers left out)."""
    pids: set[int] = set()
    for task in os.listdir("/proc/self/task"):
        try:
            pids.update(int(pid) for pid in open(f"/proc/self/task/{task}/children").read().split())
        except OSError:
            continue
    running = set()
    for pid in pids:
        try:
            state = open(f"/proc/{pid}/stat").read().rsplit(")", 1)[1].split()[0]
        except OSError:
            continue
        if state != "Z" and not _is_session_helper(pid):  # an exited child waits for its Popen to reap it
            running.add(pid)
    return running


@pytest.fixture(autouse=True)
def no_leftover_processes() -> Iterator[None]:
    """After each test, SIGTERM then SIGKILL every child it left running (and reap it), with a warning."""
    if not SUBREAPER:
        yield
        return
    before = _children()  # a module fixture's processes are started before this and kept
    yield
    leftovers = _children() - before
    if not leftovers:
        return
    print(
        f"[conftest] stopping {len(leftovers)} process(es) the test left running: {sorted(leftovers)}", file=sys.stderr
    )
    for sig in (signal.SIGTERM, signal.SIGKILL):
        for pid in leftovers:
            try:
                os.kill(pid, sig)
            except ProcessLookupError:
                pass
        deadline = time.monotonic() + 10
        while time.monotonic() < deadline and leftovers & _children():
            time.sleep(0.05)
        if not leftovers & _children():
            break
    for pid in leftovers:  # reap what was stopped here (an adopted orphan has no Popen to do it)
        try:
            os.waitpid(pid, os.WNOHANG)
        except ChildProcessError:
            pass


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


class WatchedProcess:
    """A started process whose stdout and stderr (merged) are read line by line in the background."""

    def __init__(self, proc: subprocess.Popen) -> None:
        self.proc = proc
        self.lines: list[str] = []
        self.reader = threading.Thread(target=self._read, daemon=True)
        self.reader.start()

    def _read(self) -> None:
        for line in self.proc.stdout:
            self.lines.append(line.rstrip("\n"))

    @property
    def output(self) -> str:
        return "\n".join(self.lines)

    def wait_for(self, pattern: str, timeout_s: float = 60.0) -> re.Match:
        """The first line matching ``pattern`` (a regex), waiting for it up to ``timeout_s``."""
        regex = re.compile(pattern)
        deadline = time.monotonic() + timeout_s
        seen = 0
        while True:
            for line in self.lines[seen:]:
                match = regex.search(line)
                if match:
                    return match
                seen += 1
            ended = self.proc.poll() is not None and not self.reader.is_alive()
            if ended or time.monotonic() > deadline:
                raise AssertionError(f"no line matching {pattern!r}; output:\n{self.output}")
            time.sleep(0.05)

    def wait(self, timeout_s: float = 60.0) -> int:
        """The exit code, once the process ended and all its output was read."""
        code = self.proc.wait(timeout=timeout_s)
        self.reader.join(timeout=timeout_s)
        return code


@pytest.fixture
def watched(processes) -> Callable[..., WatchedProcess]:
    """Start a process (as ``processes`` does, stopped at teardown) and watch its output lines."""

    def start(args, **kwargs) -> WatchedProcess:
        env = kwargs.pop("env", dict(os.environ))
        env.setdefault("RCUTILS_LOGGING_BUFFERED_STREAM", "0")  # each log line as it is written
        proc = processes(args, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=env, **kwargs)
        return WatchedProcess(proc)

    return start


def _stop(proc: subprocess.Popen, own_group: bool, sig: int) -> None:
    """Signal the process's group when it leads one (children included), else the process alone."""
    try:
        if own_group:
            os.killpg(proc.pid, sig)
        else:
            proc.send_signal(sig)
    except ProcessLookupError:
        pass


@pytest.fixture
def env_node_stand_in() -> Iterator[Callable[..., tuple[Any, list[int]]]]:
    """``env_node_stand_in(agent, name="env_node")``: :func:`tests.messages.env_node_stand_in`, destroyed at
    teardown. A node left alive keeps its endpoints in this session's graph, where a later test would see one
    more env node (a restart, an unexpected publisher)."""
    from tests.messages import env_node_stand_in as build

    made = []

    def make(agent: Any, name: str = "env_node") -> tuple[Any, list[int]]:
        node, heard = build(agent, name)
        made.append(node)
        return node, heard

    yield make
    for node in made:
        node.destroy_node()
