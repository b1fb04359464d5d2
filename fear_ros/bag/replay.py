"""Evaluate a fear model on a recorded trajectory: score every recorded state, write danger.csv and danger.png."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from fear_ros.bag.offline import load_fear_model, score_states
from fear_ros.bag.plots import plot_danger, write_timeline
from fear_ros.bag.records import BagInput, read_bag
from fear_ros.records import StepRecord


def timeline(records: Sequence[StepRecord], scores: Sequence[float]) -> list[dict[str, Any]]:
    """One row per record (see ``fear_ros.bag.plots.TIMELINE_COLUMNS``); episodes are numbered from 0."""
    if len(records) != len(scores):
        raise ValueError(f"{len(records)} records but {len(scores)} danger scores")
    rows = []
    first = records[0].stamp_ns if records else 0
    episode = -1
    previous_ended = True
    for record, score in zip(records, scores, strict=True):
        if previous_ended or record.event.name == "RESET":
            episode += 1
        previous_ended = record.event.ends_episode
        rows.append(
            {
                "index": record.index,
                "time_s": round((record.stamp_ns - first) / 1e9, 9),
                "episode": episode,
                "event": record.event.name,
                "catastrophe": int(record.catastrophe),
                "danger": float(score),
            }
        )
    return rows


def score_bag(
    bag: str | Path, checkpoint: str | Path, output_dir: str | Path, bag_input: BagInput | None = None
) -> dict[str, Any]:
    """Score a bag's states with the fear model of ``checkpoint``; write danger.csv and danger.png."""
    recording = read_bag(bag, bag_input)
    model = load_fear_model(checkpoint, recording.observation_shape, recording.observation_dtype)
    states = np.stack([np.asarray(r.observation) for r in recording.records]) if recording.records else np.zeros(0)
    rows = timeline(recording.records, score_states(model, states))
    output_dir = Path(output_dir)
    csv_path = write_timeline(rows, output_dir / "danger.csv")
    png_path = plot_danger(rows, output_dir / "danger.png", title=f"{Path(bag).name}: F from {Path(checkpoint).name}")
    return {"records": len(rows), "catastrophes": recording.catastrophes, "csv": str(csv_path), "plot": str(png_path)}
