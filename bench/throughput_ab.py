"""Before/after throughput: an older commit against this checkout, interleaved round by round.

One ``bench/throughput.py`` run per variant and round, the variants alternating, so slow drifts of a
shared machine hit all of them alike (separate blocks of rounds once showed a 2x difference that was
only load). Variants: ``base`` (the given commit, in a temporary git worktree), and this checkout
with each executor (``FEAR_ROS_EXECUTOR=single`` and ``events``), or one ``head`` variant when
``--modes`` names no pipeline mode (the executor only matters to those). Writes ``throughput_ab.json``
and ``throughput_ab.md`` (median steps/s, ratio to the same round's in-process trainer and, with
``sb3`` in ``--modes``, the in-process trainer's ratio to the same round's SB3 DQN; CPU seconds per
process, danger latency, load average) to ``--out``.

    python bench/throughput_ab.py --base 2da29a9 --rounds 4 --steps 4000
    python bench/throughput_ab.py --base 166b003 --modes in-process sb3 --rounds 5   # the learning step alone
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import _common  # bench/ is sys.path[0] when this file runs as a script

MODES = ("in-process", "composed", "multi-process", "sb3")
DEFAULT_MODES = ("in-process", "composed", "multi-process")
PIPELINE_MODES = ("composed", "multi-process")
#: this checkout's variants: name -> FEAR_ROS_EXECUTOR
HEAD_VARIANTS = {"head-single": "single", "head-events": "events"}
#: throughput.py's CPU figure (in-process and SB3 rows; absent from older checkouts).
CPU_KEY = "cpu_ms_per_step_after_learning_starts"
RATE_KEY = "steps_per_second_after_learning_starts"
#: throughput.py's steps/s of a pipeline mode's latency run, with its probe listening. Older checkouts have only
#: that run, under RATE_KEY; since 421d051 RATE_KEY is a run nobody listens to.
PROBED_RATE_KEY = "steps_per_second_after_learning_starts_with_probe"


def pipeline_rate_key(runs: dict[str, list[dict[str, Any]]]) -> str:
    """The pipeline rate every variant has: the unprobed one, unless a checkout measured only with the probe."""
    rows = [row for results in runs.values() for r in results for m, row in r["modes"].items() if m in PIPELINE_MODES]
    return RATE_KEY if all(PROBED_RATE_KEY in row for row in rows) else PROBED_RATE_KEY


def rate(row: dict[str, Any], mode: str, key: str) -> float:
    """``row``'s steps/s by ``key`` (pipeline modes); an older checkout's probed run is under RATE_KEY."""
    return row.get(key, row[RATE_KEY]) if mode in PIPELINE_MODES else row[RATE_KEY]


def head_variants(modes: list[str]) -> dict[str, str | None]:
    """One variant per executor when a pipeline mode runs; else one (the executor changes nothing)."""
    return HEAD_VARIANTS if any(mode in PIPELINE_MODES for mode in modes) else {"head": None}


def run_variant(checkout: Path, executor: str | None, steps: int, out: Path, modes: list[str]) -> dict[str, Any]:
    """One throughput.py run of ``checkout``; its results.json."""
    env = dict(os.environ, PYTHONPATH=str(checkout))
    env.pop("FEAR_ROS_EXECUTOR", None)
    if executor is not None:
        env["FEAR_ROS_EXECUTOR"] = executor
    # Older throughput.py versions do not claim a domain of their own: give probe and workers one.
    env.setdefault("ROS_DOMAIN_ID", "88")
    env.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    command = [sys.executable, str(checkout / "bench" / "throughput.py"), "--steps", str(steps)]
    command += ["--repeats", "1", "--modes", *modes, "--no-figures", "--out", str(out)]
    subprocess.run(command, cwd=checkout, env=env, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    return json.loads((out / "results.json").read_text())


def summarise(runs: dict[str, list[dict[str, Any]]], modes: Sequence[str] = DEFAULT_MODES) -> dict[str, Any]:
    """Per variant and mode: medians over rounds of steps/s, ratio, CPU s per process, latency."""
    summary: dict[str, Any] = {}
    key = pipeline_rate_key(runs)
    for variant, results in runs.items():
        summary[variant] = {}
        inproc = [r["modes"]["in-process"][RATE_KEY] for r in results]
        for mode in modes:
            rows = [r["modes"][mode] for r in results]
            speeds = [rate(row, mode, key) for row in rows]
            entry = {
                "rate": key if mode in PIPELINE_MODES else RATE_KEY,
                "steps_per_second": speeds,
                "median_steps_per_second": statistics.median(speeds),
                "median_ratio_to_in_process": statistics.median(s / i for s, i in zip(speeds, inproc, strict=True)),
                "median_cpu_s": {
                    p["process"]: statistics.median(
                        q["cpu_s"] for row in rows for q in row["processes"] if q["process"] == p["process"]
                    )
                    for p in rows[0]["processes"]
                },
                "load_average_before": [r.get("load_average_before", [None])[0] for r in results],
            }
            cpu = [row.get(CPU_KEY) for row in rows]
            if all(cpu):
                entry[CPU_KEY] = cpu
                entry["median_" + CPU_KEY] = statistics.median(cpu)
            if mode == "in-process" and "sb3" in modes:
                sb3_rows = [r["modes"]["sb3"] for r in results]
                sb3 = [row[RATE_KEY] for row in sb3_rows]
                entry["over_sb3"] = [i / s for i, s in zip(inproc, sb3, strict=True)]
                entry["median_over_sb3"] = statistics.median(entry["over_sb3"])
                sb3_cpu = [row.get(CPU_KEY) for row in sb3_rows]
                if all(cpu) and all(sb3_cpu):
                    # CPU per step, SB3's over ours: what a loaded machine distorts least.
                    entry["over_sb3_cpu"] = [s / i for i, s in zip(cpu, sb3_cpu, strict=True)]
                    entry["median_over_sb3_cpu"] = statistics.median(entry["over_sb3_cpu"])
            # After learning starts where the checkout measures it (older ones: all records).
            probes = [
                row.get("latency", {}).get("probe_after_learning_starts") or row.get("latency", {}).get("probe_all")
                for row in rows
            ]
            if all(probes):
                entry["median_probe_p50_ms"] = statistics.median(p["p50_ms"] for p in probes)
                entry["median_probe_p99_ms"] = statistics.median(p["p99_ms"] for p in probes)
            summary[variant][mode] = entry
    return summary


def markdown(summary: dict[str, Any], base: str) -> str:
    probed = any(e["rate"] == PROBED_RATE_KEY for modes in summary.values() for e in modes.values())
    note = ["Pipeline steps/s: the runs with the probe listening (the base measured no other).", ""] if probed else []
    lines = [
        *note,
        "| variant | mode | env steps/s after learning starts (median; rounds) | × in-process (median of rounds) "
        "| in-process × SB3 (median; rounds) | CPU ms per step after learning starts (median) "
        "| in-process × SB3 in CPU per step (median; rounds) | CPU s per process (median) "
        "| danger latency p50 / p99 ms (probe) |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for variant, modes in summary.items():
        label = f"base {base}" if variant == "base" else variant
        for mode, e in modes.items():
            cpu = ", ".join(f"{name} {seconds:.1f}" for name, seconds in e["median_cpu_s"].items())
            latency = "–"
            if "median_probe_p50_ms" in e:
                latency = f"{e['median_probe_p50_ms']:.2f} / {e['median_probe_p99_ms']:.1f}"
            over_sb3 = "–"
            if "median_over_sb3" in e:
                over_sb3 = f"{e['median_over_sb3']:.2f} (" + ", ".join(f"{r:.2f}" for r in e["over_sb3"]) + ")"
            over_sb3_cpu = "–"
            if "median_over_sb3_cpu" in e:
                rounds = ", ".join(f"{r:.2f}" for r in e["over_sb3_cpu"])
                over_sb3_cpu = f"{e['median_over_sb3_cpu']:.2f} ({rounds})"
            cpu_per_step = f"{e['median_' + CPU_KEY]:.3f}" if "median_" + CPU_KEY in e else "–"
            speeds = ", ".join(f"{s:.0f}" for s in e["steps_per_second"])
            lines.append(
                f"| {label} | {mode} | {e['median_steps_per_second']:.0f} ({speeds}) "
                f"| {e['median_ratio_to_in_process']:.2f} | {over_sb3} | {cpu_per_step} | {over_sb3_cpu} "
                f"| {cpu} | {latency} |"
            )
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--base", required=True, help="the commit to compare against (any git revision)")
    parser.add_argument("--rounds", type=int, default=4)
    parser.add_argument("--steps", type=int, default=4000)
    parser.add_argument(
        "--modes",
        nargs="+",
        choices=MODES,
        default=list(DEFAULT_MODES),
        help="throughput.py modes per run; in-process is always added (the ratios are to it)",
    )
    parser.add_argument("--out", type=Path, default=_common.REPO_ROOT / "bench" / "results" / "throughput_ab")
    args = parser.parse_args(argv)
    modes = ["in-process", *(m for m in MODES if m in args.modes and m != "in-process")]
    args.out.mkdir(parents=True, exist_ok=True)
    head = _common.REPO_ROOT
    variants = head_variants(modes)
    with tempfile.TemporaryDirectory(prefix="fear_ros_base_") as tmp:
        base = Path(tmp) / "base"
        subprocess.run(["git", "worktree", "add", "--detach", str(base), args.base], cwd=head, check=True)
        try:
            runs: dict[str, list[dict[str, Any]]] = {"base": [], **{name: [] for name in variants}}
            for round_index in range(1, args.rounds + 1):
                runs["base"].append(run_variant(base, None, args.steps, args.out / f"base-{round_index}", modes))
                for name, executor in variants.items():
                    out = args.out / f"{name}-{round_index}"
                    runs[name].append(run_variant(head, executor, args.steps, out, modes))
                print(f"round {round_index}/{args.rounds} done (load {os.getloadavg()[0]:.2f})", flush=True)
        finally:
            subprocess.run(["git", "worktree", "remove", "--force", str(base)], cwd=head, check=False)
    summary = summarise(runs, modes)
    head_rev = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=head, capture_output=True, text=True)
    document = {
        "base": args.base,
        "head": head_rev.stdout.strip(),
        "rounds": args.rounds,
        "steps": args.steps,
        "modes": modes,
        "summary": summary,
    }
    document["machine"] = _common.machine_info()
    (args.out / "throughput_ab.json").write_text(json.dumps(document, indent=2))
    table = markdown(summary, args.base)
    (args.out / "throughput_ab.md").write_text(table)
    print(table)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
