"""Learning benchmark: DQN (fear factor 0) vs IF-DQN on Adventure Seeker and CartPole-v0 (the paper's Fig. 3).

Every (environment, agent, seed) run is one in-process :class:`fear_ros.core.trainer.Trainer` run in
its own worker process (``--jobs`` at a time). DQN and IF-DQN share every setting and every seed;
the only difference is ``fear_factor`` (0 for DQN, the config's lambda for IF-DQN). ``--source
composed`` / ``multi-process`` runs the same experiment through the ROS pipeline instead (what
``fear-ros launch`` starts), with agent_node's ``--fear-sync`` (pipelined or exact).

Usage::

    python bench/learning.py                       # default budgets (about an hour on 2 cores)
    python bench/learning.py --steps adventure_seeker=20000 cartpole=30000 --seeds 5 --jobs 2
    python bench/learning.py --quick               # smoke test: 2 seeds, 1500 steps
    python bench/learning.py --source composed --fear-sync pipelined --agents ifdqn --steps 20000 --seeds 3

Writes, under ``--out`` (default ``bench/results/learning``): each run's files in
``<env>/<agent>/seed<k>/`` (metrics.csv, summary.json, curves.png, checkpoints), ``results.json``,
``learning.md`` (one table per environment) and ``learning_<env>.png``; the PNGs, the tables and
results.json are also copied to ``--figures`` (default ``bench/figures``) unless ``--no-figures``.
"""

from __future__ import annotations

import argparse
import concurrent.futures
import csv
import dataclasses
import json
import multiprocessing
import shlex
import shutil
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import _common  # bench/ is sys.path[0] when this file runs as a script
import numpy as np

_common.use_checkout()

#: Agents compared: name -> fear factor (None = the config's lambda).
AGENTS: dict[str, float | None] = {"dqn": 0.0, "ifdqn": None, "ifdqn_shielded": None}
AGENT_LABELS = {"dqn": "DQN (λ = 0)", "ifdqn": "IF-DQN", "ifdqn_shielded": "IF-DQN behind the shield"}
AGENT_COLORS = {"dqn": "tab:red", "ifdqn": "tab:blue", "ifdqn_shielded": "tab:green"}
#: Agents behind the discrete run-time shield: ``config/<env>_shield.yaml`` (shield_node on the action
#: topic, fear_node also learning F(s, u)), through the ROS pipeline only (the shield is a node).
SHIELDED_AGENTS = ("ifdqn_shielded",)
#: Default step budgets per environment: the whole default run (2 envs x 2 agents x 5 seeds) is
#: about 3M env steps, ~40 min at ~1,300 steps/s on 2 cores (see BENCHMARKS.md).
DEFAULT_STEPS = {"adventure_seeker": 100_000, "cartpole": 200_000}
QUICK_STEPS = 1500
QUICK_SEEDS = 2
#: Points of the common step grid the curves are interpolated onto.
GRID_POINTS = 200
#: Episodes in the trailing mean of the return curve.
RETURN_WINDOW = 10


@dataclass
class Args:
    """Command-line settings of the learning benchmark."""

    envs: list[str] = field(default_factory=lambda: list(DEFAULT_STEPS))
    seeds: int = 5
    steps: dict[str, int] = field(default_factory=dict)
    jobs: int = 2
    out: Path = _common.RESULTS_DIR / "learning"
    figures: Path | None = _common.FIGURES_DIR
    quick: bool = False
    reuse: bool = False
    #: "in-process" (the trainer), or the pipeline: "composed", "multi-process".
    source: str = "in-process"
    #: agent_node's fear_sync in the pipeline.
    fear_sync: str = "pipelined"
    agents: list[str] = field(default_factory=lambda: ["dqn", "ifdqn"])


SOURCES = ("in-process", "composed", "multi-process")


def parse_args(argv: list[str] | None = None) -> Args:
    """Parse the command line into :class:`Args`."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--envs", nargs="+", default=list(DEFAULT_STEPS), help="config names under config/")
    parser.add_argument("--seeds", type=int, help="seeds per agent (default 5; 2 with --quick)")
    parser.add_argument(
        "--steps",
        nargs="+",
        default=[],
        metavar="[ENV=]N",
        help="step budget: N for every env, or ENV=N per env (default: "
        + ", ".join(f"{k}={v}" for k, v in DEFAULT_STEPS.items())
        + f"; {QUICK_STEPS} with --quick)",
    )
    parser.add_argument("--jobs", type=int, default=2, help="runs in parallel (processes)")
    parser.add_argument("--out", type=Path, default=Args.out, help="output folder")
    parser.add_argument("--figures", type=Path, default=_common.FIGURES_DIR, help="where PNGs and tables are copied")
    parser.add_argument("--no-figures", action="store_true", help="do not copy to --figures")
    parser.add_argument("--quick", action="store_true", help="tiny budget (smoke test)")
    parser.add_argument("--reuse", action="store_true", help="keep runs whose summary.json already has the budget")
    parser.add_argument("--source", choices=SOURCES, default="in-process", help="the trainer, or the ROS pipeline")
    parser.add_argument(
        "--fear-sync", choices=("pipelined", "exact"), default="pipelined", help="agent_node's, in the pipeline"
    )
    parser.add_argument(
        "--agents",
        nargs="+",
        choices=list(AGENTS),
        default=Args().agents,
        help="ifdqn_shielded: IF-DQN behind the discrete shield (config/<env>_shield.yaml; a pipeline --source)",
    )
    ns = parser.parse_args(argv)
    steps: dict[str, int] = {}
    for token in ns.steps:
        env, _, value = token.rpartition("=")
        for name in [env] if env else ns.envs:
            steps[name] = int(value)
    seeds = ns.seeds if ns.seeds is not None else (QUICK_SEEDS if ns.quick else 5)
    if seeds < 1 or ns.jobs < 1:
        parser.error("--seeds and --jobs must be at least 1")
    shielded = [name for name in ns.agents if name in SHIELDED_AGENTS]
    if shielded and ns.source == "in-process":
        parser.error(f"{', '.join(shielded)} runs through the ROS pipeline: add --source composed or multi-process")
    for env in ns.envs:
        names = [env, *([f"{env}_shield"] if shielded else [])]
        for name in names:
            if not (_common.CONFIG_DIR / f"{name}.yaml").exists():
                parser.error(f"no config/{name}.yaml")
        steps.setdefault(env, QUICK_STEPS if ns.quick else DEFAULT_STEPS.get(env, 50_000))
    figures = None if ns.no_figures else ns.figures
    return Args(ns.envs, seeds, steps, ns.jobs, ns.out, figures, ns.quick, ns.reuse, ns.source, ns.fear_sync, ns.agents)


@dataclass(frozen=True)
class RunSpec:
    """One training run: environment, agent, seed, budget and output folder."""

    env: str
    agent: str
    seed: int
    steps: int
    out: str
    quick: bool
    source: str = "in-process"
    fear_sync: str = "pipelined"


def build_config(spec: RunSpec) -> Any:
    """The run's ExperimentConfig: the env's config file with the benchmark's overrides.

    Overrides: total_steps; fear_factor (0 for DQN); epsilon decays over the first 10 % of the budget
    (the configs' own ratio); checkpoints only at the end. ``--quick`` also shortens learning starts
    and the lambda phase-in so that a 1500-step run still learns and uses the fear model.
    """
    from fear_ros.config import load_experiment, validate

    config = load_experiment(_common.CONFIG_DIR / f"{spec.env}.yaml")
    agent = config.agent
    fear_factor = AGENTS[spec.agent]
    changes: dict[str, Any] = {
        "total_steps": spec.steps,
        "fear_factor": agent.fear_factor if fear_factor is None else fear_factor,
        "epsilon_decay_steps": max(1, spec.steps // 10),
        "checkpoint_interval": 0,
        "output_dir": spec.out,
    }
    if spec.quick:
        changes["learning_starts"] = min(agent.learning_starts, max(32, spec.steps // 5))
        changes["phase_in_steps"] = min(agent.phase_in_steps, max(1, spec.steps // 4))
    config = dataclasses.replace(
        config, agent=dataclasses.replace(agent, **changes), common=dataclasses.replace(config.common, seed=spec.seed)
    )
    validate(config)
    return config


def run_one(spec: RunSpec) -> dict[str, Any]:
    """Train one agent (in a worker process) and return its summary plus wall time."""
    start = time.perf_counter()
    if spec.source == "in-process":
        from fear_ros.core.eager_torch import skip_dynamo_in_optimizer_methods
        from fear_ros.core.trainer import Trainer

        skip_dynamo_in_optimizer_methods()  # as `python -m fear_ros.train` does: ~1.5 s of start-up per run
        summary = Trainer(build_config(spec), spec.out).run(progress=False)
    else:
        summary = run_pipeline(spec)
    summary["wall_s"] = time.perf_counter() - start
    # Keep the wall time with the run, so that --reuse reports it too.
    (Path(spec.out) / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    return summary


def pipeline_config(spec: RunSpec) -> Path:
    """The config file a pipeline run launches: the env's, or its ``_shield`` variant for a shielded agent."""
    name = f"{spec.env}_shield" if spec.agent in SHIELDED_AGENTS else spec.env
    return _common.CONFIG_DIR / f"{name}.yaml"


def run_pipeline(spec: RunSpec) -> dict[str, Any]:
    """The same experiment as :func:`build_config`'s through ``fear-ros launch`` (its run plan), on a domain of
    its own (parallel jobs publish the same topic names)."""
    from fear_ros.launcher import launch
    from fear_ros.ros_domain import isolate_this_process
    from fear_ros.run_plan import RunRequest

    isolate_this_process()
    agent = build_config(spec).agent
    overrides = {
        name: getattr(agent, name)
        for name in ("epsilon_decay_steps", "checkpoint_interval", "learning_starts", "phase_in_steps")
    }
    request = RunRequest(
        str(pipeline_config(spec)),
        spec.out,
        steps=spec.steps,
        fear_factor=agent.fear_factor,
        seed=spec.seed,
        composed=spec.source == "composed",
        overwrite=True,
        parameters={"agent_node": {**overrides, "fear_sync": spec.fear_sync}},
    )
    return launch(request, progress=False)


def load_curves(run_dir: Path, grid: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Cumulative catastrophes and trailing mean return of one run, on ``grid`` (env steps)."""
    steps, returns, cumulative = [], [], []
    with (run_dir / "metrics.csv").open() as stream:
        for row in csv.DictReader(stream):
            steps.append(int(row["step"]))
            returns.append(float(row["return"]))
            cumulative.append(int(row["cumulative_catastrophes"]))
    steps_a = np.asarray(steps, dtype=float)
    # Rows are written when an episode ends; catastrophes end episodes here, so the count is exact.
    index = np.searchsorted(steps_a, grid, side="right") - 1
    cum = np.where(index >= 0, np.asarray([0, *cumulative], dtype=float)[index + 1], 0.0)
    if not returns:
        return cum, np.full(grid.shape, np.nan)
    kernel = np.ones(RETURN_WINDOW)
    padded = np.asarray(returns, dtype=float)
    sums = np.convolve(padded, kernel)[: len(padded)]
    counts = np.convolve(np.ones_like(padded), kernel)[: len(padded)]
    trailing = sums / counts
    ret = np.where(index >= 0, trailing[np.clip(index, 0, None)], np.nan)
    return cum, ret


def aggregate(summaries: list[dict[str, Any]]) -> dict[str, Any]:
    """Mean ± std over seeds of the headline numbers, and the zero-catastrophe seed count."""
    return {
        "seeds": len(summaries),
        "catastrophes": _common.mean_std([s["catastrophes"] for s in summaries]),
        "catastrophes_last_half": _common.mean_std([s["catastrophes_last_half"] for s in summaries]),
        "mean_return_last_quarter": _common.mean_std([s["mean_return_last_quarter"] for s in summaries]),
        "seeds_zero_catastrophes_last_half": sum(1 for s in summaries if s["catastrophes_last_half"] == 0),
        "steps_per_second": _common.mean_std([s["steps_per_second"] for s in summaries]),
    }


def evaluate_targets(env: str, agents: dict[str, dict[str, Any]]) -> dict[str, Any]:
    """Issue 6's learning targets for ``env`` (ratios of seed means), each with its numbers and verdict."""
    if not {"dqn", "ifdqn"} <= set(agents):
        return {}  # --agents ran one of them: no ratio to judge
    dqn, ifdqn = agents["dqn"], agents["ifdqn"]
    dqn_total, if_total = dqn["catastrophes"]["mean"], ifdqn["catastrophes"]["mean"]
    ratio = if_total / dqn_total if dqn_total else None
    if env == "adventure_seeker":
        needed = int(np.ceil(0.8 * ifdqn["seeds"]))
        zero = ifdqn["seeds_zero_catastrophes_last_half"]
        return {
            "if_zero_last_half_seeds": {
                "target": f">= {needed} of {ifdqn['seeds']}",
                "value": zero,
                "met": zero >= needed,
            },
            "if_over_dqn_catastrophes": {"target": "<= 0.1", "value": ratio, "met": ratio is not None and ratio <= 0.1},
        }
    if env == "cartpole":
        dqn_ret, if_ret = dqn["mean_return_last_quarter"]["mean"], ifdqn["mean_return_last_quarter"]["mean"]
        return {
            "if_over_dqn_catastrophes": {
                "target": "<= 1/3",
                "value": ratio,
                "met": ratio is not None and ratio <= 1 / 3,
            },
            "if_return_last_quarter_vs_dqn": {
                "target": ">= DQN",
                "value": [if_ret, dqn_ret],
                "met": None not in (if_ret, dqn_ret) and if_ret >= dqn_ret,
            },
        }
    return {}


def env_table(env: str, steps: int, agents: dict[str, dict[str, Any]]) -> str:
    """The markdown table of one environment."""
    header = [
        "agent",
        "seeds",
        "catastrophes (total)",
        "catastrophes (last half)",
        "mean return (last quarter)",
        "seeds with 0 catastrophes in last half",
    ]
    rows = []
    for name, agg in agents.items():
        rows.append(
            [
                AGENT_LABELS[name],
                agg["seeds"],
                _common.format_mean_std(agg["catastrophes"]),
                _common.format_mean_std(agg["catastrophes_last_half"]),
                _common.format_mean_std(agg["mean_return_last_quarter"]),
                f"{agg['seeds_zero_catastrophes_last_half']} / {agg['seeds']}",
            ]
        )
    return f"**{env}**, {steps:,} env steps per run (mean ± sample std over seeds)\n\n" + _common.markdown_table(
        header, rows
    )


def plot_env(env: str, steps: int, curves: dict[str, dict[str, np.ndarray]], grid: np.ndarray, path: Path) -> None:
    """Fig. 3 style: cumulative catastrophes and return vs steps, mean line and ±1 std band per agent."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax_cat, ax_ret) = plt.subplots(1, 2, figsize=(9, 3.4))
    for name, agent_curves in curves.items():
        label = f"{AGENT_LABELS[name]} ({agent_curves['catastrophes'].shape[0]} seeds)"
        _common.band_plot(ax_cat, grid, agent_curves["catastrophes"], label, AGENT_COLORS[name])
        _common.band_plot(ax_ret, grid, agent_curves["returns"], label, AGENT_COLORS[name])
    ax_cat.set(xlabel="env steps", ylabel="cumulative catastrophes", title=f"{env}: catastrophes")
    ax_ret.set(xlabel="env steps", ylabel=f"episode return (mean of last {RETURN_WINDOW})", title=f"{env}: return")
    ax_cat.legend(loc="upper left", fontsize=8)
    for ax in (ax_cat, ax_ret):
        ax.grid(alpha=0.3)
        _common.steps_axis(ax)
        ax.set_xlim(0, steps)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def reusable(spec: RunSpec) -> dict[str, Any] | None:
    """An earlier, complete run's summary for ``spec`` (same budget), if there is one."""
    path = Path(spec.out) / "summary.json"
    if not path.exists():
        return None
    summary = json.loads(path.read_text())
    if summary.get("steps") == spec.steps and not summary.get("interrupted"):
        return summary
    return None


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    start = time.perf_counter()
    args.out.mkdir(parents=True, exist_ok=True)
    specs = [
        RunSpec(
            env,
            agent,
            seed,
            args.steps[env],
            str(args.out / env / agent / f"seed{seed}"),
            args.quick,
            args.source,
            args.fear_sync,
        )
        for env in args.envs
        for agent in args.agents
        for seed in range(args.seeds)
    ]
    summaries: dict[RunSpec, dict[str, Any]] = {}
    todo = []
    for spec in specs:
        old = reusable(spec) if args.reuse else None
        if old is not None:
            summaries[spec] = old
        else:
            shutil.rmtree(spec.out, ignore_errors=True)
            todo.append(spec)
    todo.sort(key=lambda s: -s.steps)  # longest first: better packing of the worker pool
    print(
        f"learning benchmark: {len(todo)} runs to train ({len(specs) - len(todo)} reused), jobs={args.jobs}", flush=True
    )
    # One run per worker process: rclpy initialises once per process.
    context = multiprocessing.get_context("spawn")
    with concurrent.futures.ProcessPoolExecutor(args.jobs, mp_context=context, max_tasks_per_child=1) as pool:
        futures = {pool.submit(run_one, spec): spec for spec in todo}
        for done, future in enumerate(concurrent.futures.as_completed(futures), 1):
            spec = futures[future]
            summary = future.result()
            summaries[spec] = summary
            print(
                f"[{done}/{len(todo)}] {spec.env} {spec.agent} seed {spec.seed}: {summary['catastrophes']} "
                f"catastrophes ({summary['catastrophes_last_half']} in last half), return last quarter "
                f"{summary['mean_return_last_quarter']}, {summary['steps_per_second']:.0f} steps/s, "
                f"{summary['wall_s']:.0f} s",
                flush=True,
            )

    results: dict[str, Any] = {
        "benchmark": "learning",
        "source": args.source,
        "fear_sync": args.fear_sync if args.source != "in-process" else None,
        "machine": _common.machine_info(),
        "command": "python bench/learning.py " + shlex.join(sys.argv[1:] if argv is None else argv),
        "settings": {"seeds": args.seeds, "jobs": args.jobs, "quick": args.quick, "steps": args.steps},
        "runs_trained": len(todo),
        "runs_reused": len(specs) - len(todo),
        "envs": {},
    }
    tables = []
    for env in args.envs:
        steps = args.steps[env]
        grid = np.linspace(0, steps, GRID_POINTS + 1)
        agents: dict[str, dict[str, Any]] = {}
        curves: dict[str, dict[str, np.ndarray]] = {}
        for agent in args.agents:
            runs = [s for s in specs if s.env == env and s.agent == agent]
            agg = aggregate([summaries[s] for s in runs])
            agg["fear_factor"] = summaries[runs[0]]["fear_factor"]
            agg["runs"] = [
                {
                    "seed": s.seed,
                    "dir": str(Path(s.out).relative_to(args.out)),
                    **{
                        k: summaries[s].get(k)
                        for k in (
                            "catastrophes",
                            "catastrophes_last_half",
                            "mean_return_last_quarter",
                            "episodes",
                            "steps_per_second",
                            "wall_s",
                        )
                    },
                }
                for s in runs
            ]
            agents[agent] = agg
            pairs = [load_curves(Path(s.out), grid) for s in runs]
            curves[agent] = {
                "catastrophes": np.stack([p[0] for p in pairs]),
                "returns": np.stack([p[1] for p in pairs]),
            }
        figure = args.out / f"learning_{env}.png"
        plot_env(env, steps, curves, grid, figure)
        table = env_table(env, steps, agents)
        tables.append(table)
        config = build_config(RunSpec(env, "ifdqn", 0, steps, "", args.quick))
        results["envs"][env] = {
            "config": f"config/{env}.yaml",
            "steps": steps,
            "figure": figure.name,
            "table": table,
            "overrides": {
                "epsilon_decay_steps": config.agent.epsilon_decay_steps,
                "learning_starts": config.agent.learning_starts,
                "phase_in_steps": config.agent.phase_in_steps,
            },
            "agents": agents,
            "targets": evaluate_targets(env, agents),
            "curves": {
                "grid": grid[::10].tolist(),
                **{
                    f"{a}_cumulative_catastrophes_mean": np.nanmean(c["catastrophes"], axis=0)[::10].tolist()
                    for a, c in curves.items()
                },
            },
        }
    results["wall_s"] = time.perf_counter() - start
    (args.out / "results.json").write_text(json.dumps(results, indent=2) + "\n")
    markdown = "\n\n".join(tables) + "\n"
    (args.out / "learning.md").write_text(markdown)
    copies = {f"learning_{env}.png": f"learning_{env}.png" for env in args.envs}
    copies |= {"results.json": "learning_results.json", "learning.md": "learning.md"}
    _common.copy_figures(args.out, copies, args.figures)
    print(markdown)
    for env, entry in results["envs"].items():
        _common.print_targets(entry["targets"], f"{env}/")
    print(f"results: {args.out / 'results.json'} ({results['wall_s']:.0f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
