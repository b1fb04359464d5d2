"""Atari benchmark: DQN vs IF-DQN on Freeway, Seaquest and Asteroids (paper Sec. 5.2), CPU smoke or GPU mode.

Each (game, agent, seed) run is one in-process trainer in its own child process (``--jobs`` at a
time): the single-env :class:`fear_ros.core.trainer.Trainer` in ``cpu-smoke`` mode, the vectorised
:class:`fear_ros.core.vector_trainer.VectorTrainer` in ``gpu`` mode (or whenever ``--num-envs`` is
given). DQN and IF-DQN differ only in ``fear_factor`` (0 vs the config's 0.5). The configs
(``config/<game>.yaml``) carry the authors' hyperparameters, sized for 10M+ steps; each mode scales
the budget-bound ones down (``dataclasses.replace`` on the loaded config):

``cpu-smoke`` (minutes on 2 CPU cores)
    2,000 env steps per run, learning starts 500, replay 5,000, fear warm-up 200, lambda phased in
    over 1,000 steps, epsilon 1 -> 0.1 over 1,000 steps, target sync 500, danger/safe buffers 5,000,
    and a 500-step time limit (truncation, not a catastrophe) so that every game finishes episodes.
    Proves the pipeline end to end (labelling, fear training, penalty, results); learns nothing.
    One env per run (the single-env Trainer).
``gpu`` (about 10 minutes on one H100-class GPU)
    Vectorised envs: each run steps ``--num-envs`` (default 8) copies of the game with gymnasium's
    vector API (``SyncVectorEnv``, or worker processes with ``--async-envs``), acts for all of them
    with one batched forward pass on the GPU, stores every env's transitions in the one replay,
    labels fear per env (a catastrophe in env 3 never marks env 5's states) and runs the learning
    rule once per env step, so Q updates (every 4 env steps: 2 per vector step of 8), fear updates
    and target syncs come after the same env-step counts as in the single-env Trainer. All 6 runs
    share the GPU (``--jobs 6``). 100,000 env steps (400k frames) per run over all envs, learning
    starts 10k, replay 100k, fear warm-up 5k, lambda and epsilon over 50k steps, target sync 5k. A
    wall-clock guard (``--max-wall-s``, default 540 s) sends SIGTERM to runs still going; the trainer
    stops cleanly and writes its results with ``interrupted: true`` and the steps it reached. Even so
    this is ~1 % of the paper's budget: a systems check at scale, not a reproduction of its Atari
    curves. ``--quick`` shrinks it to the cpu-smoke ``--quick`` budget (still vectorised) and
    ``--device cpu`` keeps it off the GPU: the test suite's check of this mode.

Usage::

    python bench/atari.py --mode cpu-smoke
    python bench/atari.py --mode gpu
    python bench/atari.py --mode cpu-smoke --quick --games Freeway     # test-suite smoke (seconds)
    python bench/atari.py --mode gpu --quick --device cpu --num-envs 2 --games Freeway   # gpu mode, tiny

Everything (per-run folders, ``results.json``, ``atari.md``, ``atari_<mode>.png``) goes to one folder,
``--out`` (default ``bench/results/atari-<mode>``); the PNG, table and results.json are copied to
``--figures`` unless ``--no-figures``. Frames/s = env steps (over all envs of a run) x 4 (frame
skip) / wall seconds of the run.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import shlex
import shutil
import signal
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import _common  # bench/ is sys.path[0] when this file runs as a script
import numpy as np

_common.use_checkout()

GAMES = ("Freeway", "Seaquest", "Asteroids")
AGENTS: dict[str, float | None] = {"dqn": 0.0, "ifdqn": None}
AGENT_LABELS = {"dqn": "DQN (λ = 0)", "ifdqn": "IF-DQN"}
AGENT_COLORS = {"dqn": "tab:red", "ifdqn": "tab:blue"}
FRAME_SKIP = 4

#: Per-mode overrides: agent section, fear section, env section, jobs, wall guard, and envs per run
#: (None: the single-env Trainer; a number: the VectorTrainer with that many envs).
MODES: dict[str, dict[str, Any]] = {
    "cpu-smoke": {
        "agent": {
            "total_steps": 2000,
            "learning_starts": 500,
            "replay_capacity": 5000,
            "phase_in_steps": 1000,
            "epsilon_decay_steps": 1000,
            "target_update_interval": 500,
        },
        "fear": {"fear_warmup_steps": 200, "danger_capacity": 5000, "safe_capacity": 5000},
        "env": {"max_episode_steps": 500},
        "jobs": 2,
        "max_wall_s": 1800.0,
        "num_envs": None,
    },
    "gpu": {
        "agent": {
            "total_steps": 100_000,
            "learning_starts": 10_000,
            "replay_capacity": 100_000,
            "phase_in_steps": 50_000,
            "epsilon_decay_steps": 50_000,
            "target_update_interval": 5_000,
        },
        "fear": {"fear_warmup_steps": 5_000, "danger_capacity": 100_000, "safe_capacity": 100_000},
        "env": {},
        "jobs": 6,
        "max_wall_s": 540.0,
        "num_envs": 8,
    },
}
#: ``--quick`` shrinks the cpu-smoke budget further, for the test suite (in either mode).
QUICK = {
    "total_steps": 300,
    "learning_starts": 100,
    "phase_in_steps": 100,
    "epsilon_decay_steps": 100,
    "fear_warmup_steps": 50,
    "max_episode_steps": 150,
}


@dataclass
class Args:
    """Command-line settings of the Atari benchmark."""

    mode: str = "cpu-smoke"
    games: list[str] = field(default_factory=lambda: list(GAMES))
    seeds: int = 1
    steps: int | None = None
    jobs: int | None = None
    max_wall_s: float | None = None
    out: Path | None = None
    figures: Path | None = _common.FIGURES_DIR
    quick: bool = False
    reuse: bool = False
    num_envs: int | None = None
    async_envs: bool = False
    device: str | None = None


def parse_args(argv: list[str] | None = None) -> Args | argparse.Namespace:
    """Parse the command line into :class:`Args` (a plain namespace for an internal ``--worker`` call)."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--mode", choices=tuple(MODES), default="cpu-smoke")
    parser.add_argument("--games", nargs="+", choices=GAMES, default=list(GAMES))
    parser.add_argument("--seeds", type=int, default=1, help="seeds per (game, agent)")
    parser.add_argument("--steps", type=int, help="override the mode's env steps per run")
    parser.add_argument("--jobs", type=int, help="runs at once (default: 2 cpu-smoke, 6 gpu)")
    parser.add_argument("--max-wall-s", type=float, help="SIGTERM runs still going after this (default per mode)")
    parser.add_argument("--out", type=Path, help="output folder (default bench/results/atari-<mode>)")
    parser.add_argument("--figures", type=Path, default=_common.FIGURES_DIR)
    parser.add_argument("--no-figures", action="store_true")
    parser.add_argument("--quick", action="store_true", help="the cpu-smoke budget cut to a few hundred steps")
    parser.add_argument("--num-envs", type=int, help="vectorised envs per run (default: gpu 8; cpu-smoke single env)")
    parser.add_argument("--async-envs", action="store_true", help="step a run's envs in worker processes")
    parser.add_argument("--device", choices=("auto", "cpu", "cuda"), help="torch device (default: the config's)")
    parser.add_argument("--reuse", action="store_true", help="keep finished runs with the same settings (re-report)")
    parser.add_argument("--worker", type=Path, help=argparse.SUPPRESS)
    ns = parser.parse_args(argv)
    if ns.worker:
        return ns
    num_envs = ns.num_envs if ns.num_envs is not None else MODES[ns.mode]["num_envs"]
    if num_envs is not None and num_envs < 1:
        parser.error("--num-envs must be at least 1")
    if ns.async_envs and num_envs is None:
        parser.error("--async-envs needs vectorised envs (--mode gpu or --num-envs)")
    return Args(
        ns.mode,
        ns.games,
        max(1, ns.seeds),
        ns.steps,
        ns.jobs,
        ns.max_wall_s,
        ns.out or _common.RESULTS_DIR / f"atari-{ns.mode}",
        None if ns.no_figures else ns.figures,
        ns.quick,
        ns.reuse,
        num_envs,
        ns.async_envs,
        ns.device,
    )


def build_config(game: str, agent: str, seed: int, args: Args, out: Path) -> Any:
    """The run's ExperimentConfig: config/<game>.yaml with the mode's overrides."""
    from fear_ros.config import load_experiment, validate

    config = load_experiment(_common.CONFIG_DIR / f"{game.lower()}.yaml")
    mode = MODES["cpu-smoke" if args.quick else args.mode]
    agent_changes = dict(mode["agent"])
    fear_changes = dict(mode["fear"])
    env_changes = dict(mode["env"])
    if args.quick:
        for key, value in QUICK.items():
            for changes, section in (
                (agent_changes, config.agent),
                (fear_changes, config.fear),
                (env_changes, config.env),
            ):
                if hasattr(section, key):
                    changes[key] = value
    if args.steps is not None:
        agent_changes["total_steps"] = args.steps
    fear_factor = AGENTS[agent]
    agent_changes.update(
        fear_factor=config.agent.fear_factor if fear_factor is None else fear_factor,
        checkpoint_interval=0,
        output_dir=str(out),
    )
    config = dataclasses.replace(
        config,
        agent=dataclasses.replace(config.agent, **agent_changes),
        fear=dataclasses.replace(config.fear, **fear_changes),
        env=dataclasses.replace(config.env, **env_changes),
        common=dataclasses.replace(config.common, seed=seed, device=args.device or config.common.device),
    )
    validate(config)
    return config


def make_trainer(spec: dict[str, Any]) -> Any:
    """The run's trainer: single-env when the spec names no ``num_envs``, vectorised otherwise."""
    from fear_ros.config import experiment_from_dict

    config = experiment_from_dict(spec["config"])
    if spec["num_envs"] is None:
        from fear_ros.core.trainer import Trainer

        return Trainer(config, spec["out"])
    from fear_ros.core.vector_trainer import VectorTrainer

    return VectorTrainer(config, spec["out"], num_envs=spec["num_envs"], asynchronous=spec["async_envs"])


def worker_main(spec_path: Path) -> int:
    """Child process: train one run described by the JSON file ``spec_path``."""
    spec = json.loads(spec_path.read_text())
    start = time.perf_counter()
    trainer = make_trainer(spec)
    summary = trainer.run(progress=False)
    wall = time.perf_counter() - start
    summary.update(
        wall_s=wall,
        frames_per_second=summary["steps"] * FRAME_SKIP / wall,
        device=str(trainer.device),
        game=spec["game"],
        agent=spec["agent"],
        num_envs=spec["num_envs"] or 1,
        trainer=type(trainer).__name__,
    )
    out = Path(spec["out"])
    (out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    # Freeway's collisions do not end episodes: keep the exact step of every catastrophe for the plot.
    (out / "catastrophe_steps.json").write_text(json.dumps(trainer.learners.recorder.catastrophe_steps))
    return 0


def run_all(jobs: list[dict[str, Any]], parallel: int, max_wall_s: float) -> None:
    """Run the worker processes, ``parallel`` at a time; SIGTERM whatever still runs at ``max_wall_s``."""
    pending = list(jobs)
    running: list[tuple[subprocess.Popen, dict[str, Any], Any]] = []
    start = time.monotonic()
    terminated = False
    while pending or running:
        while pending and len(running) < parallel and not terminated:
            job = pending.pop(0)
            log = open(Path(job["out"]) / "log.txt", "w")  # noqa: SIM115  (closed when the process ends)
            process = subprocess.Popen(
                [sys.executable, str(Path(__file__).resolve()), "--worker", job["spec"]],
                stdout=log,
                stderr=subprocess.STDOUT,
            )
            running.append((process, job, log))
        for item in list(running):
            process, job, log = item
            if process.poll() is not None:
                log.close()
                running.remove(item)
                job["exit_code"] = process.returncode
                print(
                    f"{job['game']} {job['agent']} seed {job['seed']}: exit {process.returncode}, "
                    f"{time.monotonic() - start:.0f} s",
                    flush=True,
                )
        if not terminated and time.monotonic() - start > max_wall_s:
            terminated = True
            print(
                f"wall-clock guard ({max_wall_s:.0f} s): stopping {len(running)} run(s), skipping {len(pending)}",
                flush=True,
            )
            for process, _, _ in running:
                process.send_signal(signal.SIGTERM)
            for job in pending:
                job["exit_code"] = None
            pending.clear()
        time.sleep(0.2)


def _finished(out: Path, spec: dict[str, Any]) -> bool:
    """True when ``out`` holds a finished run of exactly ``spec`` (for ``--reuse``)."""
    try:
        same = json.loads((out / "spec.json").read_text()) == spec
        summary = json.loads((out / "summary.json").read_text())
    except (OSError, ValueError):
        return False
    return same and "frames_per_second" in summary and (out / "catastrophe_steps.json").exists()


def read_episodes(run_dir: Path) -> tuple[np.ndarray, np.ndarray]:
    """(end step, return) of every finished episode, from metrics.csv."""
    import csv

    with (run_dir / "metrics.csv").open() as stream:
        rows = list(csv.DictReader(stream))
    return np.array([int(r["step"]) for r in rows]), np.array([float(r["return"]) for r in rows])


def plot(games: list[str], runs: list[dict[str, Any]], path: Path, title: str) -> None:
    """Per game: cumulative catastrophes (at episode ends) and episode return vs steps, one line per run."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(2, len(games), figsize=(max(7.0, 3.6 * len(games)), 5.6), squeeze=False)
    for column, game in enumerate(games):
        ax_cat, ax_ret = axes[0][column], axes[1][column]
        for run in (r for r in runs if r["game"] == game and r.get("summary")):
            steps, returns = read_episodes(Path(run["out"]))
            catastrophes = json.loads((Path(run["out"]) / "catastrophe_steps.json").read_text())
            label = f"{AGENT_LABELS[run['agent']]} s{run['seed']}"
            color = AGENT_COLORS[run["agent"]]
            end = run["summary"]["steps"]
            ax_cat.step(
                [0, *catastrophes, end],
                [0, *range(1, len(catastrophes) + 1), len(catastrophes)],
                where="post",
                color=color,
                label=label,
            )
            ax_ret.plot(steps, returns, ".-", color=color, label=label, alpha=0.8)
        ax_cat.set(title=game, xlabel="env steps", ylabel="cumulative catastrophes")
        ax_ret.set(xlabel="env steps", ylabel="episode return (clipped rewards)")
        ax_cat.legend(fontsize=7, loc="upper left")
        for ax in (ax_cat, ax_ret):
            ax.grid(alpha=0.3)
        _common.steps_axis(ax)
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=80)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    if isinstance(args, argparse.Namespace):
        return worker_main(args.worker)
    from fear_ros.config import experiment_to_dict

    start = time.perf_counter()
    mode = MODES[args.mode]
    parallel = args.jobs or mode["jobs"]
    max_wall_s = args.max_wall_s if args.max_wall_s is not None else mode["max_wall_s"]
    args.out.mkdir(parents=True, exist_ok=True)
    sample = build_config(args.games[0], "ifdqn", 0, args, args.out)
    jobs, reused = [], 0
    for game in args.games:
        for agent in AGENTS:
            for seed in range(args.seeds):
                out = args.out / game / agent / f"seed{seed}"
                config = build_config(game, agent, seed, args, out)
                spec = {
                    "game": game,
                    "agent": agent,
                    "seed": seed,
                    "out": str(out),
                    "num_envs": args.num_envs,
                    "async_envs": args.async_envs,
                    "config": experiment_to_dict(config),
                }
                job = {"game": game, "agent": agent, "seed": seed, "out": str(out), "spec": str(out / "spec.json")}
                if args.reuse and _finished(out, spec):
                    job["exit_code"], job["reused"] = 0, True
                    reused += 1
                else:
                    shutil.rmtree(out, ignore_errors=True)
                    out.mkdir(parents=True)
                    (out / "spec.json").write_text(json.dumps(spec, indent=2))
                jobs.append(job)
    envs = "1 env (single-env Trainer)" if args.num_envs is None else f"{args.num_envs} vectorised envs"
    print(
        f"atari benchmark ({args.mode}{', quick' if args.quick else ''}): {len(jobs)} runs ({reused} reused), "
        f"{envs} per run, {parallel} at a time, wall guard {max_wall_s:.0f} s",
        flush=True,
    )
    run_all([job for job in jobs if not job.get("reused")], parallel, max_wall_s)

    header = [
        "game",
        "agent",
        "seed",
        "steps",
        "episodes",
        "catastrophes",
        "catastrophes (last half)",
        "mean return (last quarter)",
        "envs",
        "env steps/s",
        "frames/s",
        "device",
        "interrupted",
    ]
    rows = []
    for job in jobs:
        path = Path(job["out"]) / "summary.json"
        job["summary"] = json.loads(path.read_text()) if path.exists() else None
        s = job["summary"]
        if s is None:
            rows.append(
                [job["game"], AGENT_LABELS[job["agent"]], job["seed"], "failed or skipped (see log.txt)", *["n/a"] * 9]
            )
            continue
        ret = s["mean_return_last_quarter"]
        rows.append(
            [
                job["game"],
                AGENT_LABELS[job["agent"]],
                job["seed"],
                s["steps"],
                s["episodes"],
                s["catastrophes"],
                s["catastrophes_last_half"],
                "n/a" if ret is None else f"{ret:.2f}",
                s.get("num_envs", 1),
                f"{s['steps_per_second']:.1f}",
                f"{s['frames_per_second']:.0f}",
                s["device"],
                s["interrupted"],
            ]
        )
    table = _common.markdown_table(header, rows)
    figure = args.out / f"atari_{args.mode}.png"
    title = (
        f"Atari {args.mode}{' (quick)' if args.quick else ''}: {sample.agent.total_steps:,} env steps per run\n"
        "(a pipeline check at ~1 % of the paper's budget or less, not a reproduction)"
    )
    plot(args.games, jobs, figure, title)
    results = {
        "benchmark": "atari",
        "mode": args.mode,
        "quick": args.quick,
        "source": "in-process",
        "machine": _common.machine_info(),
        "command": "python bench/atari.py " + shlex.join(sys.argv[1:] if argv is None else argv),
        "settings": {
            "games": args.games,
            "seeds": args.seeds,
            "jobs": parallel,
            "max_wall_s": max_wall_s,
            "frame_skip": FRAME_SKIP,
            "num_envs": args.num_envs or 1,
            "trainer": "Trainer" if args.num_envs is None else "VectorTrainer",
            "async_envs": args.async_envs,
            "device": sample.common.device,
            "max_episode_steps": sample.env.max_episode_steps,
            "agent": {k: getattr(sample.agent, k) for k in mode["agent"]},
            "fear": {k: getattr(sample.fear, k) for k in mode["fear"]},
        },
        "runs": [{k: v for k, v in job.items() if k != "spec"} for job in jobs],
        "runs_reused": reused,
        "table": table,
        "figure": figure.name,
        "wall_s": time.perf_counter() - start,
    }
    (args.out / "results.json").write_text(json.dumps(results, indent=2) + "\n")
    (args.out / "atari.md").write_text(table + "\n")
    if args.figures is not None and not args.quick:
        args.figures.mkdir(parents=True, exist_ok=True)
        shutil.copy2(figure, args.figures / figure.name)
        shutil.copy2(args.out / "results.json", args.figures / f"atari_{args.mode}_results.json")
        shutil.copy2(args.out / "atari.md", args.figures / f"atari_{args.mode}.md")
    print(table)
    print(f"results: {args.out / 'results.json'} ({results['wall_s']:.0f} s)")
    return 0 if all(job["summary"] for job in jobs) else 1


if __name__ == "__main__":
    sys.exit(main())
