"""Offline fear learning: the online labelling, held-out ROC AUC on Adventure Seeker, a robot stack by config alone."""

import json
import math
from pathlib import Path

import numpy as np
import pytest
import torch
import yaml
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.typesys import Stores, get_typestore

from fear_ros.bag.offline import load_config, load_fear_model, score_states, train_fear_from_bags
from fear_ros.bag.records import read_bag
from fear_ros.bag.synthetic import rollout, write_pipeline_bag
from fear_ros.cli import main
from fear_ros.config import load_bag_input, load_experiment
from fear_ros.core.buffers import FearBuffers
from fear_ros.core.checkpoint import load_checkpoint
from fear_ros.core.fear import FearLearner
from fear_ros.records import StepEvent

CONFIG = Path(__file__).resolve().parents[1] / "config" / "adventure_seeker.yaml"


@pytest.fixture(scope="module")
def seeker_bags(tmp_path_factory):
    """Two Adventure Seeker recordings of a policy that drifts left or right (falls at both cliffs)."""
    root = tmp_path_factory.mktemp("seeker")
    config = load_experiment(CONFIG)
    logs = [rollout(config.env, 6000, seed=seed) for seed in (11, 12)]
    paths = [write_pipeline_bag(root / f"bag{i}", info, log) for i, (info, log) in enumerate(logs)]
    return paths, logs


def test_rebuilt_buffers_equal_the_online_labelling(seeker_bags, tmp_path):
    paths, logs = seeker_bags
    config = load_experiment(CONFIG)
    report = train_fear_from_bags(paths[:1], config, tmp_path, updates=10, holdout_fraction=0.0)
    assert report["held_out"] is None and report["episodes"]["held_out"] == 0
    # what fear_node builds from the live records of the same run
    online = FearBuffers(config.fear.fear_radius, 10**5, 10**5, (1,), "float32", "fifo", seed=0)
    for record in logs[0][1]:
        event = record["event"]
        online.record(
            record["observation"], record["catastrophe"], event == StepEvent.TERMINATED, event == StepEvent.TRUNCATED
        )
    fear = load_checkpoint(tmp_path / "fear.pt")["fear"]["buffers"]
    assert np.array_equal(fear["danger"]["states"].numpy(), online.danger.contents())
    assert np.array_equal(fear["safe"]["states"].numpy(), online.safe.contents())
    assert report["labels"]["train"]["catastrophes"] == online.counts.catastrophes > 10


@pytest.mark.slow
def test_adventure_seeker_held_out_roc_auc_and_a_checkpoint_fear_node_loads(seeker_bags, tmp_path):
    paths, _ = seeker_bags
    config = load_experiment(CONFIG)
    report = train_fear_from_bags(paths, config, tmp_path, updates=3000, holdout_fraction=0.2)
    held = report["held_out"]
    assert report["episodes"]["held_out"] >= 5 and held["danger_states"] > 30
    assert held["roc_auc"] >= 0.95, held["roc_auc"]
    assert held["balanced_accuracy"] > 0.85
    assert 0 <= held["calibration"]["expected_calibration_error"] <= 1
    assert (tmp_path / "reliability.png").stat().st_size > 0
    assert json.loads((tmp_path / "report.json").read_text())["held_out"]["roc_auc"] == held["roc_auc"]
    # fear_node's start: FearLearner from its own config, then load_state_dict of the checkpoint
    payload = load_checkpoint(tmp_path / "fear.pt")
    assert payload["format"] == "fear_ros.fear/1"
    learner = FearLearner(config.common, config.fear, (1,), "float32", device=torch.device("cpu"))
    learner.load_state_dict(payload["fear"])
    assert len(learner.buffers.danger) == report["buffers"]["danger"] and learner.updates == 3000
    assert learner.holdout_accuracy() is not None  # held-out states travel with the checkpoint
    states = np.linspace(0, 1, 11, dtype=np.float32)[:, None]
    model = load_fear_model(tmp_path / "fear.pt", (1,), "float32")
    assert np.allclose(score_states(model, states), score_states(learner.model, states))
    assert score_states(model, states)[[0, -1]].min() > score_states(model, states)[5]  # cliffs beat the middle


# -- a robot stack recorded by someone else: its own topics, LaserScan and a bumper Bool -------------------------

TYPESTORE = get_typestore(Stores.ROS2_JAZZY)


def corridor_bag(path: Path, seconds: float, seed: int) -> Path:
    """A robot driving in a 2 m corridor: /robot/scan (16 beams, 10 Hz), /robot/bumper (20 Hz), written by rosbags."""
    types = TYPESTORE.types
    rng = np.random.default_rng(seed)
    angles = np.linspace(-math.pi, math.pi, 16, endpoint=False)
    x, velocity, crashed_until = 1.0, 0.0, -1.0
    with Writer(path, version=9, storage_plugin=StoragePlugin.MCAP) as writer:
        scan = writer.add_connection("/robot/scan", "sensor_msgs/msg/LaserScan", typestore=TYPESTORE)
        bumper = writer.add_connection("/robot/bumper", "std_msgs/msg/Bool", typestore=TYPESTORE)
        for tick in range(int(seconds * 20)):
            now = tick / 20
            stamp = int(1e9 * (1000 + now))
            touching = now < crashed_until
            if tick % 2 == 0 and not touching:  # the robot drives and scans at 10 Hz
                if rng.random() < 0.05:
                    velocity = rng.choice([-0.04, -0.02, 0.02, 0.04])
                x += velocity + rng.normal(0, 0.01)
                cos = np.cos(angles)
                with np.errstate(divide="ignore"):
                    ranges = np.where(cos > 0, (2.0 - x) / cos, x / -cos).astype(np.float32)
                ranges[ranges > 3.5] = np.inf
                header = types["std_msgs/msg/Header"](
                    stamp=types["builtin_interfaces/msg/Time"](sec=1000 + int(now), nanosec=0), frame_id="laser"
                )
                msg = types["sensor_msgs/msg/LaserScan"](
                    header=header, angle_min=-math.pi, angle_max=math.pi, angle_increment=2 * math.pi / 16,
                    time_increment=0.0, scan_time=0.1, range_min=0.05, range_max=3.5, ranges=ranges,
                    intensities=np.zeros(0, np.float32),
                )  # fmt: skip
                writer.write(scan, stamp, TYPESTORE.serialize_cdr(msg, "sensor_msgs/msg/LaserScan"))
                if not 0.15 < x < 1.85:  # hit a wall: stuck for a second, then put back somewhere
                    crashed_until, x, velocity = now + 1.0, rng.uniform(0.6, 1.4), 0.0
                    touching = True
            writer.write(
                bumper,
                stamp + 1,
                TYPESTORE.serialize_cdr(types["std_msgs/msg/Bool"](data=touching), "std_msgs/msg/Bool"),
            )
    return path


@pytest.mark.slow
def test_a_robot_stack_bag_is_learnable_by_configuration_alone(tmp_path):
    bag = corridor_bag(tmp_path / "corridor", seconds=400, seed=3)
    document = yaml.safe_load(CONFIG.read_text())
    for section in ("/**/env_node", "/**/agent_node"):
        document.pop(section)
    document["/**/fear_node"]["ros__parameters"]["fear_radius"] = 10
    document["bag_input"] = {
        "observation_topic": "/robot/scan",
        "observation_options": {"num_beams": 8},  # as a state_topics part of the real-time robot interface
        "catastrophe_topic": "/robot/bumper",
    }
    config_path = tmp_path / "corridor.yaml"
    config_path.write_text(yaml.safe_dump(document))
    assert load_config(config_path).fear.fear_radius == 10
    out = tmp_path / "out"
    code = main(["fear-from-bag", str(bag), "--config", str(config_path), "-o", str(out), "--updates", "1500"])
    assert code == 0
    report = json.loads((out / "report.json").read_text())
    assert report["bags"][0]["pairing"] == "timestamp" and report["observation_shape"] == [8]
    assert report["bags"][0]["catastrophes"] >= 20
    assert report["held_out"]["roc_auc"] > 0.9, report["held_out"]["roc_auc"]
    print("corridor held-out ROC AUC", report["held_out"]["roc_auc"], report["episodes"])
    recording = read_bag(bag, load_bag_input(config_path))
    assert all(r.observation.max() <= 1.0 for r in recording.records)  # sector minima / range_max
