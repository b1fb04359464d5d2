"""recorder_node: a real pipeline run recorded and read back exactly; SIGINT/SIGTERM leave a complete bag."""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import rclpy
import yaml
from rosbags.highlevel import AnyReader
from rosbags.typesys import Stores, get_typestore
from std_msgs.msg import Float32

from fear_ros.bag.records import read_bag
from fear_ros.core.checkpoint import FEAR_CHECKPOINT, load_checkpoint
from fear_ros.launcher import launch
from fear_ros.qos import STEP_QOS
from fear_ros.run_plan import RunRequest

CONFIG = Path(__file__).resolve().parents[1] / "config" / "adventure_seeker.yaml"
TYPESTORE = get_typestore(Stores.ROS2_JAZZY)


def messages_by_topic(bag: Path) -> dict[str, list]:
    """Every message of the bag decoded by rosbags (not rclpy), per topic in bag order."""
    found: dict[str, list] = {}
    with AnyReader([bag], default_typestore=TYPESTORE) as reader:
        for connection, _, raw in reader.messages():
            found.setdefault(connection.topic, []).append(reader.deserialize(raw, connection.msgtype))
    return found


def test_recorded_pipeline_run_reads_back_message_for_message(tmp_path):
    document = yaml.safe_load(CONFIG.read_text())
    document["/**/env_node"]["ros__parameters"]["max_episode_steps"] = 40  # many short episodes
    config = tmp_path / "seeker.yaml"
    config.write_text(yaml.safe_dump(document))
    bag = tmp_path / "bag"
    summary = launch(
        RunRequest(str(config), str(tmp_path / "run"), steps=300, composed=True, step_log=True, record=str(bag)),
        progress=False,
    )
    assert summary["steps"] == 300 and summary["bag"] == str(bag)
    log = [json.loads(line) for line in (tmp_path / "run" / "env_steps.jsonl").read_text().splitlines()]
    assert sum(entry["event"] == 1 for entry in log) >= 7  # resets of the short episodes
    found = messages_by_topic(bag)
    assert len(found["/observation"]) == len(found["/reward"]) == len(found["/catastrophe"]) == len(log)
    assert len(found["/episode_event"]) == len(log)
    for entry, obs, reward, flag, event in zip(
        log, found["/observation"], found["/reward"], found["/catastrophe"], found["/episode_event"], strict=True
    ):
        assert np.array_equal(obs.data, np.asarray(entry["observation"], np.float32))
        assert reward.data == np.float32(entry["reward"]) and flag.data == entry["catastrophe"]
        assert event.data == entry["event"]
    info = json.loads(found["/env_info"][0].data)
    assert len(found["/env_info"]) == 1 and info["observation_shape"] == [1]
    assert len(found["/action"]) == summary["steps"]  # one action per env step, none lost or doubled
    # fear_node publishes one danger score per record it took in; the run ends when the agent is done, so
    # it may not have taken the last record or two. Its checkpoint says how many non-reset ones it took.
    scored = len(found["/danger"])
    fear_steps = load_checkpoint(tmp_path / "run" / FEAR_CHECKPOINT)["step"]
    assert len(log) - 2 <= scored <= len(log)
    assert fear_steps == sum(entry["event"] != 1 for entry in log[:scored])
    assert all(0.0 <= d.data <= 1.0 for d in found["/danger"])
    assert "/fear_model" not in found and len(found["/diagnostics"]) >= 1
    # the sequence numbers in the bag pair the records exactly as the live subscribers did
    recording = read_bag(bag)
    assert recording.pairing == "sequence" and recording.stats.lost_records == 0
    assert [r.index for r in recording.records] == [entry["index"] for entry in log]
    assert all(
        float(r.observation[0]) == np.float32(e["observation"][0]) for r, e in zip(recording.records, log, strict=True)
    )


@pytest.mark.slow
@pytest.mark.parametrize("stop_signal", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
def test_signal_mid_run_leaves_a_bag_anyreader_reads_to_the_end(tmp_path, processes, stop_signal):
    bag = tmp_path / "bag"
    recorder = processes(
        [sys.executable, "-m", "fear_ros.cli", "record", str(bag), "--topics", "reward"],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        env=dict(os.environ),
    )
    rclpy.init()
    node = rclpy.create_node("bag_test_publisher")
    try:
        publisher = node.create_publisher(Float32, "reward", STEP_QOS)
        deadline = time.monotonic() + 60
        while publisher.get_subscription_count() < 1 and time.monotonic() < deadline:
            rclpy.spin_once(node, timeout_sec=0.1)
        assert publisher.get_subscription_count() == 1, "the recorder never subscribed"
        sent, signalled = 0, False
        started = time.monotonic()
        while time.monotonic() - started < 2.0:  # about 1 kHz; the signal lands mid-stream
            publisher.publish(Float32(data=float(sent)))
            sent += 1
            if not signalled and time.monotonic() - started > 1.0:
                recorder.send_signal(stop_signal)
                signalled = True
            rclpy.spin_once(node, timeout_sec=0.001)
        code = recorder.wait(timeout=20)
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
    assert code == 0, recorder.stderr.read().decode()
    values = [msg.data for msg in messages_by_topic(bag)["/reward"]]
    metadata = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert metadata["message_count"] == len(values) >= 100
    assert values == [float(i) for i in range(len(values))]  # a prefix of what was sent: in order, no holes
    assert not [p for p in bag.iterdir() if p.is_dir()]  # no half-written split left behind
