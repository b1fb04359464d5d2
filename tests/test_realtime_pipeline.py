"""robot_sim_node, fear_node and agent_node from config/robot_sim.yaml alone, as ``fear-ros launch --composed``."""

from pathlib import Path

import pytest

from fear_ros.core.checkpoint import FEAR_CHECKPOINT, load_checkpoint
from fear_ros.launcher import launch
from fear_ros.run_plan import RunRequest

pytestmark = pytest.mark.slow  # make test-fast skips this module

CONFIG = Path(__file__).resolve().parents[1] / "config" / "robot_sim.yaml"


def test_robot_stack_by_configuration_only(tmp_path):
    parameters = {
        "robot_sim_node": {"real_time_factor": 10.0},
        "agent_node": {"learning_starts": 100, "checkpoint_interval": 0},
    }
    summary = launch(
        RunRequest(str(CONFIG), str(tmp_path), steps=600, composed=True, parameters=parameters), progress=False
    )
    assert summary["steps"] == 600 and summary["q_updates"] == 501
    assert summary["tick_catastrophes"] >= 3, "a random policy in a small room collides"
    # every collision the agent saw reached the fear node as a labelled catastrophe
    checkpoint = load_checkpoint(tmp_path / FEAR_CHECKPOINT)
    fear = checkpoint["fear"]["buffers"]
    assert fear["counts"]["catastrophes"] >= summary["catastrophes"] >= 3
    # ... down to the last tick: each transition's record is a fear step, and the stop drains them
    # (before, the run ended with the final tick's record still on its way: fear.pt said 599)
    assert checkpoint["step"] >= summary["steps"]
    assert fear["danger"]["size"] > 0 and fear["safe"]["size"] > 0
    assert fear["danger"]["states"].shape[1] == 30  # 24 laser sectors + 6 odometry fields
