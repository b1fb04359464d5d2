"""Benchmark: does a fear model learnt offline from a recorded run cut catastrophes early in online training?

1. Record a real pipeline run to a bag: ``fear-ros launch`` (composed) with ``--record``, plain DQN
   (lambda = 0) on Adventure Seeker, ``--record-steps`` steps, seed ``--record-seed`` (not one of the
   evaluation seeds). Early DQN explores and falls often: the crashes a robot team would have logged.
2. ``fear-from-bag`` on that bag (same config): held-out ROC AUC, accuracy, calibration; ``fear.pt``.
3. For each evaluation seed, IF-DQN (the config's lambda = 40) for ``--steps`` steps, composed, twice:
   fear_node from scratch, and fear_node started from the offline ``fear.pt``
   (``initial_fear_checkpoint``: model and danger/safe buffers). Everything else is identical.
   Reported: catastrophes in the first 1,000 / 2,000 / 3,000 / ``--steps`` steps (from metrics.csv). Q learning
   starts at step 1,000 (``learning_starts``), so the first 1,000 steps are the same random walk in both.

Usage::

    python bench/fear_from_bag.py                        # 5000 recorded steps, 3000 steps x 3 seeds x 2
    python bench/fear_from_bag.py --steps 1000 --seeds 0  # smoke test

Writes ``results.json`` and ``fear_from_bag.md`` under ``--out`` (default bench/results/fear_from_bag).
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import shutil
import time
from pathlib import Path
from typing import Any

import _common  # bench/ is sys.path[0] when this file runs as a script

_common.use_checkout()
os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")

import yaml  # noqa: E402

from fear_ros.bag.offline import load_config, train_fear_from_bags  # noqa: E402
from fear_ros.launcher import launch  # noqa: E402
from fear_ros.run_plan import RunRequest  # noqa: E402


def catastrophes_by_step(metrics_csv: Path, marks: list[int]) -> dict[str, int]:
    """Catastrophes within the first m steps, for each m in ``marks`` (episodes ending at step <= m)."""
    with metrics_csv.open() as stream:
        rows = [(int(r["step"]), int(r["catastrophes"])) for r in csv.DictReader(stream)]
    return {f"first_{m}": sum(c for step, c in rows if step <= m) for m in marks}


def run_if_dqn(
    config: str, out: Path, steps: int, seed: int, fear_checkpoint: Path | None, agent: dict[str, Any]
) -> dict[str, Any]:
    """One composed IF-DQN run, as ``fear-ros launch --composed`` starts it; fear_node optionally from a checkpoint."""
    fear = {"initial_fear_checkpoint": str(fear_checkpoint.resolve())} if fear_checkpoint is not None else {}
    parameters = {"fear_node": fear, "agent_node": agent}
    request = RunRequest(config, str(out), steps=steps, seed=seed, composed=True, parameters=parameters)
    started = time.monotonic()
    summary = launch(request, progress=False)
    summary["wall_s"] = round(time.monotonic() - started, 1)
    return summary


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--config", default=str(_common.CONFIG_DIR / "adventure_seeker.yaml"))
    parser.add_argument("--record-steps", type=int, default=5000)
    parser.add_argument("--record-seed", type=int, default=100)
    parser.add_argument("--steps", type=int, default=3000)
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    parser.add_argument("--updates", type=int, default=5000, help="offline fear updates")
    parser.add_argument("--out", default=str(_common.RESULTS_DIR / "fear_from_bag"))
    parser.add_argument(
        "--agent-param",
        action="append",
        default=[],
        metavar="NAME=VALUE",
        help="override an agent_node parameter in the evaluation runs (YAML value), e.g. learning_starts=200",
    )
    args = parser.parse_args()
    out = Path(args.out)
    shutil.rmtree(out, ignore_errors=True)
    out.mkdir(parents=True)
    agent_overrides = {}
    for item in args.agent_param:
        name, value = item.split("=", 1)
        agent_overrides[name] = yaml.safe_load(value)

    bag = out / "recording"
    recorded = launch(
        RunRequest(
            args.config,
            str(out / "recorded_run"),
            steps=args.record_steps,
            fear_factor=0.0,
            seed=args.record_seed,
            composed=True,
            record=str(bag),
        ),
        progress=False,
    )
    report = train_fear_from_bags([bag], load_config(args.config), out / "offline", updates=args.updates)
    held = report["held_out"]

    marks = sorted({m for m in (1000, 2000, 3000, args.steps) if m <= args.steps})
    runs: dict[str, list[dict[str, Any]]] = {"scratch": [], "offline": []}
    for seed in args.seeds:
        for start, checkpoint in (("scratch", None), ("offline", out / "offline" / "fear.pt")):
            run_dir = out / f"{start}_seed{seed}"
            summary = run_if_dqn(args.config, run_dir, args.steps, seed, checkpoint, agent_overrides)
            counts = catastrophes_by_step(run_dir / "metrics.csv", marks)
            runs[start].append(
                {
                    "seed": seed,
                    **counts,
                    "catastrophes": summary["catastrophes"],
                    "mean_return_last_quarter": summary["mean_return_last_quarter"],
                    "wall_s": summary["wall_s"],
                }
            )
            print(start, seed, counts, flush=True)

    keys = [f"first_{m}" for m in marks] + ["mean_return_last_quarter"]
    results = {
        "machine": _common.machine_info(),
        "config": args.config,
        "agent_overrides": args.agent_param,
        "recording": {
            "steps": recorded["steps"],
            "catastrophes": recorded["catastrophes"],
            "seed": args.record_seed,
            "fear_factor": 0.0,
        },
        "offline": {
            "episodes": report["episodes"],
            "buffers": report["buffers"],
            "updates": report["updates"],
            "held_out_roc_auc": held["roc_auc"],
            "held_out_accuracy": held["accuracy"],
            "held_out_balanced_accuracy": held["balanced_accuracy"],
            "held_out_ece": held["calibration"]["expected_calibration_error"],
            "held_out_ece_balanced": held["calibration_balanced"]["expected_calibration_error"],
        },
        "runs": runs,
        "summary": {
            start: {key: _common.mean_std([r[key] for r in rows]) for key in keys} for start, rows in runs.items()
        },
    }
    (out / "results.json").write_text(json.dumps(results, indent=2))
    header = ["fear_node starts", *[f"catastrophes, first {m} steps" for m in marks], "return, last quarter"]
    table = _common.markdown_table(
        header,
        [[start, *[_common.format_mean_std(results["summary"][start][key]) for key in keys]] for start in runs],
    )
    text = (
        f"Offline fear model from a recorded DQN run ({recorded['steps']} steps, {recorded['catastrophes']} "
        f"catastrophes): held-out ROC AUC {held['roc_auc']:.3f}, balanced accuracy {held['balanced_accuracy']:.3f}.\n\n"
        f"IF-DQN, seeds {args.seeds}{', agent ' + ' '.join(args.agent_param) if args.agent_param else ''}, "
        f"mean ± std:\n\n{table}\n"
    )
    (out / "fear_from_bag.md").write_text(text)
    print(text)


if __name__ == "__main__":
    main()
