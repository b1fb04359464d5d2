"""`fear-ros shield-threshold` and offline F(s, u): from a bag with cmd_vel, and from an in-process fear.pt."""

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest
import torch
import yaml
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.typesys import Stores, get_typestore

from fear_ros.bag.bag_commands import executed_commands, read_commands
from fear_ros.bag.records import read_bag
from fear_ros.bag.threshold import load_learners, threshold_from_checkpoint
from fear_ros.cli import main
from fear_ros.config import BagInput, load_experiment
from fear_ros.core.checkpoint import COMMAND_FEAR_KEY, load_checkpoint
from fear_ros.core.command_fear import CommandEncoding
from fear_ros.core.trainer import Trainer

CONFIG_DIR = Path(__file__).resolve().parents[1] / "config"
TYPESTORE = get_typestore(Stores.ROS2_JAZZY)
SPEED = 0.05  # m per tick


@pytest.fixture(autouse=True)
def one_torch_thread():
    previous = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(previous)


def corridor_bag(path: Path, ticks: int, seed: int) -> Path:
    """A robot in a 1 m corridor driven by a controller that ignores the walls: /robot/state [x] at 10 Hz,
    /robot/cmd_vel (Twist, 1 ms after each state: forward or back at 0.5 m/s, kept with p = 0.8) and
    /robot/bumper (True when it hits either wall, then it is put back in the middle)."""
    types = TYPESTORE.types
    rng = np.random.default_rng(seed)
    x, speed = 0.5, SPEED
    with Writer(path, version=9, storage_plugin=StoragePlugin.MCAP) as writer:
        state = writer.add_connection("/robot/state", "std_msgs/msg/Float32MultiArray", typestore=TYPESTORE)
        cmd = writer.add_connection("/robot/cmd_vel", "geometry_msgs/msg/Twist", typestore=TYPESTORE)
        bumper = writer.add_connection("/robot/bumper", "std_msgs/msg/Bool", typestore=TYPESTORE)
        layout = types["std_msgs/msg/MultiArrayLayout"](
            dim=[types["std_msgs/msg/MultiArrayDimension"](label="x", size=1, stride=1)], data_offset=0
        )
        for tick in range(ticks):
            stamp = int(1e9 * 1000) + tick * 100_000_000
            message = types["std_msgs/msg/Float32MultiArray"](layout=layout, data=np.array([x], np.float32))
            writer.write(state, stamp, TYPESTORE.serialize_cdr(message, "std_msgs/msg/Float32MultiArray"))
            if rng.random() > 0.8:
                speed = -speed
            twist = types["geometry_msgs/msg/Twist"](
                linear=types["geometry_msgs/msg/Vector3"](x=speed * 10, y=0.0, z=0.0),
                angular=types["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=0.0),
            )
            writer.write(cmd, stamp + 1_000_000, TYPESTORE.serialize_cdr(twist, "geometry_msgs/msg/Twist"))
            x += speed + rng.normal(0, 0.005)
            crashed = not 0.0 < x < 1.0
            if crashed:
                x, speed = rng.uniform(0.3, 0.7), SPEED * rng.choice([-1, 1])
            flag = types["std_msgs/msg/Bool"](data=bool(crashed))
            writer.write(bumper, stamp + 50_000_000, TYPESTORE.serialize_cdr(flag, "std_msgs/msg/Bool"))
    return path


def corridor_config(path: Path) -> Path:
    document = yaml.safe_load((CONFIG_DIR / "adventure_seeker.yaml").read_text())
    for section in ("/**/env_node", "/**/agent_node"):
        document.pop(section)
    fear = document["/**/fear_node"]["ros__parameters"]
    fear.update(fear_radius=3, command_max_linear_x=0.5, command_max_angular_z=1.0)
    document["bag_input"] = {
        "observation_topic": "/robot/state",
        "catastrophe_topic": "/robot/bumper",
        "command_topic": "/robot/cmd_vel",
    }
    path.write_text(yaml.safe_dump(document))
    return path


def test_the_command_of_a_state_is_the_last_one_before_the_next_state(tmp_path):
    bag = corridor_bag(tmp_path / "bag", ticks=40, seed=0)
    recording = read_bag(bag, BagInput(observation_topic="/robot/state", catastrophe_topic="/robot/bumper"))
    commands = read_commands(recording, "/robot/cmd_vel")
    assert commands.msgtype == "geometry_msgs/msg/Twist" and len(commands.items) == 40
    episode = recording.episodes()[0]
    executed = executed_commands(episode, commands, "twist")
    # Record i's state was logged at tick i; its command 1 ms later is the last one before record i+1.
    first_command = {stamp: value for stamp, value in commands.items}[episode[0].stamp_ns + 1_000_000]
    assert np.array_equal(executed[0], first_command)
    assert len(executed) == len(episode) - 1
    assert read_commands(recording, "/robot/missing") is None


def test_fear_from_bag_learns_f_s_u_and_shield_threshold_reads_it(tmp_path, capsys):
    bag = corridor_bag(tmp_path / "bag", ticks=6000, seed=1)
    config = corridor_config(tmp_path / "corridor.yaml")
    out = tmp_path / "out"
    assert main(["fear-from-bag", str(bag), "--config", str(config), "-o", str(out), "--updates", "2000"]) == 0
    report = json.loads((out / "report.json").read_text())
    command_report = report["command_fear"]
    assert command_report["encoding"] == {"kind": "twist", "max_linear_x": 0.5, "max_angular_z": 1.0}
    assert command_report["labels"]["train"]["catastrophes"] >= 50
    assert command_report["held_out"]["roc_auc"] > report["held_out"]["roc_auc"] - 0.02
    assert command_report["held_out"]["roc_auc"] > 0.9, command_report["held_out"]["roc_auc"]
    assert COMMAND_FEAR_KEY in load_checkpoint(out / "fear.pt")

    # At the same position next to the wall at 1, forward is dangerous and backing off is not.
    _, _, command = load_learners(out / "fear.pt")
    assert command.encoding == CommandEncoding.twist(0.5, 1.0)
    forward, back = command.model.score_candidates(np.array([0.93]), np.array([[0.5, 0.0], [-0.5, 0.0]]))
    assert forward - back > 0.4, (forward, back)

    capsys.readouterr()
    plot = tmp_path / "reliability.png"
    code = main(["shield-threshold", "--fear", str(out / "fear.pt"), "--recall", "0.9", "--plot", str(plot)])
    printed = capsys.readouterr().out
    assert code == 0 and "model: F(s, u)" in printed and "false-alarm rate" in printed
    assert plot.stat().st_size > 10_000
    result = threshold_from_checkpoint(out / "fear.pt", 0.9)
    assert result["recall"] >= 0.9 and 0.0 < result["threshold"] < 1.0
    assert result["false_alarm_rate"] < 0.5
    assert result["prior_corrected"]["expected_calibration_error"] < result["raw"]["expected_calibration_error"]
    print("corridor F(s, u):", {k: result[k] for k in ("threshold", "recall", "false_alarm_rate", "base_rate")})

    # The same model on a fresh recording of the same robot, and F(s) alone on request.
    other = corridor_bag(tmp_path / "other", ticks=2000, seed=2)
    json_path = tmp_path / "report.json"
    args = ["shield-threshold", "--fear", str(out / "fear.pt"), "--bag", str(other), "--config", str(config)]
    assert main([*args, "--recall", "0.9", "--json", str(json_path)]) == 0
    fresh = json.loads(json_path.read_text())
    assert fresh["model"] == "F(s, u)" and fresh["recall"] >= 0.9 and fresh["danger"] > 100
    assert main([*args, "--model", "state", "--json", str(json_path)]) == 0
    assert json.loads(json_path.read_text())["model"] == "F(s)"


@pytest.mark.slow
def test_shield_threshold_on_an_in_process_run(tmp_path, capsys):
    config = load_experiment(CONFIG_DIR / "cartpole.yaml")
    config = dataclasses.replace(
        config,
        fear=dataclasses.replace(config.fear, command_fear=True, holdout_fraction=0.2),
        agent=dataclasses.replace(config.agent, total_steps=3000, learning_starts=500, checkpoint_interval=0),
    )
    Trainer(config, tmp_path / "run").run(progress=False)
    capsys.readouterr()
    assert main(["shield-threshold", "--fear", str(tmp_path / "run" / "fear.pt"), "--recall", "0.8"]) == 0
    printed = capsys.readouterr().out
    assert "model: F(s, u)" in printed
    result = threshold_from_checkpoint(tmp_path / "run" / "fear.pt", 0.8)
    assert result["danger"] > 20 and result["recall"] >= 0.8
    assert result["encoding"] == {"kind": "discrete", "num_actions": 2}
    # F(s) of the same file, and the base rate from the labels (CartPole's k_r = 20 of ~20-step episodes early on).
    state = threshold_from_checkpoint(tmp_path / "run" / "fear.pt", 0.8, model="state")
    assert state["model"] == "F(s)" and 0.0 < state["base_rate"] < 1.0


def test_clear_errors(tmp_path, capsys):
    assert main(["shield-threshold"]) == 2
    assert "--fear" in capsys.readouterr().err
    assert main(["shield-threshold", "--fear", str(tmp_path / "missing.pt")]) == 1
    assert "no checkpoint" in capsys.readouterr().err
    assert main(["shield-threshold", "--fear", "x.pt", "--recall", "1.5"]) == 2
    config = load_experiment(CONFIG_DIR / "adventure_seeker.yaml")
    config = dataclasses.replace(
        config, agent=dataclasses.replace(config.agent, total_steps=300, learning_starts=100, checkpoint_interval=0)
    )
    Trainer(config, tmp_path / "run").run(progress=False)
    capsys.readouterr()
    assert main(["shield-threshold", "--fear", str(tmp_path / "run" / "fear.pt"), "--model", "command"]) == 2
    assert "command_fear off" in capsys.readouterr().err
