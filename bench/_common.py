"""Helpers shared by the benchmark scripts: import path, machine description, statistics, markdown tables.

Every script in ``bench/`` is run as ``python bench/<name>.py`` from any directory. The checkout
root is put on ``sys.path`` and on ``PYTHONPATH``, so the scripts, the processes they start
(seed workers, ROS nodes spawned by the launcher) all import the working tree's ``fear_ros``
without an install step.
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import platform
import shutil
import subprocess
import sys
import time
import warnings
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

#: The checkout root (the folder that holds ``fear_ros/`` and ``bench/``).
REPO_ROOT = Path(__file__).resolve().parents[1]
#: The experiment parameter files.
CONFIG_DIR = REPO_ROOT / "config"
#: Default home of everything a benchmark writes (git-ignored, see bench/.gitignore).
RESULTS_DIR = REPO_ROOT / "bench" / "results"
#: Commit-worthy copies of the plots and result tables.
FIGURES_DIR = REPO_ROOT / "bench" / "figures"


def use_checkout() -> None:
    """Make this process and its children import ``fear_ros`` from this checkout."""
    root = str(REPO_ROOT)
    if root not in sys.path:
        sys.path.insert(0, root)
    parts = [p for p in os.environ.get("PYTHONPATH", "").split(os.pathsep) if p]
    if root not in parts:
        os.environ["PYTHONPATH"] = os.pathsep.join([root, *parts])


def seeded_parser(doc: str | None, *lengths: tuple[str, int, str]) -> argparse.ArgumentParser:
    """A seeded bench script's parser: its docstring as the description (layout kept), its run lengths
    (``(flag, default, help)``, whole numbers) and ``--seeds`` (default 0 1 2), in that order."""
    parser = argparse.ArgumentParser(description=doc, formatter_class=argparse.RawDescriptionHelpFormatter)
    for flag, default, text in lengths:
        parser.add_argument(flag, type=int, default=default, help=text)
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    return parser


def run_composed_plan(plan: Any, monitor: Callable[[dict], Any], what: str) -> tuple[dict[str, Any], Any, float]:
    """Write ``plan``'s files and run it in one process (``fear-ros launch --composed``), ``monitor(nodes)``
    called between callbacks (``stop_when``). Returns the nodes built, the monitor and the wall time (s);
    a failed run raises ``RuntimeError("<what> exited with <code>")``."""
    from fear_ros.nodes.node_main import run_composed

    plan.write()
    nodes: dict[str, Any] = {}
    watcher = monitor(nodes)
    started = time.monotonic()
    code, _ = run_composed(plan, "fear_ros", stop_when=watcher, built=nodes)
    wall_s = time.monotonic() - started
    if code:
        raise RuntimeError(f"{what} exited with {code}")
    return nodes, watcher, wall_s


def write_timed_config(config_path: Path, steps: int, learning_starts: int | None, out: Path) -> tuple[Any, Path]:
    """The experiment at ``config_path`` for a timed run: ``steps`` env steps, no checkpoints and, if given,
    ``learning_starts``; validated and written to ``out/config.yaml``. Returns it and that file's path."""
    import dataclasses

    from fear_ros.config import experiment_to_dict, load_experiment, validate, write_parameter_file

    config = load_experiment(config_path)
    changes: dict[str, Any] = {"total_steps": steps, "checkpoint_interval": 0}
    if learning_starts is not None:
        changes["learning_starts"] = learning_starts
    config = dataclasses.replace(config, agent=dataclasses.replace(config.agent, **changes))
    validate(config)
    out.mkdir(parents=True, exist_ok=True)
    path = out / "config.yaml"
    write_parameter_file(experiment_to_dict(config), path)
    return config, path


def copy_figures(out: Path, names: Mapping[str, str], figures: Path | None = FIGURES_DIR) -> None:
    """Copy each file ``out/<file>`` of ``names`` to ``figures/<name>`` (the folder made if missing; None: none)."""
    if figures is None:
        return
    figures.mkdir(parents=True, exist_ok=True)
    for file, name in names.items():
        shutil.copy2(out / file, figures / name)


def publish(
    out: Path,
    document: dict[str, Any],
    plot: Callable[[Path], None],
    figure: str,
    verdict: str,
    copies: Mapping[str, str] | None = None,
) -> None:
    """The end of a run: ``out/results.json`` (``document``, its ``table`` the markdown table), ``plot`` drawn to
    ``out/<figure>``, the table and ``verdict`` printed; with ``copies``, those files copied to bench/figures."""
    (out / "results.json").write_text(json.dumps(document, indent=2))
    plot(out / figure)
    print(document["table"])
    print(verdict)
    if copies is not None:
        copy_figures(out, copies)


def print_targets(targets: Mapping[str, Mapping[str, Any]], prefix: str = "") -> None:
    """One line per target of an ``evaluate_targets`` result: what it asks, the value measured, met or not."""
    for name, target in targets.items():
        print(f"target {prefix}{name}: {target['target']}, value {target['value']}, met: {target['met']}")


def machine_info() -> dict[str, Any]:
    """Date, CPU model, core count and software versions, for every results.json."""
    model = platform.processor() or "unknown"
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                model = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    info: dict[str, Any] = {
        "date_utc": datetime.datetime.now(datetime.UTC).strftime("%Y-%m-%d %H:%M:%S UTC"),
        "cpu_model": model,
        "nproc": os.cpu_count(),
        "python": platform.python_version(),
        "platform": platform.platform(),
    }
    try:
        import torch

        info["torch"] = torch.__version__
        info["cuda"] = torch.cuda.get_device_name(0) if torch.cuda.is_available() else None
    except ImportError:  # pragma: no cover - torch is a hard dependency of fear_ros
        info["torch"] = None
    try:
        commit = subprocess.run(
            ["git", "-C", str(REPO_ROOT), "rev-parse", "--short", "HEAD"],
            capture_output=True,
            text=True,
            timeout=10,
            check=False,
        )
        dirty = subprocess.run(
            ["git", "-C", str(REPO_ROOT), "status", "--porcelain", "--", "fear_ros"],
            capture_output=True,
            text=True,
            timeout=10,
            check=False,
        )
        info["git_commit"] = commit.stdout.strip() + ("+dirty(fear_ros)" if dirty.stdout.strip() else "")
    except (OSError, subprocess.TimeoutExpired):
        info["git_commit"] = None
    return info


def mean_std(values: Sequence[float | None]) -> dict[str, float | int | None]:
    """Mean and sample standard deviation (ddof 1; 0 for a single value) of the non-missing values."""
    kept = np.array([v for v in values if v is not None], dtype=float)
    if kept.size == 0:
        return {"mean": None, "std": None, "n": 0}
    std = float(kept.std(ddof=1)) if kept.size > 1 else 0.0
    return {"mean": float(kept.mean()), "std": std, "n": int(kept.size)}


def format_mean_std(stat: dict[str, Any], digits: int = 1) -> str:
    """``12.3 ± 4.5`` (or ``n/a``) for a :func:`mean_std` result."""
    if stat.get("mean") is None:
        return "n/a"
    return f"{stat['mean']:.{digits}f} ± {stat['std']:.{digits}f}"


def markdown_table(header: Sequence[str], rows: Sequence[Sequence[Any]]) -> str:
    """A GitHub-flavoured markdown table."""
    lines = ["| " + " | ".join(str(h) for h in header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    lines += ["| " + " | ".join(str(c) for c in row) + " |" for row in rows]
    return "\n".join(lines)


def band_plot(ax: Any, grid: np.ndarray, curves: np.ndarray, label: str, color: str | None = None) -> None:
    """Mean line and a ±1 std band over runs (rows of ``curves``), the paper's Fig. 3 style."""
    with warnings.catch_warnings():  # all-NaN columns (no episode finished yet) are expected
        warnings.simplefilter("ignore", RuntimeWarning)
        mean = np.nanmean(curves, axis=0)
        std = np.nanstd(curves, axis=0)
    (line,) = ax.plot(grid, mean, label=label, color=color, linewidth=1.6)
    ax.fill_between(grid, mean - std, mean + std, color=line.get_color(), alpha=0.2, linewidth=0)


def steps_axis(ax: Any) -> None:
    """Label an env-step x axis compactly (``20k`` rather than ``20000``)."""
    from matplotlib.ticker import FuncFormatter

    ax.xaxis.set_major_formatter(FuncFormatter(lambda x, _: f"{x / 1000:g}k" if x else "0"))
