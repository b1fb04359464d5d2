"""fear_node + agent_node against robot_sim_node through config/robot_sim.yaml alone (composed, sim time)."""

import json
from pathlib import Path

import yaml

from fear_ros.core.checkpoint import FEAR_CHECKPOINT, load_checkpoint
from fear_ros.nodes.node_main import run_nodes

CONFIG = Path(__file__).resolve().parents[1] / "config" / "robot_sim.yaml"


def test_robot_stack_by_configuration_only(tmp_path):
    from fear_ros.nodes.agent_node import AgentNode
    from fear_ros.nodes.fear_node import FearNode
    from fear_ros.nodes.robot_sim_node import RobotSimNode

    document = yaml.safe_load(CONFIG.read_text())
    document["/**/robot_sim_node"]["ros__parameters"]["real_time_factor"] = 10.0
    document["/**/fear_node"]["ros__parameters"]["output_dir"] = str(tmp_path)
    document["/**/agent_node"]["ros__parameters"].update(
        total_steps=600, learning_starts=100, output_dir=str(tmp_path), checkpoint_interval=0
    )
    params = tmp_path / "params.yaml"
    params.write_text(yaml.safe_dump(document))
    code = run_nodes([RobotSimNode, FearNode, AgentNode], ["test", "--ros-args", "--params-file", str(params)])
    assert code == 0
    summary = json.loads((tmp_path / "summary.json").read_text())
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
