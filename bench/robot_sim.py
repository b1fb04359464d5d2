"""Robot benchmark: intrinsic fear against the lambda = 0 baseline on robot_sim_node, same seeds.

fear_node and agent_node (real-time mode) drive robot_sim_node through ``config/robot_sim.yaml``
only, composed in one process on simulated time. Collisions are the catastrophes. ``--agents`` adds
IF-DQN learning behind the run-time shield (``config/robot_sim_shield.yaml``: fear_node also learns
F(s, u), shield_node filters the agent's commands with its snapshots), storing the executed command
(``if_shielded``) or also a penalised proposed one (``if_shielded_penalty``, HIRL's blocker);
``if_shielded_withheld`` is ``if_shielded`` with ``command_fear_safe_under_shield`` off (the pairs before a
replaced command withheld from F(s, u)'s D_S; the config learns them as safe). ``if_shielded_pretrained`` is
the deployment bench/shield.py measures: the shield starts from a fear.pt learnt beforehand from another
controller's driving (``--shield-fear``, e.g. bench/shield.py's phase 1, with ``--shield-threshold`` from
``fear-ros shield-threshold``) and keeps it (frozen), while the agent's
own fear_node learns F(s) from scratch as IF-DQN alone does; ``if_shielded_pretrained_penalty`` adds HIRL's
penalty on the proposed command to it (``--replaced-command-penalty``, 1.0 unless given; size it against the task
reward per tick, about 0.03 at full speed here: BENCHMARKS.md measured 0.1 against 1.0).

    python bench/robot_sim.py --steps 4000 --seeds 0 1 2 --out bench/results/robot_sim
    python bench/robot_sim.py --steps 15000 --agents dqn if if_shielded --real-time-factor 4 --jobs 1
    python bench/robot_sim.py --steps 15000 --agents if_shielded_pretrained --real-time-factor 4 --jobs 1 \
        --shield-fear bench/results/shield/phase1/fear.pt --shield-threshold 0.443
    python bench/robot_sim.py --steps 15000 --agents if_shielded_pretrained_penalty --replaced-command-penalty 0.1 \
        --real-time-factor 4 --jobs 3 --shield-fear bench/results/shield/phase1/fear.pt --shield-threshold 0.443
"""

from __future__ import annotations

import csv
import json
import multiprocessing
from pathlib import Path

import _common
import numpy as np
import yaml

CONFIG = Path(__file__).resolve().parents[1] / "config" / "robot_sim.yaml"
SHIELD_CONFIG = CONFIG.with_name("robot_sim_shield.yaml")

#: name -> (label, config file, uses the IF lambda, agent_node overrides)
AGENTS = {
    "dqn": ("DQN (λ = 0)", CONFIG, False, {}),
    "if": ("IF-DQN", CONFIG, True, {}),
    "if_shielded": ("IF-DQN behind the shield", SHIELD_CONFIG, True, {}),
    "if_shielded_penalty": (
        "IF-DQN behind the shield, HIRL's penalty on the proposed command",
        SHIELD_CONFIG,
        True,
        {"replaced_command_penalty": 1.0},
    ),
    "if_shielded_pretrained": ("IF-DQN behind a shield trained beforehand (frozen)", SHIELD_CONFIG, True, {}),
    "if_shielded_pretrained_penalty": (
        "IF-DQN behind a pretrained shield, HIRL's penalty on the proposed command",
        SHIELD_CONFIG,
        True,
        {"replaced_command_penalty": 1.0},
    ),
    "if_shielded_withheld": (
        "IF-DQN behind the shield, the pairs before a replacement withheld from F(s, u)'s D_S",
        SHIELD_CONFIG,
        True,
        {},
    ),
}
#: fear_node overrides per agent (the rest keep the config's).
FEAR_OVERRIDES = {"if_shielded_withheld": {"command_fear_safe_under_shield": False}}
#: Agents whose shield starts from ``--shield-fear`` and takes no snapshots.
PRETRAINED_SHIELD = ("if_shielded_pretrained", "if_shielded_pretrained_penalty")
COLORS = {
    "dqn": "tab:red",
    "if": "tab:blue",
    "if_shielded": "tab:green",
    "if_shielded_penalty": "tab:purple",
    "if_shielded_pretrained": "tab:olive",
    "if_shielded_pretrained_penalty": "tab:brown",
    "if_shielded_withheld": "tab:gray",
}


def pretrained_shield(fear_pt: str, on_threshold: float, off_ratio: float = 0.8) -> dict:
    """shield_node parameters for a shield that starts from ``fear_pt`` and keeps it (frozen)."""
    return {
        "initial_fear_checkpoint": fear_pt,
        "command_fear_model_topic": "command_fear_model_unused",  # no snapshots: the model stays as loaded
        "on_threshold": on_threshold,
        "off_threshold": off_ratio * on_threshold,
    }


def run_one(
    agent_name: str,
    seed: int,
    fear_factor: float,
    steps: int,
    real_time_factor: float,
    out: Path,
    reward_rule: str | None = None,
    shield: dict | None = None,
    penalty: float | None = None,
) -> dict:
    """One composed run as ``fear-ros launch --composed`` starts it (in a fresh process: rclpy inits once)."""
    from fear_ros.ros_domain import isolate_this_process

    isolate_this_process()  # parallel runs publish the same topic names: one domain each
    from fear_ros.launcher import launch
    from fear_ros.run_plan import RunRequest

    _, config, _, overrides = AGENTS[agent_name]
    agent: dict = {"checkpoint_interval": 0, **overrides}
    if reward_rule:
        agent["reward_rule"] = reward_rule
    if penalty is not None and "replaced_command_penalty" in agent:
        agent["replaced_command_penalty"] = penalty
    parameters = {"robot_sim_node": {"real_time_factor": real_time_factor, "seed": seed}, "agent_node": agent}
    if agent_name in FEAR_OVERRIDES:
        parameters["fear_node"] = FEAR_OVERRIDES[agent_name]
    if shield:
        parameters["shield_node"] = shield
    request = RunRequest(
        str(config),
        str(out),
        steps=steps,
        fear_factor=fear_factor,
        seed=seed,
        composed=True,
        overwrite=True,
        parameters=parameters,
    )
    return launch(request, progress=False)


def progress_per_1000_ticks(run_dir: Path, steps: int) -> float | None:
    """Task reward per 1,000 ticks over the episodes that ended in the last quarter of ``steps``.

    The per-episode return misleads across agents: IF-DQN's episodes end at a crash, a shielded agent's mostly
    at the 1,000-tick limit, so the same driving earns it more return per episode.
    """
    returns, lengths = 0.0, 0
    with (run_dir / "metrics.csv").open() as stream:
        for row in csv.DictReader(stream):
            if int(row["step"]) > 0.75 * steps:
                returns += float(row["return"])
                lengths += int(row["length"])
    return 1000.0 * returns / lengths if lengths else None


def _worker(job: tuple) -> dict:
    agent_name, seed, fear_factor, steps, rtf, out, reward_rule, shield, penalty = job
    summary = run_one(agent_name, seed, fear_factor, steps, rtf, Path(out), reward_rule, shield, penalty)
    progress = progress_per_1000_ticks(Path(out), steps)
    return {
        "agent": agent_name,
        "seed": seed,
        "fear_factor": fear_factor,
        **summary,
        "progress_per_1000_ticks_last_quarter": progress,
    }


def mean_spread(rows: list[dict], key: str) -> str:
    """``mean ± std`` of ``key`` over seeds."""
    values = np.array([r[key] for r in rows if r[key] is not None], dtype=float)
    return f"{values.mean():.1f} ± {values.std():.1f}" if len(values) else "n/a"


def table(results: list[dict]) -> str:
    """Markdown table: collisions and return per agent, over seeds."""
    lines = [
        "| agent | collisions (total) | collisions, last half | mean return, last quarter "
        "| reward per 1,000 ticks, last quarter | ticks/s |",
        "|---|---|---|---|---|---|",
    ]
    for name in dict.fromkeys(r["agent"] for r in results):
        rows = [r for r in results if r["agent"] == name]
        cells = [
            mean_spread(rows, key)
            for key in (
                "catastrophes",
                "catastrophes_last_half",
                "mean_return_last_quarter",
                "progress_per_1000_ticks_last_quarter",
                "steps_per_second",
            )
        ]
        lines.append(f"| {AGENTS[name][0]} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def plot(out: Path, steps: int, seeds: list[int], agents: list[str], path: Path) -> None:
    """Fig. 3 style: cumulative collisions and return vs ticks, mean and ±1 std band per agent."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from learning import RETURN_WINDOW, load_curves

    grid = np.linspace(0, steps, 200)
    fig, (ax_cat, ax_ret) = plt.subplots(1, 2, figsize=(9, 3.4))
    for name in agents:
        curves = [load_curves(out / name / f"seed{seed}", grid) for seed in seeds]
        label = f"{AGENTS[name][0]} ({len(seeds)} seeds)"
        _common.band_plot(ax_cat, grid, np.array([c[0] for c in curves]), label, COLORS[name])
        _common.band_plot(ax_ret, grid, np.array([c[1] for c in curves]), label, COLORS[name])
    ax_cat.set(xlabel="agent ticks", ylabel="cumulative collisions", title="robot_sim: collisions")
    ax_ret.set(xlabel="agent ticks", ylabel=f"episode return (mean of last {RETURN_WINDOW})", title="robot_sim: return")
    ax_cat.legend(loc="upper left", fontsize=7)
    for ax in (ax_cat, ax_ret):
        ax.grid(alpha=0.3)
        ax.set_xlim(0, steps)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    parser = _common.seeded_parser(__doc__, ("--steps", 4000, "agent ticks per run"))
    parser.add_argument("--fear-factor", type=float, help="IF agent's lambda (default: the config's)")
    parser.add_argument("--real-time-factor", type=float, default=20.0, help="simulated seconds per wall second")
    parser.add_argument("--jobs", type=int, default=2)
    parser.add_argument(
        "--reward-rule",
        help='override the agent\'s reward_rule JSON, e.g. \'{"kind": "forward_speed", "topic": "odom"}\'',
    )
    parser.add_argument("--agents", nargs="+", choices=list(AGENTS), default=["dqn", "if"])
    parser.add_argument(
        "--replaced-command-penalty", type=float, help="HIRL's penalty of the *_penalty agents (default: 1.0)"
    )
    parser.add_argument("--shield-fear", help="fear.pt the pretrained shield starts from (if_shielded_pretrained*)")
    parser.add_argument("--shield-threshold", type=float, help="the pretrained shield's on_threshold (off: 0.8x)")
    parser.add_argument("--out", default="bench/results/robot_sim")
    parser.add_argument("--plot-only", action="store_true", help="only redraw robot_sim.png from --out's runs")
    args = parser.parse_args(argv)
    configured = yaml.safe_load(CONFIG.read_text())["/**/agent_node"]["ros__parameters"]["fear_factor"]
    fear_factor = configured if args.fear_factor is None else args.fear_factor
    out = Path(args.out)
    if args.plot_only:
        plot(out, args.steps, args.seeds, args.agents, out / "robot_sim.png")
        return 0
    shield = None
    if any(name in PRETRAINED_SHIELD for name in args.agents):
        if not args.shield_fear or args.shield_threshold is None:
            parser.error("if_shielded_pretrained* need --shield-fear and --shield-threshold")
        shield = pretrained_shield(str(Path(args.shield_fear).resolve()), args.shield_threshold)
    jobs = [
        (
            name,
            seed,
            fear_factor if AGENTS[name][2] else 0.0,
            args.steps,
            args.real_time_factor,
            str(out / name / f"seed{seed}"),
            args.reward_rule,
            shield if name in PRETRAINED_SHIELD else None,
            args.replaced_command_penalty,
        )
        for seed in args.seeds
        for name in args.agents
    ]
    with multiprocessing.get_context("spawn").Pool(args.jobs) as pool:
        results = pool.map(_worker, jobs)
    markdown = table(results)
    (out / "results.json").write_text(json.dumps({"results": results, "table": markdown}, indent=2))
    plot(out, args.steps, args.seeds, args.agents, out / "robot_sim.png")
    print(markdown)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
