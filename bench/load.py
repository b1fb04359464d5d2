"""Sustained-load benchmark: many env nodes at full speed into one fear node and one agent, for minutes.

``fear-ros launch CONFIG --robots N`` runs in a child process (env nodes in namespaces robot1..robotN,
one fear_node, one agent_node, each its own process) with a never-reached ``--steps``; after
``--duration-s`` of stepping the launcher gets SIGINT, like a Ctrl-C, and the nodes checkpoint and
write summary.json. Meanwhile this process, on the run's private ROS domain, measures:

- RSS (``VmRSS``) and CPU time of every node process, every ``--sample-interval-s``: peak, mean of
  the first and last third of the stepping time, and the slope over the last two thirds, to show
  memory stays bounded once warmed up;
- the diagnostics of every node (``/diagnostics``) and, as an independent count, every robot's
  ``episode_event`` (the highest DDS publication sequence number = records published; events that
  are not RESET = env steps);
- the accounting: env steps published = steps the agent used + records it counted as lost + at
  most one record per robot in flight at the stop (lockstep); the same for fear_node, which is not
  in lockstep: how far it trails the agent is the one queue lockstep does not bound (DDS keeps
  1000 records per topic; beyond that they would be lost, and counted), so its size in the first
  and the last third of the run shows whether it grows.

Usage::

    python bench/load.py                 # 8 robots, 600 s of CartPole-v0 (config/cartpole.yaml)
    python bench/load.py --quick         # smoke test: 2 robots, 20 s

Writes ``load.json``, ``load.md``, ``load.png`` (RSS per node and step rates vs time), the launcher's
log and the run folder under ``--out`` (default ``bench/results/load``); a full run also copies the
table, results and plot to ``--figures`` unless ``--no-figures``.
"""

from __future__ import annotations

import argparse
import json
import os
import shlex
import signal
import subprocess
import sys
import time
from collections import defaultdict
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import _common  # bench/ is sys.path[0] when this file runs as a script
import numpy as np

_common.use_checkout()

#: ``--steps`` of a load run: never reached, the wall clock ends the run.
UNREACHED_STEPS = 10**9
#: ``StepEvent.RESET`` (fear_ros.core.stepping): a record that is not an env step.
RESET_EVENT = 1
MIB = 2**20


@dataclass
class Args:
    """Command-line settings of the load benchmark."""

    config: Path = _common.CONFIG_DIR / "cartpole.yaml"
    robots: int = 8
    duration_s: float = 600.0
    sample_interval_s: float = 5.0
    out: Path = _common.RESULTS_DIR / "load"
    figures: Path | None = _common.FIGURES_DIR
    quick: bool = False
    startup_timeout_s: float = 180.0  #: from the launcher's start to the first env step
    stop_timeout_s: float = 60.0  #: from SIGINT to the launcher's exit (the nodes get 5 s, then are killed)


def parse_args(argv: list[str] | None = None) -> Args:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--config", type=Path, default=Args.config, help="experiment file (CartPole-v0 by default)")
    parser.add_argument("--robots", type=int, help="env nodes (default 8; 2 with --quick)")
    parser.add_argument("--duration-s", type=float, help="seconds of stepping (default 600; 20 with --quick)")
    parser.add_argument("--sample-interval-s", type=float, help="RSS sampling period (default 5; 1 with --quick)")
    parser.add_argument("--out", type=Path, default=Args.out)
    parser.add_argument("--figures", type=Path, default=_common.FIGURES_DIR)
    parser.add_argument("--no-figures", action="store_true", help="do not copy results to --figures")
    parser.add_argument("--quick", action="store_true", help="smoke test: 2 robots, 20 s (never copied to figures)")
    parser.add_argument("--startup-timeout-s", type=float, default=Args.startup_timeout_s)
    ns = parser.parse_args(argv)
    robots = ns.robots if ns.robots is not None else (2 if ns.quick else 8)
    if robots < 1:
        parser.error("--robots must be at least 1")
    return Args(
        config=ns.config,
        robots=robots,
        duration_s=ns.duration_s if ns.duration_s is not None else (20.0 if ns.quick else 600.0),
        sample_interval_s=ns.sample_interval_s if ns.sample_interval_s is not None else (1.0 if ns.quick else 5.0),
        out=ns.out,
        figures=None if ns.no_figures or ns.quick else ns.figures,
        quick=ns.quick,
        startup_timeout_s=ns.startup_timeout_s,
    )


# ------------------------------------------------------------------------------------ process sampling


def node_role(cmdline: list[str]) -> str | None:
    """``env_node@robot3``, ``fear_node``, ``agent_node`` … for a node process; None for anything else."""
    text = " ".join(cmdline)
    if "fear_ros.nodes." not in text:
        return None
    module = text.split("fear_ros.nodes.", 1)[1].split()[0]
    namespace = next((arg.split(":=/", 1)[1] for arg in cmdline if arg.startswith("__ns:=/")), "")
    return f"{module}@{namespace}" if namespace else module


@dataclass
class ProcessSeries:
    """RSS and CPU samples of one node role (one process, or its successors if it was restarted)."""

    pids: list[int] = field(default_factory=list)
    t_s: list[float] = field(default_factory=list)
    rss_mib: list[float] = field(default_factory=list)
    cpu_s: list[float] = field(default_factory=list)
    created: float | None = None
    hwm_mib: float = 0.0  #: the kernel's high-water mark of RSS (VmHWM), which no sampling gap can miss


def vm_hwm_mib(pid: int) -> float:
    """``VmHWM`` of a process from /proc (0 when it is gone)."""
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmHWM:"):
                return int(line.split()[1]) / 1024  # kB
    except OSError:
        pass
    return 0.0


class ProcessMonitor:
    """Samples the node processes below ``root_pid`` (its descendants, found through psutil)."""

    def __init__(self, root_pid: int, include_root: str | None = None) -> None:
        import psutil

        self.psutil = psutil
        self.root = psutil.Process(root_pid)
        self.include_root = include_root  #: a role name for the root itself (the launcher), or None
        self.series: dict[str, ProcessSeries] = defaultdict(ProcessSeries)

    def sample(self, t_s: float) -> None:
        try:
            children = self.root.children(recursive=True)
        except self.psutil.NoSuchProcess:
            return
        candidates = [(self.include_root, self.root)] if self.include_root else []
        for process in children:
            try:
                role = node_role(process.cmdline())
            except (self.psutil.NoSuchProcess, self.psutil.AccessDenied, self.psutil.ZombieProcess):
                continue
            if role is not None:
                candidates.append((role, process))
        for role, process in candidates:
            try:
                with process.oneshot():
                    rss = process.memory_info().rss
                    cpu = process.cpu_times()
                    created = process.create_time()
            except (self.psutil.NoSuchProcess, self.psutil.AccessDenied, self.psutil.ZombieProcess):
                continue
            entry = self.series[role]
            if process.pid not in entry.pids:
                entry.pids.append(process.pid)
                entry.created = entry.created or created
            entry.t_s.append(t_s)
            entry.rss_mib.append(rss / MIB)
            entry.cpu_s.append(cpu.user + cpu.system)
            entry.hwm_mib = max(entry.hwm_mib, vm_hwm_mib(process.pid))


# ------------------------------------------------------------------------------------ ROS observation


@dataclass
class DiagnosticSample:
    """One diagnostics message of fear_node or agent_node, as the observer received it."""

    t_s: float  #: receipt time on the observer's clock
    stamp_s: float  #: the publisher's header stamp (rates are taken from these: delivery may bunch)
    values: dict[str, str]


class PipelineObserver:
    """An rclpy node listening to ``/diagnostics`` and to every robot's ``episode_event``.

    Its own count of published records and env steps does not depend on any node's diagnostics;
    the diagnostics give the consumers' side (what fear_node and agent_node used, lost, dropped).
    """

    def __init__(self, sources: list[str], clock: Callable[[], float] = time.monotonic) -> None:
        import rclpy
        from diagnostic_msgs.msg import DiagnosticArray
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
        from rclpy.signals import SignalHandlerOptions
        from std_msgs.msg import UInt8

        from fear_ros import topics
        from fear_ros.qos import DIAGNOSTICS_QOS

        self.rclpy = rclpy
        self.clock = clock
        rclpy.init(args=["fear_ros_load_observer"], signal_handler_options=SignalHandlerOptions.NO)
        self.node = rclpy.create_node("fear_ros_load_observer")
        # Every node, namespaced or not, publishes on /diagnostics; hardware_id tells them apart.
        self.node.create_subscription(DiagnosticArray, topics.DIAGNOSTICS, self._on_diagnostics, DIAGNOSTICS_QOS)
        # Reliable and transient-local like the env's publishers: records published before this
        # subscription matched still arrive (from their history of 1000), so the count starts at record 1.
        qos = QoSProfile(
            history=HistoryPolicy.KEEP_LAST,
            depth=10_000,
            reliability=ReliabilityPolicy.RELIABLE,
            durability=DurabilityPolicy.TRANSIENT_LOCAL,
        )
        self.records = dict.fromkeys(sources, 0)  # highest publication sequence number = records published
        self.seen = dict.fromkeys(sources, 0)
        self.steps = dict.fromkeys(sources, 0)
        for source in sources:
            topic = topics.in_source(source, topics.EPISODE_EVENT)
            self.node.create_subscription(UInt8, topic, self._event_callback(source), qos, raw=True)
        self.latest: dict[str, dict[str, str]] = {}  # hardware id (e.g. /robot1/env_node) -> last values
        self.history: dict[str, list[DiagnosticSample]] = defaultdict(list)
        self.first_step_time: float | None = None
        # One executor for the whole run (rclpy.spin_once would add and remove the node at every call).
        self.executor = SingleThreadedExecutor()
        self.executor.add_node(self.node)

    def _event_callback(self, source: str):
        def callback(raw: bytes, info: dict) -> None:
            self.records[source] = max(self.records[source], info["publication_sequence_number"])
            self.seen[source] += 1
            if raw[4] != RESET_EVENT:  # CDR: a 4-byte encapsulation header, then the uint8
                self.steps[source] += 1
                if self.first_step_time is None:
                    self.first_step_time = self.clock()

        return callback

    def _on_diagnostics(self, msg) -> None:
        from fear_ros.nodes.diagnostics import status_values

        now = self.clock()
        stamp = msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9
        for status in msg.status:
            values = status_values(status)
            self.latest[status.hardware_id] = values
            if status.name in ("fear_ros/agent_node", "fear_ros/fear_node"):
                sample = DiagnosticSample(now, stamp, values)
                self.history[status.name.split("/")[1]].append(sample)

    def env_steps(self) -> int:
        return sum(self.steps.values())

    def spin(self, seconds: float) -> None:
        """Handle callbacks for ``seconds``."""
        deadline = time.monotonic() + seconds
        while True:
            left = deadline - time.monotonic()
            if left <= 0:
                return
            self.executor.spin_once(timeout_sec=min(left, 0.05))

    def close(self) -> None:
        self.executor.shutdown(timeout_sec=1.0)
        self.node.destroy_node()
        self.rclpy.try_shutdown()


# ----------------------------------------------------------------------------------------- analysis


def thirds(t_s: np.ndarray, start: float, end: float) -> list[np.ndarray]:
    """Masks of the first, middle and last third of [start, end]."""
    edges = np.linspace(start, end, 4)
    return [(t_s >= edges[k]) & (t_s <= edges[k + 1]) for k in range(3)]


def _mean(values: np.ndarray) -> float | None:
    return float(values.mean()) if values.size else None


def memory_report(series: ProcessSeries, start: float, end: float, alive_until: float) -> dict[str, Any]:
    """Peak RSS, first- vs last-third means and the slope after warm-up (last two thirds) of one node.

    The peak over the process's life includes its start and its way out (the agent plots its
    curves then); the peak while stepping is the one a sustained run is about.
    """
    t = np.asarray(series.t_s)
    rss = np.asarray(series.rss_mib)
    first, middle, last = thirds(t, start, end)
    tail = middle | last
    stepping = first | middle | last
    slope = float(np.polyfit(t[tail] / 60, rss[tail], 1)[0]) if tail.sum() >= 3 else None
    first_mean, last_mean = _mean(rss[first]), _mean(rss[last])
    cpu = series.cpu_s[-1] if series.cpu_s else None
    alive = max(alive_until - series.t_s[0], 1e-9) if series.t_s else None
    return {
        "pids": series.pids,
        "restarts": len(series.pids) - 1,
        "samples": int(t.size),
        "peak_rss_mib": float(rss.max()) if rss.size else None,
        "peak_rss_while_stepping_mib": float(rss[stepping].max()) if stepping.any() else None,
        "peak_rss_hwm_mib": series.hwm_mib or None,
        "rss_first_third_mib": first_mean,
        "rss_last_third_mib": last_mean,
        "rss_growth_mib": last_mean - first_mean if first_mean is not None and last_mean is not None else None,
        "rss_slope_mib_per_min_after_warmup": slope,
        "cpu_s": cpu,
        "cpu_percent_of_one_core": 100 * cpu / alive if cpu is not None and alive else None,
    }


def rate_by_third(history: list[DiagnosticSample], key: str, start: float, end: float) -> list[float | None]:
    """Steps/s of a consumer (its ``key`` counter, timed by its own stamps) in each third of [start, end]."""
    edges = np.linspace(start, end, 4)
    times = np.array([h.t_s for h in history])
    rates: list[float | None] = []
    for k in range(3):
        inside = [h for h, t in zip(history, times, strict=True) if edges[k] <= t <= edges[k + 1]]
        span = inside[-1].stamp_s - inside[0].stamp_s if len(inside) >= 2 else 0.0
        count = int(inside[-1].values[key]) - int(inside[0].values[key]) if span > 0 else 0
        rates.append(count / span if span > 0 else None)
    return rates


def rate_series(history: list[DiagnosticSample], key: str, window_s: float) -> tuple[np.ndarray, np.ndarray]:
    """(receipt time, steps/s over the preceding ``window_s`` of the publisher's stamps) for a plot."""
    times, rates = [], []
    last = history[0] if history else None
    for sample in history[1:]:
        span = sample.stamp_s - last.stamp_s
        if span >= window_s:
            times.append(sample.t_s)
            rates.append((int(sample.values[key]) - int(last.values[key])) / span)
            last = sample
    return np.array(times), np.array(rates)


def fear_behind_agent(
    agent: list[DiagnosticSample], fear: list[DiagnosticSample], start: float, end: float
) -> dict[str, Any]:
    """How many steps fear_node trails the agent (its unbounded queue, as lockstep bounds the agent's).

    At each fear_node diagnostics, the agent's step at that same stamp (interpolated between the
    agent's own, every 0.5 s) minus fear_node's steps. Both are stamped by their publishers, so the
    figure does not depend on when this observer got them. Mean of the first and last third, max.
    """
    if len(agent) < 2 or not fear:
        return {"samples": 0}
    agent_stamps = np.array([h.stamp_s for h in agent])
    agent_steps = np.array([int(h.values["step"]) for h in agent], dtype=float)
    times = np.array([h.t_s for h in fear])
    fear_stamps = np.array([h.stamp_s for h in fear])
    behind = np.interp(fear_stamps, agent_stamps, agent_steps) - np.array([int(h.values["steps"]) for h in fear])
    first, _, last = thirds(times, start, end)
    inside = (times >= start) & (times <= end)
    return {
        "samples": int(inside.sum()),
        "first_third_mean": _mean(behind[first]),
        "last_third_mean": _mean(behind[last]),
        "max": float(behind[inside].max()) if inside.any() else None,
        "last_third_max": float(behind[last].max()) if last.any() else None,
    }


def accounting(
    env_steps: int, used: int, lost: int, duplicates: int, in_flight_allowed: int, label: str, exact: bool
) -> dict[str, Any]:
    """Every env step is used or counted as lost, but for the records still in flight when the nodes stopped.

    The agent, in lockstep, has at most one record per robot in flight. fear_node is not in lockstep:
    it is stopped with whatever backlog it has then, about the largest seen in the last third.
    """
    unaccounted = env_steps - used - lost
    return {
        "consumer": label,
        "env_steps_published": env_steps,
        "steps_used": used,
        "lost_records": lost,
        "duplicates_dropped": duplicates,
        "unaccounted": unaccounted,
        "in_flight_allowed": in_flight_allowed,
        "env_count_exact": exact,
        "every_step_used_or_counted": 0 <= unaccounted <= in_flight_allowed,
    }


def pipeline_accounting(
    env_steps: int,
    agent_summary: dict[str, Any],
    fear_steps: int,
    fear_values: dict[str, str],
    robots: int,
    fear_backlog_max: int,
    exact: bool,
) -> dict[str, dict[str, Any]]:
    """:func:`accounting` for both consumers: the agent (its summary) and fear_node (its diagnostics)."""
    return {
        "agent_node": accounting(
            env_steps,
            int(agent_summary.get("steps", 0)),
            int(agent_summary.get("lost_records", 0)),
            int(agent_summary.get("duplicates", 0)),
            robots,
            "agent_node",
            exact,
        ),
        "fear_node": accounting(
            env_steps,
            fear_steps,
            int(fear_values.get("lost_records", 0)),
            int(fear_values.get("duplicates", 0)),
            robots + max(fear_backlog_max, 0),
            "fear_node",
            exact,
        ),
    }


def markdown(results: dict[str, Any]) -> str:
    def fmt(value: Any, digits: int = 1) -> str:
        return "n/a" if value is None else f"{value:.{digits}f}" if isinstance(value, float) else str(value)

    acc = results["accounting"]["agent_node"]
    fear = results["accounting"]["fear_node"]
    behind = results["fear_node_behind_agent"]
    head = [
        f"**{results['robots']} env nodes → 1 fear node + 1 agent**, {results['env_id']}, "
        f"{fmt(results['load_s'], 0)} s of stepping: **{fmt(results['steps_per_second'], 0)} steps/s** overall "
        f"(by third: {', '.join(fmt(r, 0) for r in results['steps_per_second_by_third'])}); "
        f"fear_node trails the agent by {fmt(behind.get('first_third_mean'), 0)} steps on average in the first "
        f"third, {fmt(behind.get('last_third_mean'), 0)} in the last (max {fmt(behind.get('max'), 0)}).",
        "",
        _common.markdown_table(
            ["consumer", "env steps published", "used", "lost", "duplicates", "unaccounted", "ok"],
            [
                [a["consumer"], a["env_steps_published"], a["steps_used"], a["lost_records"]]
                + [a["duplicates_dropped"], a["unaccounted"], "yes" if a["every_step_used_or_counted"] else "**no**"]
                for a in (acc, fear)
            ],
        ),
        "",
    ]
    rows = [
        [
            role,
            fmt(p["peak_rss_while_stepping_mib"], 0),
            fmt(p["peak_rss_hwm_mib"], 0),
            fmt(p["rss_first_third_mib"], 0),
            fmt(p["rss_last_third_mib"], 0),
            fmt(p["rss_slope_mib_per_min_after_warmup"], 2),
            fmt(p["cpu_percent_of_one_core"], 0),
            p["restarts"],
        ]
        for role, p in results["processes"].items()
    ]
    header = [
        "process",
        "peak RSS MiB while stepping",
        "peak RSS MiB, whole life (VmHWM)",
        "RSS 1st third",
        "RSS last third",
        "MiB/min after warm-up",
        "CPU %",
        "restarts",
    ]
    return "\n".join([*head, _common.markdown_table(header, rows)])


def plot(results: dict[str, Any], monitor: ProcessMonitor, observer: PipelineObserver, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (top, bottom) = plt.subplots(2, 1, figsize=(9, 7), sharex=True)
    colors = {"fear_node": "tab:red", "agent_node": "tab:blue", "launcher": "tab:gray"}
    for role, series in sorted(monitor.series.items()):
        env = role.startswith("env_node")
        top.plot(
            np.asarray(series.t_s) / 60,
            series.rss_mib,
            color=colors.get(role, "tab:green"),
            alpha=0.5 if env else 1.0,
            linewidth=1.0 if env else 1.6,
            label=None if env and role != min(r for r in monitor.series if r.startswith("env_node")) else role,
        )
    top.set_ylabel("RSS (MiB)")
    top.set_title(f"{results['robots']} env nodes, one fear node, one agent: RSS per node process")
    top.legend(loc="upper left", fontsize=8)
    window = max(results["sample_interval_s"], 2.0)
    for name, key, color in (("agent_node", "step", "tab:blue"), ("fear_node", "steps", "tab:red")):
        times, rates = rate_series(observer.history.get(name, []), key, window)
        if times.size:
            bottom.plot(times / 60, rates, color=color, linewidth=1.0, label=f"{name} steps/s ({window:g} s windows)")
    for edge in (results["load_start_s"], results["load_end_s"]):
        for ax in (top, bottom):
            ax.axvline(edge / 60, color="black", linestyle=":", linewidth=0.8)
    bottom.set_xlabel("time since the launcher started (min)")
    bottom.set_ylabel("steps/s")
    bottom.legend(loc="lower left", fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


# ------------------------------------------------------------------------------------------ running


def final_fear_steps(run_dir: Path) -> int | None:
    """The step count in fear_node's last checkpoint (written on its way out)."""
    from fear_ros.core.checkpoint import FEAR_CHECKPOINT, load_checkpoint

    path = run_dir / FEAR_CHECKPOINT
    return int(load_checkpoint(path)["step"]) if path.exists() else None


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    from fear_ros.ros_domain import isolate_this_process
    from fear_ros.run_plan import robot_namespaces

    domain_id = isolate_this_process()  # before the launcher starts: it and the nodes inherit the domain
    args.out.mkdir(parents=True, exist_ok=True)
    run_dir = args.out / "run"
    sources = robot_namespaces(args.robots) if args.robots > 1 else [""]
    command = [sys.executable, "-m", "fear_ros.cli", "launch", str(args.config), "--out", str(run_dir)]
    command += ["--robots", str(args.robots), "--steps", str(UNREACHED_STEPS), "--no-progress"]
    t0 = time.monotonic()

    def clock() -> float:
        return time.monotonic() - t0

    observer = PipelineObserver(sources, clock)
    stop_requested = False

    def request_stop(signum, frame) -> None:
        nonlocal stop_requested
        stop_requested = True

    previous = {sig: signal.signal(sig, request_stop) for sig in (signal.SIGINT, signal.SIGTERM)}
    log = (args.out / "launcher.log").open("w")
    # Own session: a Ctrl-C at the terminal reaches only this process, which stops the launcher in order.
    launcher = subprocess.Popen(
        command, stdout=log, stderr=subprocess.STDOUT, env=os.environ.copy(), start_new_session=True
    )
    monitor = ProcessMonitor(launcher.pid, include_root="launcher")
    print(f"launcher pid {launcher.pid}, ROS domain {domain_id}: {shlex.join(command)}", flush=True)
    run = RunTimes()
    next_sample = 0.0

    def sample_if_due() -> None:
        nonlocal next_sample
        if clock() >= next_sample:
            monitor.sample(clock())
            next_sample += args.sample_interval_s
            if run.load_start is not None and not run.stop_sent and not args.quick:
                agent, fear = observer.latest.get("/agent_node", {}), observer.latest.get("/fear_node", {})
                print(
                    f"{clock() - run.load_start:6.0f} s: env steps {observer.env_steps()}, "
                    f"agent {agent.get('step')}, fear {fear.get('steps')}",
                    flush=True,
                )

    try:
        while True:
            sample_if_due()
            if launcher.poll() is not None:
                run.error = f"the launcher exited early with {launcher.returncode}; see {args.out / 'launcher.log'}"
                break
            run.load_start = observer.first_step_time
            if run.load_start is None and clock() > args.startup_timeout_s:
                run.error = f"no env step within {args.startup_timeout_s} s of the launcher's start"
                break
            if stop_requested or (run.load_start is not None and clock() - run.load_start >= args.duration_s):
                break
            observer.spin(min(0.2, max(next_sample - clock(), 0.0)))
    finally:
        run.stop_sent = clock()
        if launcher.poll() is None:
            launcher.send_signal(signal.SIGINT)
        # Keep listening while the nodes stop: the last records and diagnostics still count.
        while launcher.poll() is None and clock() - run.stop_sent < args.stop_timeout_s:
            observer.spin(0.2)
            sample_if_due()
        if launcher.poll() is None:
            run.error = run.error or f"the launcher did not exit within {args.stop_timeout_s} s of SIGINT: killed"
            os.killpg(launcher.pid, signal.SIGKILL)
            launcher.wait()
        observer.spin(0.5)
        run.stopped = clock()
        log.close()
        for sig, handler in previous.items():
            signal.signal(sig, handler)
    results = analyse(args, command, observer, monitor, run_dir, run, launcher.returncode)
    observer.close()
    (args.out / "load.json").write_text(json.dumps(results, indent=2) + "\n")
    (args.out / "load.md").write_text(results["table"] + "\n")
    if run.load_start is not None:
        plot(results, monitor, observer, args.out / "load.png")
    if args.figures is not None and run.error is None:
        import shutil

        args.figures.mkdir(parents=True, exist_ok=True)
        shutil.copy2(args.out / "load.json", args.figures / "load_results.json")
        shutil.copy2(args.out / "load.md", args.figures / "load.md")
        shutil.copy2(args.out / "load.png", args.figures / "load.png")
    print(results["table"])
    print(f"results: {args.out / 'load.json'}" + (f"; ERROR: {run.error}" if run.error else ""))
    return 1 if run.error else 0


@dataclass
class RunTimes:
    """When the run's phases began, in seconds since the launcher started; and what went wrong, if anything."""

    load_start: float | None = None  #: the first env step
    stop_sent: float = 0.0  #: SIGINT to the launcher
    stopped: float = 0.0  #: the launcher exited
    error: str | None = None


def analyse(
    args: Args,
    command: list[str],
    observer: PipelineObserver,
    monitor: ProcessMonitor,
    run_dir: Path,
    run: RunTimes,
    launcher_exit_code: int | None,
) -> dict[str, Any]:
    """Everything load.json holds, from the samples, the diagnostics and the run's files."""
    summary_path = run_dir / "summary.json"
    summary = json.loads(summary_path.read_text()) if summary_path.exists() else {}
    start = run.load_start if run.load_start is not None else run.stop_sent
    end = run.stop_sent
    load_s = end - start
    fear_values = observer.latest.get("/fear_node", {})
    fear_steps = final_fear_steps(run_dir)
    exact = all(observer.seen[s] == observer.records[s] for s in observer.records)
    env_steps = observer.env_steps()
    processes = {
        role: memory_report(series, start, end, run.stopped) for role, series in sorted(monitor.series.items())
    }
    agent_history = observer.history.get("agent_node", [])
    fear_history = observer.history.get("fear_node", [])
    fear_backlog = fear_behind_agent(agent_history, fear_history, start, end)
    results: dict[str, Any] = {
        "benchmark": "load",
        "machine": _common.machine_info(),
        "command": "python bench/load.py " + shlex.join(sys.argv[1:]),
        "launcher_command": shlex.join(command),
        "config": str(args.config),
        "env_id": summary.get("env_id") or _env_id(args.config),
        "robots": args.robots,
        "quick": args.quick,
        "duration_s_requested": args.duration_s,
        "sample_interval_s": args.sample_interval_s,
        "startup_s": start,
        "load_start_s": start,
        "load_end_s": end,
        "load_s": load_s,
        "stop_s": run.stopped - run.stop_sent,
        "launcher_exit_code": launcher_exit_code,
        "launcher_error": launcher_error(args.out / "launcher.log"),
        "error": run.error,
        "steps_per_second": summary.get("steps", 0) / load_s if load_s > 0 else None,
        "steps_per_second_by_third": rate_by_third(agent_history, "step", start, end),
        "fear_steps_per_second_by_third": rate_by_third(fear_history, "steps", start, end),
        "env": {
            source or "/": {
                "records_published": observer.records[source],
                "records_seen": observer.seen[source],
                "steps": observer.steps[source],
                "last_diagnostics": observer.latest.get(f"/{source}/env_node" if source else "/env_node", {}),
            }
            for source in observer.records
        },
        "accounting": pipeline_accounting(
            env_steps,
            summary,
            fear_steps if fear_steps is not None else int(fear_values.get("steps", 0)),
            fear_values,
            args.robots,
            int(fear_backlog.get("last_third_max") or 0),
            exact,
        ),
        "fear_node_behind_agent": fear_backlog,
        "agent_summary": summary,
        "fear_last_diagnostics": fear_values,
        "processes": processes,
        "series": {
            role: {"t_s": [round(t, 2) for t in s.t_s], "rss_mib": [round(r, 2) for r in s.rss_mib]}
            for role, s in sorted(monitor.series.items())
        },
    }
    results["table"] = markdown(results)
    return results


def launcher_error(log: Path) -> str | None:
    """The launcher's ``error: …`` line (e.g. nodes it had to kill after the stop grace), if it printed one."""
    lines = [line for line in log.read_text(errors="replace").splitlines() if line.startswith("error:")]
    return lines[-1] if lines else None


def _env_id(config: Path) -> str:
    from fear_ros.config import load_experiment

    return load_experiment(config).env.env_id


if __name__ == "__main__":
    sys.exit(main())
