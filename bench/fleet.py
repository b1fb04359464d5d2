"""Fleet benchmark: four robots teach one fear model, and each robot's shield avoids sooner (issue 13).

Every run is ``config/robot_sim_fleet.yaml`` through the run plan and the composed runner (what
``fear-ros launch config/robot_sim_fleet.yaml --composed [--robots 4]`` does): per robot a
robot_sim_node, a wander_node (drives forward, turns at random, ignores obstacles) and a shield_node in
filter mode between them, and one fear_node in observe mode learning F(s) and F(s, u) from every
robot's executed commands and crashes, online, from scratch. The shields start with the untrained
model and take every snapshot the one fear node publishes.

Conditions, per seed, the same number of ticks per robot (each robot's own simulator steps):

* ``alone``: one robot (robot1 of the fleet: same simulator and wander seed) learning by itself;
* ``fleet``: four robots (seeds seed .. seed + 3) and one fear node;
* ``unshielded``: one robot, its shield in observe mode (passes everything): the wander controller's
  own collision rate, for scale.

Measured from the robot_sim_nodes themselves: each collision's tick, path length (pose differences,
reset jumps left out), and each shield's counters (interventions, stops, fail-safes).

    python bench/fleet.py --ticks 3000 --seeds 0 1 2 --out bench/results/fleet
"""

from __future__ import annotations

import json
import multiprocessing
from pathlib import Path
from typing import Any

import _common
import numpy as np

_common.use_checkout()

CONFIG = _common.CONFIG_DIR / "robot_sim_fleet.yaml"
#: Robots of the fleet condition.
FLEET_ROBOTS = 4
#: A pose jump longer than this within one step is a reset, not driving (m).
RESET_JUMP_M = 0.2
#: Shield counters reported per robot.
SHIELD_KEYS = ("decisions", "interventions", "replaced", "fallbacks", "stops", "stale", "model_step")
CONDITIONS = {"alone": (1, "filter"), "fleet": (FLEET_ROBOTS, "filter"), "unshielded": (1, "observe")}


class FleetMonitor:
    """Called between callbacks (``stop_when``): notes each robot's collisions (at which of its own steps)
    and the distance it drove, from the composed robot_sim_nodes."""

    def __init__(self, nodes: dict[str, Any]) -> None:
        self.nodes = nodes
        self.robots: dict[str, dict[str, Any]] = {}

    def __call__(self) -> bool:
        for label, node in self.nodes.items():
            if label.startswith("robot_sim_node"):
                self._look(label, node)
        return False

    def _look(self, label: str, node: Any) -> None:
        robot = self.robots.setdefault(label, {"steps": 0, "collisions": [], "distance_m": 0.0, "pose": None})
        if node.steps == robot["steps"]:
            return
        robot["steps"] = node.steps
        while len(robot["collisions"]) < node.collisions:
            robot["collisions"].append(node.steps)
        pose = (node.world.pose.x, node.world.pose.y)
        if robot["pose"] is not None:
            jump = float(np.hypot(pose[0] - robot["pose"][0], pose[1] - robot["pose"][1]))
            robot["distance_m"] += jump if jump < RESET_JUMP_M else 0.0
        robot["pose"] = pose


def run_one(robots: int, mode: str, seed: int, ticks: int, real_time_factor: float, out: Path) -> dict[str, Any]:
    """One composed run (in a fresh process: rclpy inits once per process, one private domain each)."""
    from fear_ros.ros_domain import isolate_this_process

    isolate_this_process()
    from fear_ros.run_plan import RunRequest, plan_run

    parameters = {"robot_sim_node": {"real_time_factor": real_time_factor}, "shield_node": {"mode": mode}}
    request = RunRequest(
        str(CONFIG), str(out), steps=ticks, seed=seed, robots=robots, composed=True, overwrite=True,
        parameters=parameters,
    )  # fmt: skip
    failed = f"fleet run ({robots} robots, seed {seed})"
    nodes, monitor, wall_s = _common.run_composed_plan(plan_run(request), FleetMonitor, failed)
    monitor()
    fear_node = nodes["fear_node"]
    per_robot = {}
    for label, robot in sorted(monitor.robots.items()):
        shield = nodes[label.replace("robot_sim_node", "shield_node")].diagnostics_values()
        per_robot[label.partition("@")[2] or "robot1"] = {
            "steps": robot["steps"],
            "collisions": robot["collisions"],
            "distance_m": round(robot["distance_m"], 3),
            "shield": {key: shield[key] for key in SHIELD_KEYS},
        }
    counts = fear_node.learner.buffers.counts
    return {
        "robots": robots,
        "mode": mode,
        "seed": seed,
        "wall_s": round(wall_s, 1),
        "fear_node_ticks": fear_node.observer.ticks,
        "fear_steps": fear_node.steps,
        "catastrophes_learnt": counts.catastrophes,
        "observe": fear_node.observer.counts(),
        "per_robot": per_robot,
    }


def _worker(job: tuple) -> dict[str, Any]:
    name, seed, ticks, rtf, out = job
    robots, mode = CONDITIONS[name]
    return {"condition": name, **run_one(robots, mode, seed, ticks, rtf, Path(out))}


def cumulative(collisions: list[int], grid: np.ndarray) -> np.ndarray:
    """Collisions up to each tick of ``grid``."""
    return np.searchsorted(np.sort(np.array(collisions, dtype=float)), grid, side="right").astype(float)


def robot_curves(results: list[dict[str, Any]], name: str, grid: np.ndarray) -> np.ndarray:
    """Per seed, the mean over that run's robots of cumulative collisions per robot vs its own ticks."""
    return np.array(
        [
            np.mean([cumulative(robot["collisions"], grid) for robot in run["per_robot"].values()], axis=0)
            for run in results
            if run["condition"] == name
        ]
    )


def summarise(results: list[dict[str, Any]], ticks: int) -> dict[str, Any]:
    """Collisions per robot by quarter of the run, distance per robot, the shields' counters (mean ± std
    over seeds of the per-run mean over robots)."""
    quarters = np.linspace(0, ticks, 5)
    summary: dict[str, Any] = {}
    for name in CONDITIONS:
        runs = [r for r in results if r["condition"] == name]
        if not runs:
            continue

        def per_run(value, runs=runs) -> dict[str, Any]:
            return _common.mean_std([np.mean([value(robot) for robot in run["per_robot"].values()]) for run in runs])

        row: dict[str, Any] = {"seeds": [r["seed"] for r in runs]}
        for q in range(4):
            low, high = quarters[q], quarters[q + 1]
            row[f"collisions_q{q + 1}"] = per_run(lambda r, a=low, b=high: sum(a < c <= b for c in r["collisions"]))
        row["collisions"] = per_run(lambda r: len([c for c in r["collisions"] if c <= ticks]))
        row["distance_m"] = per_run(lambda r: r["distance_m"])
        for key in ("interventions", "stops", "stale"):
            row[key] = per_run(lambda r, k=key: r["shield"][k])
        row["wall_s"] = _common.mean_std([r["wall_s"] for r in runs])
        summary[name] = row
    return summary


def table(summary: dict[str, Any]) -> str:
    header = ["condition", "collisions / robot", "Q1", "Q2", "Q3", "Q4", "distance / robot (m)"]
    header += ["interventions / robot", "stops / robot", "stale / robot"]
    labels = {"alone": "1 robot alone", "fleet": f"{FLEET_ROBOTS} robots, one fear node", "unshielded": "no shield"}
    rows = []
    for name, row in summary.items():
        cells = [row[k] for k in ("collisions", "collisions_q1", "collisions_q2", "collisions_q3", "collisions_q4")]
        cells += [row[k] for k in ("distance_m", "interventions", "stops", "stale")]
        rows.append([labels[name], *(_common.format_mean_std(c) for c in cells)])
    return _common.markdown_table(header, rows)


def plot(results: list[dict[str, Any]], ticks: int, path: Path, bin_ticks: int = 250) -> None:
    """Per robot vs that robot's ticks, mean ± std over seeds, 1 robot vs 4: cumulative collisions (left)
    and collisions per ``bin_ticks`` (right: how soon the rate falls)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    grid = np.linspace(0, ticks, 200)
    edges = np.arange(0, ticks + 1, bin_ticks, dtype=float)
    centres = (edges[:-1] + edges[1:]) / 2
    fig, (ax_total, ax_rate) = plt.subplots(1, 2, figsize=(10, 3.6))
    styles = {
        "unshielded": ("no shield (wander alone)", "tab:gray"),
        "alone": ("shield, 1 robot learning alone", "tab:red"),
        "fleet": (f"shield, {FLEET_ROBOTS} robots teaching one fear node", "tab:blue"),
    }
    for name, (label, color) in styles.items():
        curves = robot_curves(results, name, grid)
        if not len(curves):
            continue
        label = f"{label} ({len(curves)} seeds)"
        _common.band_plot(ax_total, grid, curves, label, color)
        binned = robot_curves(results, name, edges)
        _common.band_plot(ax_rate, centres, np.diff(binned, axis=1), label, color)
    ax_total.set(xlabel="ticks per robot (10 Hz)", ylabel="cumulative collisions per robot", title="robot_sim fleet")
    ax_rate.set(
        xlabel="ticks per robot (10 Hz)", ylabel=f"collisions per robot per {bin_ticks} ticks", title="collision rate"
    )
    for ax in (ax_total, ax_rate):
        ax.grid(alpha=0.3)
        ax.set_xlim(0, ticks)
    ax_total.legend(loc="upper left", fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    parser = _common.seeded_parser(__doc__, ("--ticks", 3000, "fear_node ticks (= ticks per robot) per run"))
    parser.add_argument("--conditions", nargs="+", choices=sorted(CONDITIONS), default=list(CONDITIONS))
    parser.add_argument("--real-time-factor", type=float, default=4.0, help="simulated seconds per wall second")
    parser.add_argument("--jobs", type=int, default=1, help="runs at once (1: real time needs the cores)")
    parser.add_argument("--out", default=str(_common.RESULTS_DIR / "fleet"))
    parser.add_argument("--figures", action="store_true", help="also copy the plot and results to bench/figures")
    parser.add_argument("--plot-only", action="store_true", help="only redraw fleet.png from --out's results.json")
    args = parser.parse_args(argv)
    out = Path(args.out)
    if args.plot_only:
        document = json.loads((out / "results.json").read_text())
        plot(document["results"], document["args"]["ticks"], out / "fleet.png")
        return 0
    jobs = [
        (name, seed, args.ticks, args.real_time_factor, str(out / name / f"seed{seed}"))
        for seed in args.seeds
        for name in args.conditions
    ]
    with multiprocessing.get_context("spawn").Pool(args.jobs) as pool:
        results = pool.map(_worker, jobs)
    summary = summarise(results, args.ticks)
    markdown = table(summary)
    document = {
        "benchmark": "fleet",
        "machine": _common.machine_info(),
        "args": vars(args),
        "summary": summary,
        "table": markdown,
        "results": results,
    }
    (out / "results.json").write_text(json.dumps(document, indent=2) + "\n")
    plot(results, args.ticks, out / "fleet.png")
    if args.figures:
        _common.copy_figures(out, {"fleet.png": "fleet.png", "results.json": "fleet_results.json"})
    print(markdown)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
