"""Scale (issue 14, item 4): what ``fear-ros launch --robots N`` costs against the work it does, N = 1, 2, 4, 8.

N lockstep env nodes (``robot1`` .. ``robotN``) feed one fear node and one agent (one shared replay,
one chain of transitions per robot), each node its own process: what a user starts with
``fear-ros launch config/cartpole.yaml --robots N``. Every run learns the same number of env steps
in total (``--steps``, summed over the robots), so the rows compare the same work. Per run: the
agent's aggregate steps/s after learning starts, and per node kind its CPU seconds (summed over the N
env nodes) and peak resident memory, sampled with psutil every 0.5 s.

    python bench/scale.py --robots 1 2 4 8 --steps 6000 --out bench/results/scale --figures
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import _common  # bench/ is sys.path[0] when this file runs as a script
from throughput import ProcessSampler

_common.use_checkout()

#: The node kinds a row reports, in order.
NODE_KINDS = ("env_node", "fear_node", "agent_node")


def run_one(config: Path, robots: int, steps: int, out: Path) -> dict[str, Any]:
    """One multi-process run through the launcher; its summary and per-node-kind CPU and memory."""
    from fear_ros.ros_domain import isolate_this_process

    isolate_this_process()  # the launcher's children inherit a private domain
    command = [sys.executable, "-m", "fear_ros.cli", "launch", str(config), "--robots", str(robots)]
    command += ["--steps", str(steps), "--out", str(out), "--overwrite", "--no-progress"]
    start = time.perf_counter()
    process = subprocess.Popen(command, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    sampler = ProcessSampler(process.pid, 0.5)
    sampler.start()
    _, errors = process.communicate()
    processes = sampler.stop()
    if process.returncode != 0:
        raise RuntimeError(f"--robots {robots} exited with {process.returncode}:\n{errors[-3000:]}")
    summary = json.loads((out / "summary.json").read_text())
    nodes = {}
    for kind in NODE_KINDS:
        mine = [p for p in processes if p["process"] == kind]
        nodes[kind] = {
            "processes": len(mine),
            "cpu_s": sum(p["cpu_s"] for p in mine),
            "peak_rss_mib": max((p["peak_rss_mib"] for p in mine), default=0.0),
        }
    return {
        "robots": robots,
        "steps": summary["steps"],
        "steps_per_second": summary["steps_per_second"],
        "steps_per_second_after_learning_starts": summary["steps_per_second_after_learning_starts"],
        "lost_records": summary["lost_records"],
        "wall_s": time.perf_counter() - start,
        "nodes": nodes,
        "cpu_s_per_1000_steps": 1000 * sum(n["cpu_s"] for n in nodes.values()) / summary["steps"],
    }


def table(rows: list[dict[str, Any]]) -> str:
    header = ["robots", "steps/s (after learning starts)", "CPU s per 1,000 steps (all nodes)"]
    header += [f"{kind}: CPU s / peak RSS MiB" for kind in NODE_KINDS]
    lines = []
    for row in rows:
        cells = [str(row["robots"]), f"{row['steps_per_second_after_learning_starts']:.0f}"]
        cells.append(f"{row['cpu_s_per_1000_steps']:.2f}")
        for kind in NODE_KINDS:
            node = row["nodes"][kind]
            count = f" ({node['processes']} processes)" if node["processes"] > 1 else ""
            cells.append(f"{node['cpu_s']:.1f} / {node['peak_rss_mib']:.0f}{count}")
        lines.append(cells)
    return _common.markdown_table(header, lines)


def plot(rows: list[dict[str, Any]], path: Path) -> None:
    """Cost against work: aggregate throughput, CPU per step and memory per node kind, over N robots."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    robots = [row["robots"] for row in rows]
    fig, (ax_speed, ax_cpu, ax_rss) = plt.subplots(1, 3, figsize=(11, 3.3))
    ax_speed.plot(robots, [row["steps_per_second_after_learning_starts"] for row in rows], "o-")
    ax_speed.set(xlabel="robots (env nodes)", ylabel="aggregate env steps/s", title="throughput")
    for kind in NODE_KINDS:
        per_step = [1000 * row["nodes"][kind]["cpu_s"] / row["steps"] for row in rows]
        ax_cpu.plot(robots, per_step, "o-", label=kind)
        ax_rss.plot(robots, [row["nodes"][kind]["peak_rss_mib"] for row in rows], "o-", label=kind)
    ax_cpu.set(xlabel="robots (env nodes)", ylabel="CPU s per 1,000 steps", title="CPU per step, by node kind")
    ax_rss.set(xlabel="robots (env nodes)", ylabel="peak RSS per process (MiB)", title="memory per process")
    ax_cpu.legend(fontsize=8)
    for ax in (ax_speed, ax_cpu, ax_rss):
        ax.grid(alpha=0.3)
        ax.set_xscale("log", base=2)
        ax.set_xticks(robots, [str(n) for n in robots])
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--config", type=Path, default=_common.CONFIG_DIR / "cartpole.yaml")
    parser.add_argument("--robots", type=int, nargs="+", default=[1, 2, 4, 8])
    parser.add_argument("--steps", type=int, default=6000, help="env steps per run, over all robots")
    parser.add_argument("--out", type=Path, default=_common.RESULTS_DIR / "scale")
    parser.add_argument("--figures", action="store_true", help="also copy the plot and results to bench/figures/")
    args = parser.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    rows = []
    for robots in args.robots:
        row = run_one(args.config, robots, args.steps, args.out / f"robots{robots}")
        print(f"--robots {robots}: {row['steps_per_second_after_learning_starts']:.0f} steps/s", flush=True)
        rows.append(row)
    document = {
        "benchmark": "scale",
        "machine": _common.machine_info(),
        "command": "python bench/scale.py " + " ".join(sys.argv[1:] if argv is None else argv),
        "config": str(args.config),
        "rows": rows,
        "table": table(rows),
    }
    copies = {"results.json": "scale_results.json", "scale.png": "scale.png"} if args.figures else None
    _common.publish(args.out, document, lambda path: plot(rows, path), "scale.png", "", copies)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
