"""Atari throughput: fear_ros's in-process IF-DQN against Stable-Baselines3's DQN on Seaquest, CPU, one run.

Both train ``config/seaquest.yaml``'s learner: the Nature CNN on 84x84x4 uint8 stacks (the same
gymnasium preprocessing chain), RMSProp 2.5e-4 (alpha 0.95, eps 0.01), batch 32, one gradient step every
``train_frequency`` = 4 env steps, Huber loss, gradient clip 10, one torch thread. IF-DQN also trains
its fear model (the same CNN, one logit) on 16 danger + 16 safe states every ``fear_train_frequency``
env steps from learning starts on, scores F(s') for every Q update's targets and keeps the agent's
replica of F in sync; SB3 has no fear model. The budget-bound settings are scaled down alike for both so
that the timed window comes right after learning starts: ``--learning-starts`` (default 1,000; also the
fear warm-up), epsilon 1 -> 0.1 over those same steps (so the timed window acts greedily 90 % of the time,
as most of a real run does), replay and danger/safe buffers large enough for the whole run, no
checkpoints. The target sync (10,000) falls outside the run for both.

Each (mode, round) is its own child process, the modes interleaved round by round (``--repeats``,
default 3) so that a load change on this shared machine hits every mode alike; medians are reported.
Per run: frames/s after learning starts (env steps after learning starts x 4 frame skip / wall seconds)
and CPU ms per env step after learning starts (the process's ``time.process_time`` over the same steps).

Modes: ``if-dqn`` (the config as shipped: F's updates on a second thread, ``fear_update_thread``),
``if-dqn-one-thread`` (the same with F's updates on the agent's thread, in one call with Q's),
``if-dqn-multi-process`` (the same run through the ROS pipeline,
``fear-ros launch`` with the default ``fear_sync`` pipelined: env_node, fear_node and agent_node each in its own
process, so F trains beside the agent instead of on its core; frames/s from agent_node's summary, F updates from
fear.pt, CPU seconds per node), ``if-dqn-fear-every-step`` (``fear_train_frequency`` 1: four
fear updates per Q update, fear_ros's default before the Atari configs said otherwise), ``dqn`` (fear_ros
with the fear model off: lambda = 0, so no F(s'), and the warm-up past the run, so no fear update; the
states are still labelled: what fear_ros costs for SB3's arithmetic), ``sb3``
(``bench/sb3_dqn.py --preprocessing atari``, run in ``--sb3-python``: default ``/tmp/benchvenv/bin/python``)
and ``sb3-two-threads`` (the same with two torch threads: SB3 on both cores, as ``if-dqn`` is).

Usage::

    python bench/atari_throughput.py                          # 3 rounds, 1,000 + 2,000 steps per run
    python bench/atari_throughput.py --steps 500 --repeats 1  # a quick look
    python bench/atari_throughput.py --modes if-dqn sb3
    python bench/atari_throughput.py --modes if-dqn if-dqn-multi-process sb3

Writes ``results.json`` and ``atari_throughput.md`` into ``--out`` (default ``bench/results/atari_throughput``).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import shlex
import statistics
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import _common  # bench/ is sys.path[0] when this file runs as a script
from throughput import CPU_FILE, CPU_KEY, SB3_SCRIPT, CpuClock, run_sampled, sb3_interpreter

_common.use_checkout()

CONFIG = _common.CONFIG_DIR / "seaquest.yaml"
FRAME_SKIP = 4
#: fear_ros modes: their ``fear_train_frequency`` (None: the config's; 0: the fear model off, see below).
FEAR_ROS_MODES: dict[str, int | None] = {
    "if-dqn": None,
    "if-dqn-one-thread": None,
    "if-dqn-multi-process": None,
    "if-dqn-fear-every-step": 1,
    "dqn": 0,
}
#: Modes with F's updates on the agent's thread (``fear_update_thread`` off; the Atari configs turn it on).
ONE_THREAD_MODES = ("if-dqn-one-thread",)
#: Modes run through the ROS pipeline (``fear-ros launch``) rather than the in-process trainer.
PIPELINE_MODES = ("if-dqn-multi-process",)
#: SB3 modes: their torch threads (None: the config's, one). Two threads let SB3's convolutions use both cores,
#: as ``fear_update_thread`` lets IF-DQN use them (for F): the fair peer of that row.
SB3_MODES: dict[str, int | None] = {"sb3": None, "sb3-two-threads": 2}
MODES = (*FEAR_ROS_MODES, *SB3_MODES)
RATE_KEY = "steps_per_second_after_learning_starts"


@dataclass
class Args:
    """Command-line settings of the Atari throughput benchmark."""

    steps: int = 2000
    learning_starts: int = 1000
    repeats: int = 3
    modes: list[str] = field(default_factory=lambda: ["if-dqn", "sb3"])
    seed: int = 0
    sb3_python: str | None = None
    out: Path = _common.RESULTS_DIR / "atari_throughput"
    timeout_s: float = 900.0


def parse_args(argv: list[str] | None = None) -> Args | argparse.Namespace:
    """Parse the command line into :class:`Args` (a plain namespace for an internal ``--worker`` call)."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--steps", type=int, default=Args.steps, help="env steps timed, after learning starts")
    parser.add_argument("--learning-starts", type=int, default=Args.learning_starts)
    parser.add_argument("--repeats", type=int, default=Args.repeats, help="interleaved rounds; medians reported")
    parser.add_argument("--modes", nargs="+", choices=MODES, default=Args().modes)
    parser.add_argument("--seed", type=int, default=Args.seed)
    parser.add_argument("--sb3-python", help="interpreter with stable-baselines3 and ale-py")
    parser.add_argument("--out", type=Path, default=Args.out)
    parser.add_argument("--timeout-s", type=float, default=Args.timeout_s, help="limit per run")
    parser.add_argument("--worker", choices=tuple(FEAR_ROS_MODES), help=argparse.SUPPRESS)
    parser.add_argument("--run-dir", type=Path, help=argparse.SUPPRESS)
    ns = parser.parse_args(argv)
    if ns.worker:
        return ns
    return Args(
        ns.steps, ns.learning_starts, max(1, ns.repeats), ns.modes, ns.seed, ns.sb3_python, ns.out, ns.timeout_s
    )


def bench_config(args: Args | argparse.Namespace, mode: str, run_dir: Path) -> Any:
    """config/seaquest.yaml with the budget-bound settings scaled to this run (the same ones SB3 gets)."""
    from fear_ros.config import load_experiment, validate

    config = load_experiment(CONFIG)
    total = args.learning_starts + args.steps
    agent = dataclasses.replace(
        config.agent,
        total_steps=total,
        learning_starts=args.learning_starts,
        replay_capacity=total,
        epsilon_decay_steps=args.learning_starts,
        checkpoint_interval=0,
        output_dir=str(run_dir),
    )
    fear_changes: dict[str, Any] = {
        "fear_warmup_steps": args.learning_starts,
        "danger_capacity": total,
        "safe_capacity": total,
    }
    frequency = FEAR_ROS_MODES.get(mode)
    if frequency == 0:
        fear_changes["fear_warmup_steps"] = total + 1
        agent = dataclasses.replace(agent, fear_factor=0.0)
    elif frequency is not None:
        fear_changes["fear_train_frequency"] = frequency
    if mode in ONE_THREAD_MODES:
        fear_changes["fear_update_thread"] = False
    config = dataclasses.replace(
        config,
        agent=agent,
        fear=dataclasses.replace(config.fear, **fear_changes),
        common=dataclasses.replace(config.common, seed=args.seed, device="cpu"),
    )
    validate(config)
    return config


def worker_main(ns: argparse.Namespace) -> int:
    """Child process: one fear_ros run; summary.json (and, in process, cpu.json) land in ``ns.run_dir``."""
    if ns.worker in PIPELINE_MODES:
        return pipeline_worker(ns)
    from fear_ros.core.trainer import Trainer

    trainer = Trainer(bench_config(ns, ns.worker, ns.run_dir), ns.run_dir, source=ns.worker)
    timer = trainer.learners.learning.timer = CpuClock(trainer.learners.learning.timer)
    trainer.run(progress=False)
    (ns.run_dir / CPU_FILE).write_text(json.dumps({CPU_KEY: timer.cpu_ms_per_step}) + "\n")
    return 0


def pipeline_worker(ns: argparse.Namespace) -> int:
    """The scaled config written as an experiment file and started as ``fear-ros launch FILE --out RUN`` does."""
    from fear_ros.config import experiment_to_dict
    from fear_ros.config.parameter_file import write_parameter_file
    from fear_ros.launcher import launch
    from fear_ros.run_plan import RunRequest

    config = bench_config(ns, ns.worker, ns.run_dir)
    config_path = write_parameter_file(experiment_to_dict(config), ns.run_dir / "bench_config.yaml")
    launch(RunRequest(str(config_path), str(ns.run_dir), overwrite=True), progress=False)
    return 0


def sb3_command(args: Args, sb3_python: str, run_dir: Path, torch_threads: int | None = None) -> list[str]:
    """bench/sb3_dqn.py with the same learner settings as the fear_ros run (no fear model)."""
    config = bench_config(args, "sb3", run_dir)
    agent, env = config.agent, config.env
    settings = {
        "steps": agent.total_steps,
        "env_id": env.env_id,
        "seed": config.common.seed,
        "preprocessing": "atari",
        "noop_max": env.noop_max,
        "repeat_action_probability": env.repeat_action_probability,
        "batch_size": agent.batch_size,
        "learning_rate": agent.learning_rate,
        "optimizer": agent.optimizer,
        "gamma": agent.gamma,
        "replay_capacity": agent.replay_capacity,
        "learning_starts": agent.learning_starts,
        "train_freq": agent.train_frequency,
        "target_update_interval": agent.target_update_interval,
        "epsilon_end": agent.epsilon_end,
        "epsilon_decay_steps": agent.epsilon_decay_steps,
        "max_grad_norm": agent.max_grad_norm,
        "torch_threads": torch_threads or config.common.torch_threads,
        "out": run_dir / "summary.json",
    }
    command = [sb3_python, str(SB3_SCRIPT)]
    for name, value in settings.items():
        command += ["--" + name.replace("_", "-"), str(value)]
    return command


def run_once(mode: str, args: Args, sb3_python: str | None, run_dir: Path) -> dict[str, Any]:
    """One run in a child process; its frames/s and CPU ms per step after learning starts."""
    run_dir.mkdir(parents=True, exist_ok=True)
    if mode in SB3_MODES:
        command = sb3_command(args, sb3_python or "", run_dir, SB3_MODES[mode])
    else:
        command = [sys.executable, str(Path(__file__).resolve()), "--worker", mode, "--run-dir", str(run_dir)]
        command += ["--steps", str(args.steps), "--learning-starts", str(args.learning_starts)]
        command += ["--seed", str(args.seed)]
    code, wall, processes = run_sampled(command, run_dir / "log.txt", 0.2, args.timeout_s)
    row: dict[str, Any] = {"mode": mode, "exit_code": code, "wall_s": wall, "processes": processes}
    summary_path = run_dir / "summary.json"
    if code != 0 or not summary_path.exists():
        row["error"] = f"exit code {code}; see {run_dir / 'log.txt'}"
        return row
    summary = json.loads(summary_path.read_text())
    if (run_dir / CPU_FILE).exists():
        summary.update(json.loads((run_dir / CPU_FILE).read_text()))
    if mode in PIPELINE_MODES:
        summary["fear_updates"] = pipeline_fear_updates(run_dir)
    rate = summary.get(RATE_KEY)
    row.update(
        frames_per_second=None if rate is None else rate * FRAME_SKIP,
        cpu_ms_per_step=summary.get(CPU_KEY),
        fear_updates=summary.get("fear_updates"),
        q_updates=summary.get("q_updates"),
        catastrophes=summary.get("catastrophes"),
    )
    return row


def pipeline_fear_updates(run_dir: Path) -> int:
    """fear_node's F updates, from the fear.pt it wrote on the way out (its summary is the agent's)."""
    from fear_ros.core.checkpoint import FEAR_CHECKPOINT, FEAR_FORMAT, load_checkpoint

    return int(load_checkpoint(run_dir / FEAR_CHECKPOINT, FEAR_FORMAT)["fear"]["updates"])


def median_of(rows: list[dict[str, Any]], key: str) -> float | None:
    values = [row[key] for row in rows if row.get(key) is not None]
    return statistics.median(values) if values else None


def report(results: dict[str, list[dict[str, Any]]]) -> str:
    """Markdown: per mode the median frames/s and CPU ms per step, each round's figures, and x SB3."""
    sb3_fps = median_of(results.get("sb3", []), "frames_per_second")
    sb3_cpu = median_of(results.get("sb3", []), "cpu_ms_per_step")
    rows = []
    for mode, runs in results.items():
        fps, cpu = median_of(runs, "frames_per_second"), median_of(runs, "cpu_ms_per_step")
        rounds = ", ".join(
            "failed" if "error" in r else f"{r['frames_per_second']:.0f} / {_fmt(r['cpu_ms_per_step'], 2)}"
            for r in runs
        )
        rows.append(
            [
                mode,
                _fmt(fps, 0),
                _fmt(fps / sb3_fps if fps and sb3_fps else None, 2),
                _fmt(cpu, 2),
                _fmt(sb3_cpu / cpu if cpu and sb3_cpu else None, 2),
                rounds,
                _count(runs[-1].get("fear_updates")),
                _count(runs[-1].get("q_updates")),
                process_cpu(runs),
            ]
        )
    header = [
        "mode",
        "frames/s after LS",
        "x SB3 (frames/s)",
        "CPU ms / env step",
        "x SB3 (CPU, higher = less CPU)",
        "rounds (frames/s / CPU ms)",
        "fear updates",
        "Q updates",
        "CPU s per process (median, whole run)",
    ]
    return _common.markdown_table(header, rows)


def process_cpu(runs: list[dict[str, Any]]) -> str:
    """Median CPU seconds of each process of a mode's runs (the pipeline's nodes; one process otherwise)."""
    per_process: dict[str, list[float]] = {}
    for run in runs:
        for process in run.get("processes", []):
            per_process.setdefault(process["process"], []).append(process["cpu_s"])
    return ", ".join(f"{name} {statistics.median(values):.1f}" for name, values in sorted(per_process.items())) or "–"


def _count(value: int | None) -> str:
    return "–" if value is None else str(value)


def _fmt(value: float | None, digits: int) -> str:
    return "n/a" if value is None else f"{value:,.{digits}f}"


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    if isinstance(args, argparse.Namespace):
        return worker_main(args)
    sb3_python = None
    if any(mode in SB3_MODES for mode in args.modes):
        sb3_python, note = sb3_interpreter(args.sb3_python)
        if sb3_python is None:
            print(f"sb3 left out: {note}", file=sys.stderr)
            args.modes = [m for m in args.modes if m not in SB3_MODES]
    results: dict[str, list[dict[str, Any]]] = {mode: [] for mode in args.modes}
    for repeat in range(args.repeats):
        for mode in args.modes:
            row = run_once(mode, args, sb3_python, args.out / f"{mode}_round{repeat}")
            results[mode].append(row)
            print(json.dumps(row), flush=True)
    table = report(results)
    verdict = target_verdict(results)
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "atari_throughput.md").write_text(table + "\n\n" + verdict + "\n")
    document = {
        "command": "python bench/atari_throughput.py " + shlex.join(sys.argv[1:] if argv is None else argv),
        "machine": _common.machine_info(),
        "settings": dataclasses.asdict(args),
        "runs": results,
        "target": verdict,
    }
    (args.out / "results.json").write_text(json.dumps(document, indent=2, default=str) + "\n")
    print(table)
    print(verdict)
    return 0


def target_verdict(results: dict[str, list[dict[str, Any]]]) -> str:
    """Issue 14's Atari line: IF-DQN frames/s >= SB3 DQN's, with the fear model on (and the same in CPU per step)."""
    if "if-dqn" not in results or "sb3" not in results:
        return "target (IF-DQN frames/s >= SB3's): not evaluated, a mode is missing"
    fps = [median_of(results[mode], "frames_per_second") for mode in ("if-dqn", "sb3")]
    cpu = [median_of(results[mode], "cpu_ms_per_step") for mode in ("sb3", "if-dqn")]
    if None in fps or None in cpu:
        return "target (IF-DQN frames/s >= SB3's): not evaluated, a run failed"
    fps_ratio, cpu_ratio = fps[0] / fps[1], cpu[0] / cpu[1]
    verdict = (
        f"target IF-DQN frames/s >= SB3's: {fps_ratio:.2f}x ({'met' if fps_ratio >= 1 else 'missed'}); "
        f"in CPU per env step {cpu_ratio:.2f}x ({'met' if cpu_ratio >= 1 else 'missed'})"
    )
    two_threads_fps = median_of(results.get("sb3-two-threads", []), "frames_per_second")
    if two_threads_fps is not None:
        ratio = fps[0] / two_threads_fps
        verdict += f"; against SB3 on two torch threads {ratio:.2f}x frames/s"
    pipeline_fps = median_of(results.get("if-dqn-multi-process", []), "frames_per_second")
    if pipeline_fps is not None:
        ratio = pipeline_fps / fps[1]
        verdict += (
            f"; multi-process (F trained in fear_node's own process) {ratio:.2f}x SB3 frames/s "
            f"({'met' if ratio >= 1 else 'missed'})"
        )
    return verdict


if __name__ == "__main__":
    sys.exit(main())
