"""Plots of recorded trajectories: the danger score over time with the catastrophes marked, and calibration."""

from __future__ import annotations

import csv
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")  # files only; no display on robots or CI
import matplotlib.pyplot as plt  # noqa: E402

#: Columns of ``danger.csv``.
TIMELINE_COLUMNS = ("index", "time_s", "episode", "event", "catastrophe", "danger")


def write_timeline(rows: Sequence[dict[str, Any]], path: str | Path) -> Path:
    """One CSV row per record: index, time since the first record, episode, event, catastrophe, danger."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with path.open("w", newline="") as stream:
        writer = csv.DictWriter(stream, fieldnames=TIMELINE_COLUMNS)
        writer.writeheader()
        writer.writerows({key: row[key] for key in TIMELINE_COLUMNS} for row in rows)
    return path


def plot_danger(rows: Sequence[dict[str, Any]], path: str | Path, title: str = "danger score") -> Path:
    """Danger over time (one point per record), catastrophes as red marks, episode starts as grey lines."""
    path = Path(path)
    figure, axis = plt.subplots(figsize=(11, 3.6))
    times = [row["time_s"] for row in rows]
    axis.plot(times, [row["danger"] for row in rows], lw=0.8, color="tab:blue", label="F(s)")
    starts = [row["time_s"] for row in rows if row["event"] == "RESET"]
    for time_s in starts:
        axis.axvline(time_s, color="0.85", lw=0.6, zorder=0)
    crashes = [row for row in rows if row["catastrophe"]]
    if crashes:
        axis.scatter(
            [row["time_s"] for row in crashes], [1.02] * len(crashes), marker="v", color="tab:red", s=18,
            label=f"catastrophe ({len(crashes)})", clip_on=False,
        )  # fmt: skip
    axis.set_ylim(-0.02, 1.05)
    axis.set_xlabel("time since the first record [s]")
    axis.set_ylabel("danger F(s)")
    axis.set_title(f"{title} ({len(rows)} records, {len(starts)} episode starts in grey)")
    axis.legend(loc="upper left", fontsize=8)
    return _saved(figure, path)


def plot_reliability(evaluation: dict[str, Any], path: str | Path) -> Path:
    """Reliability diagram of held-out states: raw and at the balanced prior F was trained for."""
    path = Path(path)
    figure, axes = plt.subplots(1, 2, figsize=(9, 4))
    for axis, key, title in zip(
        axes, ("calibration", "calibration_balanced"), ("as recorded", "classes weighted 50/50"), strict=True
    ):
        bins = [b for b in evaluation[key]["bins"] if b["mean_score"] is not None]
        axis.plot([0, 1], [0, 1], ls="--", color="0.6", lw=0.8)
        axis.plot([b["mean_score"] for b in bins], [b["danger_fraction"] for b in bins], "o-", color="tab:blue")
        axis.set_xlim(0, 1)
        axis.set_ylim(0, 1)
        axis.set_xlabel("mean F(s) in bin")
        axis.set_ylabel("fraction of danger states")
        ece = evaluation[key]["expected_calibration_error"]
        axis.set_title(f"{title}: ECE {ece:.3f}", fontsize=10)
    auc = evaluation.get("roc_auc")
    figure.suptitle(
        f"held-out states: {evaluation['danger_states']} danger, {evaluation['safe_states']} safe"
        + (f", ROC AUC {auc:.3f}" if auc is not None else "")
    )
    return _saved(figure, path)


def plot_calibration(report: dict[str, Any], path: str | Path) -> Path:
    """Reliability diagram of ``fear-ros shield-threshold``: raw and prior-corrected at the base rate, and 50/50."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    figure, axes = plt.subplots(1, 2, figsize=(9, 4))
    base_rate = report.get("base_rate")
    panels = [
        (axes[0], (("raw", "raw", "tab:red"), ("prior_corrected", "prior-corrected", "tab:blue")),
         f"at the base rate {base_rate:.3g}" if base_rate is not None else "as held out"),
        (axes[1], (("balanced", "raw", "tab:red"),), "classes weighted 50/50 (the training prior)"),
    ]  # fmt: skip
    for axis, curves, title in panels:
        axis.plot([0, 1], [0, 1], ls="--", color="0.6", lw=0.8)
        for key, label, color in curves:
            if not report.get(key):
                continue
            bins = [b for b in report[key]["bins"] if b["mean_score"] is not None]
            ece = report[key]["expected_calibration_error"]
            axis.plot(
                [b["mean_score"] for b in bins], [b["danger_fraction"] for b in bins], "o-", color=color,
                label=f"{label}: ECE {ece:.3f}",
            )  # fmt: skip
        axis.set_xlim(0, 1)
        axis.set_ylim(0, 1)
        axis.set_xlabel(f"mean {report.get('model', 'F')} in bin")
        axis.set_ylabel("share of danger windows")
        axis.set_title(title, fontsize=10)
        axis.legend(loc="upper left", fontsize=8)
    axes[1].axvline(report["threshold"], color="0.3", lw=0.8, ls=":")
    figure.suptitle(
        f"{report.get('model', 'F')}: {report['danger']} danger, {report['safe']} safe held-out windows; "
        f"threshold {report['threshold']:.3f} -> recall {report['recall']:.3f}, "
        f"false alarms {report['false_alarm_rate']:.3f}",
        fontsize=10,
    )
    return _saved(figure, path)


def _saved(figure: Any, path: Path) -> Path:
    """Lay ``figure`` out, write it to ``path`` and free it (pyplot keeps every open figure)."""
    figure.tight_layout()
    figure.savefig(path, dpi=110)
    plt.close(figure)
    return path
