"""Shield benchmark: the run-time shield in front of a controller that knows nothing about fear (issue 13).

robot_sim_node is the robot, wander_node the controller (drives forward, turns at random, ignores
obstacles). Every run is started from a config file this script writes next to its results, through
the run plan (``plan_run`` + the composed runner, what ``fear-ros launch --composed`` does).

Phase 1 (learn): fear_node in observe mode learns F(s) and F(s, u) from wander_node's driving for
``--phase1-ticks`` control ticks; no shield. ``fear-ros shield-threshold`` then picks the threshold
on phase 1's held-out danger windows for ``--recall``.

Phase 2 (judge), per seed: the same wander_node (same seed: the same requests tick by tick) publishes
on ``cmd_vel_in`` and shield_node sends on ``cmd_vel``. *off*: the shield in ``observe`` mode passes
every command unchanged (and counts what it would have done); *on*: ``filter`` mode. Both start from
phase 1's fear.pt; fear_node keeps learning in observe mode from what the robot executes and the
shield takes its snapshots (``--frozen``: the shield keeps phase 1's model).

Measured per run from robot_sim_node itself: collisions, path length (odometry pose differences,
reset jumps left out), time stuck (ticks where the robot neither drives nor turns, |v| < 0.01 m/s and
|w| < 0.01 rad/s, while the controller asks to move and the robot is not sitting in a collision), and
the shield's counters (interventions, stops, fallbacks, fail-safes).

    python bench/shield.py --phase1-ticks 20000 --ticks 10000 --seeds 0 1 2 --out bench/results/shield
"""

from __future__ import annotations

import functools
import json
import multiprocessing
import subprocess
import sys
from pathlib import Path
from typing import Any

import _common
import numpy as np
import yaml

_common.use_checkout()

BASE_CONFIG = _common.CONFIG_DIR / "robot_sim_observe.yaml"
#: The seed of phase 1 (phase 2's seeds are others: the shield is judged on drives it did not learn from).
PHASE1_SEED = 100
#: Executed motion below these is "not moving" (m/s, rad/s): the robot_sim integrator's exact zero in practice.
STILL_LINEAR, STILL_ANGULAR = 0.01, 0.01
#: The shield's settings besides the thresholds (the candidate set: the request slowed, rotations, reverse, stop).
SHIELD_SETTINGS: dict[str, Any] = {
    "command_type": "twist",
    "input_topic": "cmd_vel_in",
    "output_topic": "cmd_vel",
    "min_hold_ticks": 3,
    "max_state_age_s": 0.5,
    "cmd_timeout_s": 0.5,
    "control_rate_hz": 10.0,
    "scale_factors": [0.75, 0.5, 0.25],
    "rotation_speed": 1.0,
    "reverse_speed": 0.1,
}


def _section(document: dict, name: str) -> dict:
    key = "/**" if name == "common" else f"/**/{name}"
    return document.setdefault(key, {}).setdefault("ros__parameters", {})


def _setting(text: str) -> tuple[str, Any]:
    """``NAME=YAML`` -> (name, value); the names are checked where every parameter is, by the run plan."""
    name, sep, value = text.partition("=")
    if not sep or not name:
        raise SystemExit(f"--shield and --wander take NAME=VALUE, got {text!r}")
    return name.strip(), yaml.safe_load(value)


def write_config(
    path: Path,
    seed: int,
    real_time_factor: float,
    fear_checkpoint: str | None = None,
    shield: dict[str, Any] | None = None,
    wander: dict[str, Any] | None = None,
) -> Path:
    """config/robot_sim_observe.yaml with this run's seed, speed and wander settings, and a shield in phase 2."""
    document = yaml.safe_load(BASE_CONFIG.read_text())
    _section(document, "common")["seed"] = seed
    robot = _section(document, "robot_sim_node")
    robot["seed"] = seed
    robot["real_time_factor"] = real_time_factor
    _section(document, "wander_node").update({**(wander or {}), "seed": seed})
    fear_node = _section(document, "fear_node")
    fear_node["fear_checkpoint_interval"] = 0  # fear.pt on exit only
    if fear_checkpoint:
        fear_node["initial_fear_checkpoint"] = fear_checkpoint
    if shield is not None:
        _section(document, "wander_node")["command_topic"] = "cmd_vel_in"
        fear_node["request_topic"] = "cmd_vel_in"  # the shield's replacements are no safe labels for F(s, u)
        _section(document, "shield_node").update({"use_sim_time": True, **shield})
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(yaml.safe_dump(document, sort_keys=False))
    return path


class RunMonitor:
    """Watches the composed nodes between callbacks: one sample per robot_sim step (``stop_when`` never stops)."""

    def __init__(self, nodes: dict[str, Any]) -> None:
        self.nodes = nodes
        self.last_step = -1
        self.rows: list[tuple] = []

    def __call__(self) -> bool:
        robot = self.nodes.get("robot_sim_node")
        if robot is None or robot.steps == self.last_step:
            return False
        self.last_step = robot.steps
        world, pose = robot.world, robot.world.pose
        shield = self.nodes.get("shield_node")
        wander = self.nodes.get("wander_node")
        if shield is not None and shield.last_command is not None:
            requested = float(shield.last_command[0]), float(shield.last_command[1])
        elif wander is not None:  # phase 1: the controller drives the robot directly
            requested = wander.policy.command
        else:
            requested = (0.0, 0.0)
        counters = shield.shield.counters if shield is not None and shield.shield is not None else None
        decided = (counters.interventions, counters.passes) if counters is not None else (0, 0)
        self.rows.append(
            (
                robot.steps,
                robot.collisions,
                robot.resets,
                pose.x,
                pose.y,
                world.linear,
                world.angular,
                float(world.collided),
                *requested,
                *decided,
            )
        )
        return False

    def metrics(self) -> dict[str, Any]:
        """Collisions, distance, time stuck (and the per-step curves) from the samples."""
        rows = np.array(self.rows, dtype=np.float64).reshape(-1, 12)
        steps, collisions, resets, x, y, linear, angular, collided, req_linear, req_angular = rows.T[:10]
        interventions, passes = rows.T[10:]
        hop = np.hypot(np.diff(x), np.diff(y))
        same_episode = np.diff(resets) == 0
        path = np.concatenate([[0.0], np.cumsum(np.where(same_episode, hop, 0.0))])
        asks_to_move = (np.abs(req_linear) > STILL_LINEAR) | (np.abs(req_angular) > STILL_ANGULAR)
        still = (np.abs(linear) < STILL_LINEAR) & (np.abs(angular) < STILL_ANGULAR)
        stuck = asks_to_move & still & (collided == 0)
        longest, current = 0, 0
        for flag in stuck:
            current = current + 1 if flag else 0
            longest = max(longest, current)
        return {
            "motion": motion_breakdown(linear, angular, req_linear, np.diff(path, prepend=0.0)[: len(steps)]),
            "collisions_while": self._collision_causes(collisions, interventions, passes),
            "robot_steps": int(steps[-1]) if len(steps) else 0,
            "sampled_steps": len(steps),
            "collisions": int(collisions[-1]) if len(steps) else 0,
            "distance_m": float(path[-1]) if len(steps) else 0.0,
            "stuck_ticks": int(stuck.sum()),
            "longest_stuck_ticks": int(longest),
            "collided_ticks": int(collided.sum()),
            "curve": {
                "steps": steps[::10].astype(int).tolist(),
                "collisions": collisions[::10].astype(int).tolist(),
                "distance_m": np.round(path[::10], 3).tolist(),
            },
        }

    @staticmethod
    def _collision_causes(
        collisions: np.ndarray, interventions: np.ndarray, passes: np.ndarray, window: int = 5
    ) -> dict[str, int]:
        """Each collision by what the shield did in the ``window`` robot ticks before it: passed every
        request (a miss of F(s, u) at the threshold), intervened at least once (its choice still crashed),
        or decided nothing (fail-safes only)."""
        causes = {"passed": 0, "intervened": 0, "no_decision": 0}
        for index in np.flatnonzero(np.diff(collisions) > 0) + 1:
            start = max(0, index - window)
            if interventions[index] > interventions[start]:
                causes["intervened"] += 1
            elif passes[index] > passes[start]:
                causes["passed"] += 1
            else:
                causes["no_decision"] += 1
        return causes


#: Motion kinds of a robot tick, by what the base executed against what the controller asked.
MOTIONS = ("as_requested", "slower", "reverse", "rotate", "still", "other")


def motion_breakdown(
    linear: np.ndarray, angular: np.ndarray, requested_linear: np.ndarray, hop: np.ndarray
) -> dict[str, dict[str, float]]:
    """Robot ticks and path length (m, ``hop``: each tick's move, made at its velocity) per kind of executed motion.

    *as_requested*: forward at the requested speed; *slower*: forward below it; *reverse*: backwards;
    *rotate*: turning in place; *still*: neither; *other*: forward faster than asked (a held command).
    Where the shield's distance goes: a robot that backs off at 0.1 m/s covers ground, slowly.
    """
    forward = linear >= STILL_LINEAR
    kinds = {
        "as_requested": forward & (np.abs(linear - requested_linear) < 1e-3),
        "slower": forward & (linear < requested_linear - 1e-3),
        "reverse": linear <= -STILL_LINEAR,
        "rotate": (np.abs(linear) < STILL_LINEAR) & (np.abs(angular) >= STILL_ANGULAR),
        "still": (np.abs(linear) < STILL_LINEAR) & (np.abs(angular) < STILL_ANGULAR),
    }
    kinds["other"] = ~np.logical_or.reduce(list(kinds.values()))
    return {
        kind: {"ticks": int(mask.sum()), "distance_m": round(float(hop[mask].sum()), 3)} for kind, mask in kinds.items()
    }


def shield_counters(shield: Any) -> dict[str, Any]:
    """What the shield decided (in observe mode: would have decided) and its fail-safe ticks."""
    values = shield.diagnostics_values()
    keys = (
        "decisions",
        "passes",
        "interventions",
        "replaced",
        "fallbacks",
        "stops",
        "engagements",
        "stale",
        "model_step",
        "snapshots_loaded",
        "snapshots_stale",
        "safe_commands_sent",
    )
    counters = {key: values[key] for key in keys}
    counters["fail_safe"] = {
        key.removeprefix("fail_safe/"): value for key, value in values.items() if key.startswith("fail_safe/")
    }
    counters["rejected"] = {key: value for key, value in values.items() if key.startswith("rejected")}
    return counters


def run_one(config: Path, out: Path, ticks: int) -> dict[str, Any]:
    """One composed run of ``config`` for ``ticks`` of fear_node's observe clock (a fresh process per run)."""
    from fear_ros.ros_domain import isolate_this_process

    isolate_this_process()  # parallel runs publish the same topic names: one domain each
    from fear_ros.launcher import write_observe_summary
    from fear_ros.run_plan import RunRequest, plan_run

    plan = plan_run(RunRequest(str(config), str(out), steps=ticks, composed=True, overwrite=True))
    nodes, monitor, wall_s = _common.run_composed_plan(plan, RunMonitor, f"{config}: the composed run")
    write_observe_summary(plan)
    result = {"config": str(config), "output_dir": str(out), "wall_s": wall_s, **monitor.metrics()}
    result["ticks_per_second"] = result["robot_steps"] / wall_s if wall_s else None
    fear_node = nodes["fear_node"]
    result["observe"] = fear_node.observer.counts()
    result["controller_commands"] = nodes["wander_node"].commands
    if "shield_node" in nodes:
        result["shield"] = shield_counters(nodes["shield_node"])
    return result


def _worker(job: tuple) -> dict[str, Any]:
    name, seed, config, out, ticks = job
    result = run_one(Path(config), Path(out), ticks)
    return {"condition": name, "seed": seed, **result}


def pick_threshold(fear_pt: Path, recall: float, out: Path) -> dict[str, Any]:
    """``fear-ros shield-threshold`` on phase 1's fear.pt (held-out F(s, u) windows), as a user runs it."""
    report_path = out / "threshold.json"
    command = [
        sys.executable,
        "-m",
        "fear_ros.cli",
        "shield-threshold",
        "--fear",
        str(fear_pt),
        "--recall",
        str(recall),
        "--json",
        str(report_path),
        "--plot",
        str(out / "reliability.png"),
    ]
    printed = subprocess.run(command, capture_output=True, text=True, check=True).stdout
    report = json.loads(report_path.read_text())
    report["printed"] = printed
    return report


def summarise(results: list[dict[str, Any]]) -> dict[str, Any]:
    """Mean ± std over seeds per condition, and the two targets: collisions ratio, distance share."""
    summary: dict[str, Any] = {}
    for name in ("off", "on"):
        rows = [r for r in results if r["condition"] == name]
        summary[name] = {
            key: _common.mean_std([r[key] for r in rows])
            for key in ("collisions", "distance_m", "stuck_ticks", "longest_stuck_ticks", "robot_steps")
        }
        for key in ("interventions", "fallbacks", "replaced", "safe_commands_sent", "snapshots_loaded"):
            summary[name][key] = _common.mean_std([r["shield"][key] for r in rows])
        summary[name]["stale"] = _common.mean_std([r["observe"]["stale_ticks"] for r in rows])
        summary[name]["motion"] = {
            kind: {
                measure: _common.mean_std([r["motion"][kind][measure] for r in rows])
                for measure in ("ticks", "distance_m")
            }
            for kind in MOTIONS
        }
    off = summary["off"]
    on = summary["on"]
    collisions_on = on["collisions"]["mean"]
    summary["collisions_ratio"] = off["collisions"]["mean"] / collisions_on if collisions_on else float("inf")
    summary["distance_share"] = on["distance_m"]["mean"] / off["distance_m"]["mean"]
    summary["targets"] = {
        "collisions_10x_fewer": summary["collisions_ratio"] >= 10.0,
        "distance_at_least_70_percent": summary["distance_share"] >= 0.7,
    }
    return summary


def table(results: list[dict[str, Any]]) -> str:
    """Per seed and condition, then mean ± std."""
    header = (
        "seed",
        "shield",
        "robot ticks",
        "collisions",
        "distance (m)",
        "interventions",
        "stops sent",
        "stuck ticks (longest)",
        "collisions after a pass / an intervention",
        "stale ticks",
    )
    rows = []
    for r in sorted(results, key=lambda r: (r["seed"], r["condition"])):
        shield = r["shield"]
        acted = "" if r["condition"] == "on" else " (would)"
        rows.append(
            (
                r["seed"],
                r["condition"],
                r["robot_steps"],
                r["collisions"],
                f"{r['distance_m']:.1f}",
                f"{shield['interventions']}{acted}",
                shield["safe_commands_sent"],
                f"{r['stuck_ticks']} ({r['longest_stuck_ticks']})",
                f"{r['collisions_while']['passed']} / {r['collisions_while']['intervened']}",
                r["observe"]["stale_ticks"],
            )
        )
    for name in ("off", "on"):
        chosen = [r for r in results if r["condition"] == name]
        stat = {k: _common.mean_std([r[k] for r in chosen]) for k in ("collisions", "distance_m", "stuck_ticks")}
        interventions = _common.mean_std([r["shield"]["interventions"] for r in chosen])
        stops = _common.mean_std([r["shield"]["safe_commands_sent"] for r in chosen])
        rows.append(
            (
                "mean ± std",
                name,
                "",
                _common.format_mean_std(stat["collisions"]),
                _common.format_mean_std(stat["distance_m"]),
                _common.format_mean_std(interventions, 0),
                _common.format_mean_std(stops, 0),
                _common.format_mean_std(stat["stuck_ticks"], 0),
                "",
                "",
            )
        )
    return _common.markdown_table(header, rows)


def plot(results: list[dict[str, Any]], path: Path) -> None:
    """Cumulative collisions and distance over robot ticks, shield off vs on (one line per seed)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax_col, ax_dist) = plt.subplots(1, 2, figsize=(9, 3.4))
    colors = {"off": "tab:red", "on": "tab:blue"}
    labels = {"off": "shield off (observe mode)", "on": "shield on (filter)"}
    for name in ("off", "on"):
        for index, r in enumerate(r for r in results if r["condition"] == name):
            curve = r["curve"]
            label = labels[name] if index == 0 else None
            ax_col.plot(curve["steps"], curve["collisions"], color=colors[name], alpha=0.8, label=label)
            ax_dist.plot(curve["steps"], curve["distance_m"], color=colors[name], alpha=0.8, label=label)
    ax_col.set(xlabel="robot ticks (10 Hz sim time)", ylabel="cumulative collisions", title="wander_node: collisions")
    ax_dist.set(xlabel="robot ticks (10 Hz sim time)", ylabel="path length (m)", title="wander_node: distance")
    ax_col.legend(loc="upper left", fontsize=8)
    for ax in (ax_col, ax_dist):
        ax.grid(alpha=0.3)
        _common.steps_axis(ax)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    parser = _common.seeded_parser(
        __doc__,
        ("--phase1-ticks", 20_000, "observe-mode ticks fear learns from"),
        ("--ticks", 10_000, "phase 2 ticks per run"),
    )
    parser.add_argument("--recall", type=float, default=0.95, help="target recall of held-out danger windows")
    parser.add_argument("--threshold", type=float, help="use this on_threshold instead of shield-threshold's")
    parser.add_argument("--off-ratio", type=float, default=0.8, help="off_threshold = this x on_threshold")
    parser.add_argument(
        "--real-time-factor", type=float, default=20.0, help="robot_sim_node's (0 starves the other nodes' timers)"
    )
    parser.add_argument("--frozen", action="store_true", help="phase 2 shield keeps phase 1's model (no snapshots)")
    parser.add_argument(
        "--shield",
        action="append",
        default=[],
        metavar="NAME=YAML",
        help="a phase-2 shield_node parameter over the defaults, e.g. 'scale_factors=[0.9, 0.75, 0.5]' (repeatable)",
    )
    parser.add_argument(
        "--wander",
        action="append",
        default=[],
        metavar="NAME=YAML",
        help="a wander_node parameter over the config's, both phases, e.g. 'turn_speeds=[0.75, 1.5]' (repeatable)",
    )
    parser.add_argument("--phase1", help="reuse this phase-1 folder (its fear.pt) instead of learning again")
    parser.add_argument("--phase1-only", action="store_true", help="stop after phase 1 (its folder: OUT/phase1)")
    parser.add_argument("--jobs", type=int, default=2)
    parser.add_argument("--out", default=str(_common.RESULTS_DIR / "shield"))
    parser.add_argument("--figures", action="store_true", help="also copy the plot and results to bench/figures/")
    args = parser.parse_args(argv)
    out = Path(args.out).resolve()
    out.mkdir(parents=True, exist_ok=True)
    wander = dict(_setting(text) for text in args.wander)
    info = _common.machine_info()
    load_before = list(__import__("os").getloadavg())
    context = multiprocessing.get_context("spawn")

    if args.phase1:
        phase1_dir = Path(args.phase1).resolve()
        phase1 = json.loads((phase1_dir / "phase1.json").read_text())
    else:
        phase1_dir = out / "phase1"
        config = write_config(out / "configs" / "phase1.yaml", PHASE1_SEED, args.real_time_factor, wander=wander)
        with context.Pool(1) as pool:
            phase1 = pool.apply(_worker, (("phase1", PHASE1_SEED, str(config), str(phase1_dir), args.phase1_ticks),))
        (phase1_dir / "phase1.json").write_text(json.dumps(phase1, indent=2))
        if args.phase1_only:
            print(json.dumps({k: v for k, v in phase1.items() if k != "curve"}, indent=2))
            return 0
    fear_pt = phase1_dir / "fear.pt"
    try:
        report = pick_threshold(fear_pt, args.recall, out)
        print(report["printed"])
    except subprocess.CalledProcessError as err:
        if args.threshold is None:
            raise RuntimeError(f"fear-ros shield-threshold failed: {err.stderr}") from None
        report = {"error": err.stderr.strip()}  # a tiny phase 1 may hold out no danger window: --threshold decides
    on_threshold = report["threshold"] if args.threshold is None else args.threshold
    thresholds = {"on_threshold": on_threshold, "off_threshold": args.off_ratio * on_threshold}
    print(f"phase 1: {phase1['robot_steps']} ticks, {phase1['collisions']} collisions; shield {thresholds}")

    jobs = []
    settings = {**SHIELD_SETTINGS, **dict(_setting(text) for text in args.shield)}
    for seed in args.seeds:
        for name, mode in (("off", "observe"), ("on", "filter")):
            shield = {**settings, **thresholds, "mode": mode, "initial_fear_checkpoint": str(fear_pt)}
            if args.frozen:
                shield["command_fear_model_topic"] = "command_fear_model_unused"
            config = write_config(
                out / "configs" / f"{name}_seed{seed}.yaml", seed, args.real_time_factor, str(fear_pt), shield, wander
            )
            jobs.append((name, seed, str(config), str(out / f"{name}_seed{seed}"), args.ticks))
    with context.Pool(args.jobs) as pool:
        results = pool.map(_worker, jobs)
    summary = summarise(results)
    markdown = table(results)
    document = {
        "machine": info,
        "load_average_before": load_before,
        "load_average_after": list(__import__("os").getloadavg()),
        "arguments": vars(args),
        "phase1": {k: v for k, v in phase1.items() if k != "curve"},
        "threshold_report": {
            key: report.get(key)
            for key in ("model", "threshold", "recall", "false_alarm_rate", "danger", "safe", "base_rate", "error")
        }
        | {"target_recall": args.recall, "ece_raw": report.get("raw", {}).get("expected_calibration_error")},
        "shield": {**settings, **thresholds, "frozen": args.frozen},
        "wander": wander,
        "summary": summary,
        "results": results,
        "table": markdown,
    }
    verdict = (
        f"collisions off/on = {summary['collisions_ratio']:.1f}x (target >= 10x), distance on/off = "
        f"{summary['distance_share']:.2f} (target >= 0.70)"
    )
    copies = None
    if args.figures:
        name = "shield_frozen" if args.frozen else "shield"
        copies = {"shield_wander.png": f"{name}_wander.png", "results.json": f"{name}_results.json"}
        if (out / "reliability.png").exists():
            copies["reliability.png"] = "shield_reliability.png"
    _common.publish(out, document, functools.partial(plot, results), "shield_wander.png", verdict, copies)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
