"""Four env nodes in namespaces, one fear node, one learner: labels never mix robots."""

import json
from pathlib import Path

import numpy as np
import pytest
import yaml

from fear_ros.core.buffers import FearBuffers
from fear_ros.core.checkpoint import FEAR_CHECKPOINT, load_checkpoint
from fear_ros.launcher import launch
from fear_ros.records import StepEvent
from fear_ros.run_plan import RunRequest

pytestmark = pytest.mark.slow  # make test-fast skips this module

CONFIG = Path(__file__).resolve().parents[1] / "config" / "cartpole.yaml"
ROBOTS = 4


def states(buffers: dict, *names: str) -> set[tuple]:
    return {tuple(row.tolist()) for name in names for row in buffers[name]["states"].numpy()}


def test_four_robots_share_one_fear_model_with_per_robot_segments(tmp_path):
    document = yaml.safe_load(CONFIG.read_text())
    document["/**/agent_node"]["ros__parameters"].update(total_steps=1200, learning_starts=200, checkpoint_interval=0)
    config = tmp_path / "cartpole.yaml"
    config.write_text(yaml.safe_dump(document))
    summary = launch(RunRequest(str(config), str(tmp_path / "out"), robots=ROBOTS, step_log=True), progress=False)
    assert summary["steps"] == 1200 and summary["lost_records"] == 0
    radius = document["/**/fear_node"]["ros__parameters"]["fear_radius"]
    reference = FearBuffers(radius, 10**6, 10**6, (4,), "float32", "fifo", seed=0)
    logged_steps = []
    for k in range(1, ROBOTS + 1):
        lines = (tmp_path / "out" / f"env_steps_robot{k}.jsonl").read_text().splitlines()
        logged_steps.append(sum(1 for line in lines if json.loads(line)["event"] != StepEvent.RESET))
        for line in lines:
            r = json.loads(line)
            event = StepEvent(r["event"])
            reference.record(
                np.array(r["observation"], np.float32),
                r["catastrophe"],
                event == StepEvent.TERMINATED,
                event == StepEvent.TRUNCATED,
                source=k,
            )
    assert min(logged_steps) > 100, f"every robot must have stepped: {logged_steps}"
    fear = load_checkpoint(tmp_path / "out" / FEAR_CHECKPOINT)["fear"]["buffers"]
    danger, safe = states(fear, "danger", "danger_holdout"), states(fear, "safe", "safe_holdout")
    expected_danger = {tuple(s.tolist()) for s in reference.danger.contents()}
    expected_safe = {tuple(s.tolist()) for s in reference.safe.contents()}
    # Labelled robot by robot: a state is dangerous only if its own robot crashed soon after it.
    assert danger <= expected_danger and safe <= expected_safe
    assert len(danger) >= 0.9 * len(expected_danger) > 100
