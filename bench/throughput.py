"""Throughput benchmark: in-process trainer, composed pipeline, multi-process pipeline and SB3 DQN, one run.

All four train CartPole-v0 with the same settings (``config/cartpole.yaml``: MLP [128], batch 32, one
Q update per env step, the same learning starts); the three fear_ros modes train the fear model every
step too (IF on), SB3 has no fear model. Each mode runs in its own child process, one after another
(``--repeats`` rounds, round-robin, the median reported), so no two compete for the 2 cores and each
one's memory is its own. The pipeline modes run with agent_node's ``fear_sync`` (``--fear-sync``:
``pipelined``, the default, and/or ``exact``, whose rows are labelled ``<mode> (exact)``).

Measured per mode:
- env steps/s after learning starts (``summary.json``'s ``steps_per_second_after_learning_starts``);
- CPU ms per env step after learning starts, which a loaded shared machine inflates far less than wall
  time. In-process and SB3: the process's ``time.process_time`` over those steps. Composed and
  multi-process: every process of the run (launcher included), read from the psutil samples below between
  summary.json's ``learning_started_unix_s`` and ``last_step_unix_s``. From it, the most steps/s that CPU
  allows with every core busy (``cpu_ceilings`` in results.json: a ceiling a pipeline mode cannot pass,
  whatever its processes' waiting, beside the ratio its target asks);
- peak RSS and CPU (seconds, and % of one core over the process's life) per process, sampled with
  psutil: the trainer, the composed process, the launcher and each ``fear_ros.nodes.<node>`` child;
- danger-score latency (composed and multi-process), from a second run of the same mode in the same round
  (the throughput run has no listener: on 2 cores a fourth process that takes three topics per step cost the
  multi-process pipeline a quarter to a third of its steps/s, which the table reports as *steps/s with the probe*):
  a probe node in this process subscribes to
  ``observation`` and ``danger`` in the run's ROS domain; danger message n answers observation n
  (both paired by DDS publication sequence number). Two figures: *pipeline* = danger published −
  observation published (both stamped by their publishers: what the fear node adds), and *probe* =
  danger received by the probe − observation published (end to end, one more cross-process hop); the
  table and the targets take the records from the one of env step ``learning_starts`` on (after learning
  starts, as issue 14 states them), results.json also all records and the second half. The probe also
  hears ``episode_event`` (same sequence numbers), so the records after learning starts are split too:
  *mid-episode* (an ordinary step, the message path) and *episode edges* (a reset or an episode's last
  record, which also carry the env's reset and the labelling of a window); ``latency.csv`` has the event.

Usage::

    python bench/throughput.py                  # 5000 steps per mode
    python bench/throughput.py --steps 20000 --repeats 3
    python bench/throughput.py --fear-sync pipelined exact   # both lockstep modes, side by side
    python bench/throughput.py --quick          # smoke test (600 steps, learning starts 200)

SB3 is run in this interpreter if it imports stable_baselines3, else in ``--sb3-python`` (default
``/tmp/benchvenv/bin/python`` when it exists; install ``bench/requirements.txt`` into a venv), else
the SB3 row says why it is missing. Writes ``results.json``, ``throughput.md`` and the per-mode run
folders under ``--out`` (default ``bench/results/throughput``), copies the table and results.json to
``--figures`` unless ``--no-figures``.
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import shlex
import shutil
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import _common  # bench/ is sys.path[0] when this file runs as a script
import numpy as np

_common.use_checkout()

MODES = ("in-process", "composed", "multi-process", "sb3")
#: Modes whose danger-score latency the probe measures.
PROBED_MODES = ("composed", "multi-process")
#: agent_node's fear_sync values; a pipeline mode run with ``exact`` is labelled ``<mode> (exact)``.
FEAR_SYNCS = ("pipelined", "exact")
DEFAULT_SB3_PYTHON = "/tmp/benchvenv/bin/python"
SB3_SCRIPT = Path(__file__).resolve().parent / "sb3_dqn.py"
NODE_NAMES = ("env_node", "fear_node", "agent_node")
#: Issue 14's steps/s targets for the pipeline modes, as a fraction of the in-process trainer's.
RATIO_TARGETS = {"composed": 0.9, "multi-process": 0.8}


@dataclass
class Args:
    """Command-line settings of the throughput benchmark."""

    config: Path = _common.CONFIG_DIR / "cartpole.yaml"
    steps: int = 5000
    learning_starts: int | None = None
    modes: list[str] = field(default_factory=lambda: list(MODES))
    fear_syncs: list[str] = field(default_factory=lambda: ["pipelined"])
    repeats: int = 1
    sb3_python: str | None = None
    out: Path = _common.RESULTS_DIR / "throughput"
    figures: Path | None = _common.FIGURES_DIR
    quick: bool = False
    timeout_s: float = 900.0
    sample_interval_s: float = 0.1


def parse_args(argv: list[str] | None = None) -> Args | argparse.Namespace:
    """Parse the command line into :class:`Args` (a plain namespace for an internal ``--worker`` call)."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--config", type=Path, default=Args.config, help="experiment file (CartPole-v0 by default)")
    parser.add_argument("--steps", type=int, help="env steps per mode (default 5000; 600 with --quick)")
    parser.add_argument(
        "--learning-starts", type=int, help="override learning_starts (default: the config's; 200 with --quick)"
    )
    parser.add_argument("--modes", nargs="+", choices=MODES, default=list(MODES))
    parser.add_argument(
        "--fear-sync",
        nargs="+",
        choices=FEAR_SYNCS,
        default=["pipelined"],
        help="agent_node's fear_sync for composed and multi-process (both: each pipeline mode run with each)",
    )
    parser.add_argument("--repeats", type=int, default=1, help="rounds over the modes; the median is reported")
    parser.add_argument(
        "--sb3-python",
        help=f"interpreter with stable-baselines3 (default: this one if it has "
        f"it, else {DEFAULT_SB3_PYTHON} if present)",
    )
    parser.add_argument("--out", type=Path, default=Args.out)
    parser.add_argument("--figures", type=Path, default=_common.FIGURES_DIR)
    parser.add_argument("--no-figures", action="store_true")
    parser.add_argument("--quick", action="store_true", help="tiny run (smoke test)")
    parser.add_argument("--timeout-s", type=float, default=Args.timeout_s, help="limit per mode run")
    parser.add_argument("--worker", choices=MODES[:3], help=argparse.SUPPRESS)
    parser.add_argument("--run-dir", type=Path, help=argparse.SUPPRESS)
    parser.add_argument("--worker-fear-sync", choices=FEAR_SYNCS, default="pipelined", help=argparse.SUPPRESS)
    ns = parser.parse_args(argv)
    if ns.worker:
        return ns
    steps = ns.steps if ns.steps is not None else (600 if ns.quick else 5000)
    learning_starts = ns.learning_starts if ns.learning_starts is not None else (200 if ns.quick else None)
    return Args(
        ns.config,
        steps,
        learning_starts,
        ns.modes,
        ns.fear_sync,
        max(1, ns.repeats),
        ns.sb3_python,
        ns.out,
        None if ns.no_figures else ns.figures,
        ns.quick,
        ns.timeout_s,
    )


# --------------------------------------------------------------------------------------------- worker


def worker_main(mode: str, config_path: Path, run_dir: Path, fear_sync: str = "pipelined") -> int:
    """Run one fear_ros mode to completion in this (child) process; results land in ``run_dir``."""
    from fear_ros.config import load_experiment

    if mode == "in-process":
        from fear_ros.core.eager_torch import skip_dynamo_in_optimizer_methods
        from fear_ros.core.trainer import Trainer

        skip_dynamo_in_optimizer_methods()  # as `python -m fear_ros.train` does (start-up only: not in the rates)
        trainer = Trainer(load_experiment(config_path), run_dir, source="in-process")
        timer = trainer.learners.learning.timer = CpuClock(trainer.learners.learning.timer)
        trainer.run(progress=False)
        (run_dir / CPU_FILE).write_text(json.dumps({CPU_KEY: timer.cpu_ms_per_step}) + "\n")
    else:
        from fear_ros.launcher import launch
        from fear_ros.run_plan import RunRequest

        request = RunRequest(
            str(config_path),
            str(run_dir),
            composed=mode == "composed",
            parameters={"agent_node": {"fear_sync": fear_sync}},
        )
        launch(request, progress=False)
    return 0


#: The in-process worker's CPU figure, beside summary.json (SB3 writes it into its summary).
CPU_FILE = "cpu.json"
CPU_KEY = "cpu_ms_per_step_after_learning_starts"


class CpuClock:
    """Wraps the trainer's ``StepTimer``: the same wall-clock rates, plus CPU ms per step after learning starts."""

    def __init__(self, timer: Any) -> None:
        self.timer = timer
        self.learning_cpu: float | None = None
        self.cpu_ms_per_step: float | None = None

    def tick(self, step: int) -> None:
        if self.learning_cpu is None and step >= self.timer.learning_starts:
            self.learning_cpu = time.process_time()
        self.timer.tick(step)

    def rates(self, step: int) -> dict[str, float | None]:
        """The timer's rates; called once, right after the last step (before the result files and the plot)."""
        learning_step = self.timer.learning_step
        if self.learning_cpu is not None and learning_step is not None and step > learning_step:
            self.cpu_ms_per_step = 1000 * (time.process_time() - self.learning_cpu) / (step - learning_step)
        return self.timer.rates(step)


# ------------------------------------------------------------------------------------ process sampling


class ProcessSampler(threading.Thread):
    """Samples RSS and CPU time of a process and all its descendants until stopped."""

    def __init__(self, pid: int, interval_s: float) -> None:
        super().__init__(daemon=True)
        import psutil

        self.psutil = psutil
        self.root = psutil.Process(pid)
        self.interval_s = interval_s
        self.stats: dict[int, dict[str, Any]] = {}
        self._stop_event = threading.Event()

    def _sample(self) -> None:
        try:
            processes = [self.root, *self.root.children(recursive=True)]
        except self.psutil.NoSuchProcess:
            return
        now = time.time()
        for process in processes:
            try:
                with process.oneshot():
                    rss = process.memory_info().rss
                    cpu = process.cpu_times()
                    entry = self.stats.get(process.pid)
                    if entry is None:
                        created = process.create_time()
                        # Complete from the start: a process that exits between two calls below keeps a whole entry.
                        entry = self.stats[process.pid] = {
                            "created": created,
                            "peak_rss": 0,
                            "cpu_s": 0.0,
                            "last_seen": created,
                            "name": "?",
                            "cpu_series": [(created, 0.0)],
                        }
                    # Named on every sample: a child caught between fork and exec still shows its
                    # parent's command line (a fear_node once stayed labelled "launcher"). An exiting one has none.
                    cmdline = process.cmdline()
                    if cmdline:
                        entry["name"] = _process_name(cmdline)
                    entry["peak_rss"] = max(entry["peak_rss"], rss)
                    entry["cpu_s"] = cpu.user + cpu.system
                    entry["last_seen"] = now
                    entry["cpu_series"].append((now, entry["cpu_s"]))
            except (self.psutil.NoSuchProcess, self.psutil.AccessDenied, self.psutil.ZombieProcess):
                continue

    def run(self) -> None:
        while not self._stop_event.is_set():
            self._sample()
            self._stop_event.wait(self.interval_s)

    def stop(self, window: tuple[float, float] | None = None) -> list[dict[str, Any]]:
        """Stop sampling; one entry per process seen: name, peak RSS (MiB), CPU s and % of one core, and
        with ``window`` (two Unix times) the CPU s it used between them (:func:`cpu_seconds_between`)."""
        self._stop_event.set()
        self.join(timeout=5)
        report = []
        for entry in self.stats.values():
            alive = max(entry["last_seen"] - entry["created"], 1e-9)
            report.append(
                {
                    "process": entry["name"],
                    "peak_rss_mib": entry["peak_rss"] / 2**20,
                    "cpu_s": entry["cpu_s"],
                    "cpu_percent": 100 * entry["cpu_s"] / alive,
                    "alive_s": alive,
                }
            )
            if window is not None:
                report[-1]["cpu_s_in_window"] = cpu_seconds_between(entry["cpu_series"], *window)
        return sorted(report, key=lambda r: r["process"])


def cpu_seconds_between(series: list[tuple[float, float]], start: float, end: float) -> float:
    """CPU seconds a process used from ``start`` to ``end`` (Unix times), from its samples of (time,
    cumulative CPU s), starting with (its creation, 0): linear between samples, its last value after the last."""
    times, cpu = zip(*series, strict=True)
    return float(np.interp(end, times, cpu) - np.interp(start, times, cpu))


def run_sampled(
    command: list[str],
    log_path: Path,
    interval_s: float,
    timeout_s: float,
    window: Callable[[], tuple[float, float] | None] | None = None,
) -> tuple[int, float, list[dict[str, Any]]]:
    """Run ``command`` (output to ``log_path``) while :class:`ProcessSampler` samples it and its children;
    terminated after ``timeout_s``. Returns the exit code, the wall seconds and the per-process report;
    ``window``, called once the command has ended, gives the times between which each process's CPU is summed."""
    with log_path.open("w") as log:
        start = time.perf_counter()
        process = subprocess.Popen(command, stdout=log, stderr=subprocess.STDOUT, env=os.environ.copy())
        sampler = ProcessSampler(process.pid, interval_s)
        sampler.start()
        try:
            code = process.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            process.terminate()
            code = process.wait(timeout=30)
        wall = time.perf_counter() - start
    return code, wall, sampler.stop(window() if window is not None else None)


def _process_name(cmdline: list[str]) -> str:
    """A readable role for a benchmark child process from its command line."""
    text = " ".join(cmdline)
    for node in NODE_NAMES:
        if f"fear_ros.nodes.{node}" in text:
            return node
    if "--worker" in cmdline:
        mode = cmdline[cmdline.index("--worker") + 1]
        roles = {"in-process": "trainer", "composed": "composed (3 nodes)", "multi-process": "launcher"}
        return roles.get(mode, "launcher" if "multi-process" in mode else "trainer")
    if "sb3_dqn.py" in text:
        return "sb3"
    return Path(cmdline[0]).name if cmdline else "?"


# ----------------------------------------------------------------------------------------- latency


class LatencyProbe:
    """An rclpy node in its own thread, pairing ``danger`` n with ``observation`` n by sequence number."""

    def __init__(self, observation_type: type) -> None:
        import rclpy
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
        from rclpy.serialization import deserialize_message
        from std_msgs.msg import Float32, UInt8

        from fear_ros import topics

        self.rclpy = rclpy
        self.context = rclpy.Context()
        rclpy.init(context=self.context, args=["fear_ros_bench_probe"])
        self.node = rclpy.create_node("fear_ros_bench_probe", context=self.context)
        # Reliable + volatile + deep: matches the pipeline's publishers and never drops a sample.
        qos = QoSProfile(
            history=HistoryPolicy.KEEP_LAST,
            depth=10_000,
            reliability=ReliabilityPolicy.RELIABLE,
            durability=DurabilityPolicy.VOLATILE,
        )
        self.observations: dict[int, int] = {}
        self.dangers: dict[int, tuple[int, int]] = {}
        self.events: dict[int, int] = {}
        self.node.create_subscription(observation_type, topics.OBSERVATION, self._on_observation, qos, raw=True)
        self.node.create_subscription(Float32, topics.DANGER, self._on_danger, qos, raw=True)

        def on_event(msg: bytes, info: dict) -> None:
            self.events[info["publication_sequence_number"]] = deserialize_message(msg, UInt8).data

        self.node.create_subscription(UInt8, topics.EPISODE_EVENT, on_event, qos, raw=True)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self._stop = threading.Event()
        self.thread = threading.Thread(target=self._spin, daemon=True)
        self.thread.start()

    def _on_observation(self, msg: bytes, info: dict) -> None:
        self.observations[info["publication_sequence_number"]] = info["source_timestamp"]

    def _on_danger(self, msg: bytes, info: dict) -> None:
        self.dangers[info["publication_sequence_number"]] = (info["source_timestamp"], info["received_timestamp"])

    def _spin(self) -> None:
        while not self._stop.is_set() and self.context.ok():
            self.executor.spin_once(timeout_sec=0.05)

    def reset(self) -> None:
        """Forget what was seen (between runs)."""
        self.observations.clear()
        self.dangers.clear()
        self.events.clear()

    def result(self, csv_path: Path | None = None, first_learning_record: int | None = None) -> dict[str, Any]:
        """Latency percentiles in ms over the paired records: all, the second half (steady state) and, given
        ``first_learning_record``, the records from there on (after learning starts: the issue's figure), those
        also split into mid-episode records and episode edges: a reset (published right after the previous
        episode's last record) or an episode's last record (a catastrophe's labels a danger window).

        With ``csv_path``, every pair is also written there (sequence number, pipeline ms, probe ms, event;
        -1 where the probe missed the record's episode_event).
        """
        from fear_ros.records import StepEvent

        pairs = sorted(n for n in self.dangers if n in self.observations)
        out: dict[str, Any] = {
            "observations": len(self.observations),
            "dangers": len(self.dangers),
            "paired": len(pairs),
        }
        if not pairs:
            return out
        pipeline = np.array([self.dangers[n][0] - self.observations[n] for n in pairs]) / 1e6
        probe = np.array([self.dangers[n][1] - self.observations[n] for n in pairs]) / 1e6
        events = np.array([self.events.get(n, -1) for n in pairs])
        if csv_path is not None:
            table = np.column_stack([pairs, pipeline, probe, events])
            np.savetxt(
                csv_path,
                table,
                fmt=["%d", "%.4f", "%.4f", "%d"],
                delimiter=",",
                header="record,pipeline_ms,probe_ms,event",
                comments="",
            )
        half = len(pairs) // 2
        learning = np.asarray(pairs) >= (first_learning_record or 0)
        edge = np.isin(events, [StepEvent.RESET, StepEvent.TERMINATED, StepEvent.TRUNCATED])
        for name, values in (("pipeline", pipeline), ("probe", probe)):
            parts = [("all", values), ("second_half", values[half:])]
            if first_learning_record is not None and learning.any():
                parts.append(("after_learning_starts", values[learning]))
                parts.append(("mid_episode", values[learning & (events == StepEvent.STEP)]))
                parts.append(("episode_edges", values[learning & edge]))
            for part, chunk in parts:
                if not chunk.size:
                    continue
                out[f"{name}_{part}"] = {
                    "p50_ms": float(np.percentile(chunk, 50)),
                    "p99_ms": float(np.percentile(chunk, 99)),
                    "max_ms": float(chunk.max()),
                    "n": int(chunk.size),
                }
        return out

    def close(self) -> None:
        self._stop.set()
        self.thread.join(timeout=5)
        self.executor.shutdown(timeout_sec=1.0)
        self.node.destroy_node()
        self.rclpy.try_shutdown(context=self.context)


# ------------------------------------------------------------------------------------------ running


def sb3_interpreter(requested: str | None) -> tuple[str | None, str]:
    """The Python that can run SB3, and how it was chosen (or why none can)."""
    candidates = [requested] if requested else [sys.executable, DEFAULT_SB3_PYTHON]
    for python in candidates:
        if not python or not Path(python).exists():
            continue
        check = subprocess.run(
            [python, "-c", "import stable_baselines3"], capture_output=True, timeout=120, check=False
        )
        if check.returncode == 0:
            return python, "this interpreter" if python == sys.executable else python
    return None, f"stable_baselines3 not importable in {candidates}; see bench/requirements.txt"


def run_mode(
    mode: str,
    fear_sync: str,
    args: Args,
    config_path: Path,
    config: Any,
    run_dir: Path,
    sb3_python: str | None,
    probe: LatencyProbe | None,
) -> dict[str, Any]:
    """Run one mode in a child process while sampling it; returns its row of the results."""
    shutil.rmtree(run_dir, ignore_errors=True)
    run_dir.mkdir(parents=True)
    agent = config.agent
    if mode == "sb3":
        command = [
            sb3_python,
            str(SB3_SCRIPT),
            "--steps",
            str(agent.total_steps),
            "--seed",
            str(config.common.seed),
            "--env-id",
            config.env.env_id,
            "--hidden",
            str(config.common.hidden_sizes[0]),
            "--batch-size",
            str(agent.batch_size),
            "--learning-rate",
            str(agent.learning_rate),
            "--gamma",
            str(agent.gamma),
            "--replay-capacity",
            str(agent.replay_capacity),
            "--learning-starts",
            str(agent.learning_starts),
            "--target-update-interval",
            str(agent.target_update_interval),
            "--epsilon-end",
            str(agent.epsilon_end),
            "--epsilon-decay-steps",
            str(agent.epsilon_decay_steps),
            "--max-grad-norm",
            str(agent.max_grad_norm),
            "--torch-threads",
            str(config.common.torch_threads),
            "--out",
            str(run_dir / "summary.json"),
        ]
    else:
        command = [
            sys.executable,
            str(Path(__file__).resolve()),
            "--worker",
            mode,
            "--config",
            str(config_path),
            "--run-dir",
            str(run_dir),
            "--worker-fear-sync",
            fear_sync,
        ]
    if probe is not None:
        probe.reset()
    summary_path = run_dir / "summary.json"
    code, wall, processes = run_sampled(
        command, run_dir / "log.txt", args.sample_interval_s, args.timeout_s, lambda: learning_window(summary_path)
    )
    row: dict[str, Any] = {
        "mode": mode,
        "fear_sync": None if mode in ("in-process", "sb3") else fear_sync,
        "exit_code": code,
        "wall_s": wall,
        "processes": processes,
    }
    if code != 0 or not summary_path.exists():
        row["error"] = f"exit code {code}; see {run_dir / 'log.txt'}"
        return row
    summary = json.loads(summary_path.read_text())
    row.update(
        {
            k: summary.get(k)
            for k in (
                "steps",
                "episodes",
                "catastrophes",
                "steps_per_second",
                "steps_per_second_after_learning_starts",
                "source",
                CPU_KEY,
            )
        }
    )
    if (run_dir / CPU_FILE).exists():
        row.update(json.loads((run_dir / CPU_FILE).read_text()))
    if mode in PROBED_MODES:
        row[CPU_KEY] = pipeline_cpu_ms_per_step(processes, summary["steps"] - agent.learning_starts)
    if probe is not None:
        time.sleep(0.2)  # let the last samples in flight arrive
        first = first_learning_record(run_dir / "metrics.csv", agent.learning_starts)
        row["latency"] = probe.result(run_dir / "latency.csv", first)
    return row


def learning_window(summary_path: Path) -> tuple[float, float] | None:
    """When learning started and when the last env step was (Unix s), from a run's summary.json."""
    if not summary_path.exists():
        return None
    summary = json.loads(summary_path.read_text())
    start, end = summary.get("learning_started_unix_s"), summary.get("last_step_unix_s")
    return (start, end) if start is not None and end is not None else None


def pipeline_cpu_ms_per_step(processes: list[dict[str, Any]], steps: int) -> float | None:
    """CPU ms per env step after learning starts, summed over every process of a pipeline run (each
    process's own figure added to its entry); None without the window or the steps."""
    if steps <= 0 or not processes or any("cpu_s_in_window" not in p for p in processes):
        return None
    for process in processes:
        process[CPU_KEY] = 1000 * process["cpu_s_in_window"] / steps
    return sum(p[CPU_KEY] for p in processes)


def cpu_bound_rate(row: dict[str, Any], cores: int) -> float | None:
    """The most env steps/s a mode's CPU work per step allows on ``cores`` cores: all of them busy with it
    all the time. A ceiling, not a forecast: a chain of processes waiting on each other stays below it."""
    cpu_ms = row.get(CPU_KEY)
    return 1000 * cores / cpu_ms if cpu_ms else None


#: The steps/s of a pipeline mode's latency run, with the probe listening (the row's own rate has no listener).
PROBED_RATE_KEY = "steps_per_second_after_learning_starts_with_probe"


def probed_run(
    mode: str,
    fear_sync: str,
    args: Args,
    config_path: Path,
    config: Any,
    run_dir: Path,
    observation_type: type,
) -> dict[str, Any]:
    """The danger latency of ``mode``: the same run again (``<run_dir>-probed``) with the probe listening.

    Returns the row's ``latency`` and that run's steps/s; an ``error`` if it failed.
    """
    probe = LatencyProbe(observation_type)
    try:
        listened = run_mode(
            mode, fear_sync, args, config_path, config, run_dir.with_name(run_dir.name + "-probed"), None, probe
        )
    finally:
        probe.close()
    if "error" in listened:
        return {"error": f"latency run: {listened['error']}"}
    return {"latency": listened.get("latency", {}), PROBED_RATE_KEY: listened["steps_per_second_after_learning_starts"]}


def first_learning_record(metrics_csv: Path, learning_starts: int) -> int | None:
    """The index of the record of env step ``learning_starts``: each episode adds one reset record before
    its steps, so it is ``learning_starts`` plus the episodes begun by then (metrics.csv: one row per episode)."""
    if not metrics_csv.exists():
        return None
    with metrics_csv.open() as stream:
        ended = [int(row["step"]) for row in csv.DictReader(stream)]
    return learning_starts + 1 + sum(1 for step in ended if step < learning_starts)


def run_labels(modes: list[str], fear_syncs: list[str]) -> dict[str, tuple[str, str]]:
    """Row label -> (mode, fear_sync): each pipeline mode once per fear_sync, ``<mode> (exact)`` for exact.

    The unlabelled pipeline rows are pipelined (the default), which the targets are judged on.
    """
    runs: dict[str, tuple[str, str]] = {}
    for mode in modes:
        for fear_sync in fear_syncs if mode in PROBED_MODES else ["pipelined"]:
            runs[mode if fear_sync == "pipelined" else f"{mode} ({fear_sync})"] = (mode, fear_sync)
    return runs


def median_row(rows: list[dict[str, Any]]) -> dict[str, Any]:
    """The repeat with the median steps/s after learning starts (its own latency and memory kept)."""
    good = [r for r in rows if r.get("steps_per_second_after_learning_starts")]
    if not good:
        return rows[-1]
    good.sort(key=lambda r: r["steps_per_second_after_learning_starts"])
    chosen = dict(good[(len(good) - 1) // 2])
    chosen["steps_per_second_after_learning_starts_all"] = [
        r.get("steps_per_second_after_learning_starts") for r in rows
    ]
    return chosen


def evaluate_targets(rows: dict[str, dict[str, Any]]) -> dict[str, Any]:
    """Issue 6's throughput and latency targets (ratios from this one run), each with value and verdict."""

    def rate(mode: str) -> float | None:
        return rows.get(mode, {}).get("steps_per_second_after_learning_starts")

    def ratio(a: str, b: str) -> float | None:
        return rate(a) / rate(b) if rate(a) and rate(b) else None

    def cpu_ratio(a: str, b: str) -> float | None:
        """How many times less CPU per step ``a`` takes than ``b``."""
        cpu_a, cpu_b = (rows.get(mode, {}).get(CPU_KEY) for mode in (a, b))
        return cpu_b / cpu_a if cpu_a and cpu_b else None

    def p99(mode: str, kind: str) -> float | None:
        """After learning starts (the issue's figure); over all records where that part is missing."""
        latency = rows.get(mode, {}).get("latency", {})
        stats = latency.get(f"{kind}_after_learning_starts") or latency.get(f"{kind}_all", {})
        return stats.get("p99_ms")

    checks = {
        "in_process_over_sb3": (ratio("in-process", "sb3"), ">= 1.5", lambda v: v >= 1.5),
        "in_process_over_sb3_cpu": (cpu_ratio("in-process", "sb3"), ">= 1.5", lambda v: v >= 1.5),
        "multi_process_over_in_process": (
            ratio("multi-process", "in-process"),
            f">= {RATIO_TARGETS['multi-process']}",
            lambda v: v >= RATIO_TARGETS["multi-process"],
        ),
        "multi_process_over_in_process_stretch": (ratio("multi-process", "in-process"), ">= 1.0", lambda v: v >= 1.0),
        "composed_over_in_process": (
            ratio("composed", "in-process"),
            f">= {RATIO_TARGETS['composed']}",
            lambda v: v >= RATIO_TARGETS["composed"],
        ),
        "multi_process_danger_p99_ms_probe": (p99("multi-process", "probe"), "<= 2", lambda v: v <= 2.0),
        "composed_danger_p99_ms_pipeline": (p99("composed", "pipeline"), "<= 0.5", lambda v: v <= 0.5),
    }
    return {
        name: {"target": target, "value": value, "met": None if value is None else bool(test(value))}
        for name, (value, target, test) in checks.items()
    }


def cpu_ceilings(rows: dict[str, dict[str, Any]], cores: int) -> dict[str, Any]:
    """Per pipeline mode: the most steps/s, and the most × in-process, that its CPU per step allows on
    ``cores`` cores (:func:`cpu_bound_rate`), beside the ratio its target asks for."""
    base = rows.get("in-process", {}).get("steps_per_second_after_learning_starts")
    ceilings = {}
    for mode, target in RATIO_TARGETS.items():
        rate = cpu_bound_rate(rows.get(mode, {}), cores)
        ratio = rate / base if rate and base else None
        ceilings[mode] = {
            "cores": cores,
            "steps_per_second_at_most": rate,
            "over_in_process_at_most": ratio,
            "target_over_in_process": target,
            "target_within_reach": None if ratio is None else ratio >= target,
        }
    return ceilings


def _fmt(value: float | None, digits: int = 0) -> str:
    return "n/a" if value is None else f"{value:,.{digits}f}"


def tables(rows: dict[str, dict[str, Any]], sb3_note: str, cores: int) -> str:
    """The markdown: one row per mode, then one row per process."""
    base = rows.get("in-process", {}).get("steps_per_second_after_learning_starts")
    sb3 = rows.get("sb3", {}).get("steps_per_second_after_learning_starts")
    main_rows, process_rows = [], []
    for mode, row in rows.items():
        rate = row.get("steps_per_second_after_learning_starts")
        latency = row.get("latency", {})

        def lat(kind: str, latency: dict[str, Any] = latency) -> str:
            stats = latency.get(f"{kind}_after_learning_starts") or latency.get(f"{kind}_all")
            return "–" if not stats else f"{stats['p50_ms']:.2f} / {stats['p99_ms']:.2f}"

        if "error" in row:
            rate_text = f"failed: {row['error']}"
        else:
            rate_text = _fmt(rate)
        main_rows.append(
            [
                mode,
                rate_text,
                _fmt(rate / base if rate and base else None, 2),
                _fmt(rate / sb3 if rate and sb3 else None, 2),
                _fmt(row.get(PROBED_RATE_KEY)) if row.get("mode") in PROBED_MODES else "–",
                _fmt(row.get(CPU_KEY), 3),
                _fmt(cpu_bound_rate(row, cores)) if row.get("mode") in PROBED_MODES else "–",
                row.get("catastrophes", "n/a"),
                lat("pipeline"),
                lat("probe"),
                _fmt(row.get("wall_s"), 1),
            ]
        )
        for proc in row.get("processes", []):
            process_rows.append(
                [
                    mode,
                    proc["process"],
                    _fmt(proc["peak_rss_mib"], 0),
                    _fmt(proc["cpu_s"], 1),
                    _fmt(proc["cpu_percent"], 0),
                    _fmt(proc.get(CPU_KEY), 3),
                ]
            )
    if "sb3" not in rows:
        main_rows.append(["sb3", f"not run: {sb3_note}", "n/a", "n/a", "–", "n/a", "n/a", "n/a", "–", "–", "n/a"])
    header = [
        "mode",
        "env steps/s after learning starts",
        "× in-process",
        "× SB3",
        "env steps/s with the probe listening (latency run)",
        "CPU ms per step after learning starts (all its processes)",
        f"pipelines: at most steps/s for that CPU on {cores} cores",
        "catastrophes",
        "danger latency p50 / p99 ms after learning starts (pipeline)",
        "danger latency p50 / p99 ms after learning starts (probe)",
        "wall s",
    ]
    proc_header = [
        "mode",
        "process",
        "peak RSS MiB",
        "CPU s",
        "CPU % of one core",
        "CPU ms per step after learning starts",
    ]
    tables = [_common.markdown_table(header, main_rows), _common.markdown_table(proc_header, process_rows)]
    kind_rows = latency_by_kind_rows(rows)
    if kind_rows:
        kind_header = ["mode", "records", "n", "pipeline p50 / p99 ms", "probe p50 / p99 ms"]
        tables.append(_common.markdown_table(kind_header, kind_rows))
    return "\n\n".join(tables)


def latency_by_kind_rows(rows: dict[str, dict[str, Any]]) -> list[list[Any]]:
    """Danger latency after learning starts, mid-episode records apart from episode edges (one row each)."""
    out = []
    for mode, row in rows.items():
        latency = row.get("latency", {})
        for part, label in (("mid_episode", "mid-episode"), ("episode_edges", "episode edges")):
            pipeline, probe = latency.get(f"pipeline_{part}"), latency.get(f"probe_{part}")
            if pipeline and probe:
                out.append(
                    [
                        mode,
                        label,
                        pipeline["n"],
                        f"{pipeline['p50_ms']:.2f} / {pipeline['p99_ms']:.2f}",
                        f"{probe['p50_ms']:.2f} / {probe['p99_ms']:.2f}",
                    ]
                )
    return out


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    if isinstance(args, argparse.Namespace):
        return worker_main(args.worker, args.config, args.run_dir, args.worker_fear_sync)
    from fear_ros.envs.factory import describe_env, make_env
    from fear_ros.ros_domain import isolate_this_process
    from msg_adapters.observation import observation_message_type

    start = time.perf_counter()
    config, config_path = _common.write_timed_config(args.config, args.steps, args.learning_starts, args.out)
    if config.agent.fear_factor == 0:
        raise SystemExit("the throughput benchmark measures IF-DQN: the config's fear_factor must be > 0")
    env = make_env(config.env, seed=0)
    info = describe_env(env, config.env.env_id)
    env.close()
    observation_type = observation_message_type(info.observation_shape, info.observation_dtype)

    sb3_python, sb3_note = (None, "not requested")
    modes = list(args.modes)
    if "sb3" in modes:
        sb3_python, sb3_note = sb3_interpreter(args.sb3_python)
        if sb3_python is None:
            modes.remove("sb3")
            print(f"SB3 skipped: {sb3_note}", flush=True)
    # The probe and every worker must share one domain, and no other run may be on it: claim a private
    # one here, before both (the children inherit it; the workers' own default, 73, is only a default).
    isolate_this_process()
    runs = run_labels(modes, args.fear_syncs)
    load_before = os.getloadavg()
    all_rows: dict[str, list[dict[str, Any]]] = {label: [] for label in runs}
    for repeat in range(args.repeats):
        for label, (mode, fear_sync) in runs.items():
            folder = label.replace(" (", "-").rstrip(")")
            run_dir = args.out / (folder if args.repeats == 1 else f"{folder}-r{repeat}")
            row = run_mode(mode, fear_sync, args, config_path, config, run_dir, sb3_python, None)
            if mode in PROBED_MODES and "error" not in row:
                row.update(probed_run(mode, fear_sync, args, config_path, config, run_dir, observation_type))
            all_rows[label].append(row)
            print(
                f"{label} (round {repeat + 1}): {_fmt(row.get('steps_per_second_after_learning_starts'))} "
                f"steps/s after learning starts, {row['wall_s']:.1f} s"
                + (f"; with the probe {_fmt(row.get(PROBED_RATE_KEY))}" if mode in PROBED_MODES else "")
                + (f", {row['error']}" if "error" in row else ""),
                flush=True,
            )
    rows = {mode: median_row(r) for mode, r in all_rows.items()}
    cores = os.cpu_count() or 1
    markdown = tables(rows, sb3_note, cores)
    results = {
        "benchmark": "throughput",
        "machine": _common.machine_info(),
        "command": "python bench/throughput.py " + shlex.join(sys.argv[1:] if argv is None else argv),
        "config": str(args.config),
        "env_id": config.env.env_id,
        "steps": args.steps,
        "learning_starts": config.agent.learning_starts,
        "fear_factor": config.agent.fear_factor,
        "hidden_sizes": config.common.hidden_sizes,
        "batch_size": config.agent.batch_size,
        "fear_syncs": args.fear_syncs,
        "repeats": args.repeats,
        "sb3": {"python": sb3_python, "note": sb3_note},
        "load_average_before": load_before,
        "load_average_after": os.getloadavg(),
        "modes": rows,
        "rounds": all_rows,
        "targets": evaluate_targets(rows),
        "cpu_ceilings": cpu_ceilings(rows, cores),
        "table": markdown,
        "wall_s": time.perf_counter() - start,
    }
    (args.out / "results.json").write_text(json.dumps(results, indent=2) + "\n")
    (args.out / "throughput.md").write_text(markdown + "\n")
    copies = {"results.json": "throughput_results.json", "throughput.md": "throughput.md"}
    _common.copy_figures(args.out, copies, args.figures)
    print(markdown)
    _common.print_targets(results["targets"])
    for mode, ceiling in results["cpu_ceilings"].items():
        print(
            f"ceiling {mode}: its CPU per step allows at most {_fmt(ceiling['steps_per_second_at_most'])} steps/s "
            f"on {cores} cores, {_fmt(ceiling['over_in_process_at_most'], 2)} × in-process "
            f"(target {ceiling['target_over_in_process']} ×)"
        )
    print(f"results: {args.out / 'results.json'} ({results['wall_s']:.0f} s; median of {args.repeats} round(s))")
    return 0


if __name__ == "__main__":
    sys.exit(main())
