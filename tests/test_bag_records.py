"""Reading bags back into records: exact pairing by sequence numbers or order, timestamp pairing for other stacks."""

import numpy as np
import pytest
from std_msgs.msg import Bool, Float32MultiArray

from fear_ros.bag.adapters import serialize
from fear_ros.bag.records import read_bag, resolve_topic
from fear_ros.bag.storage import BagError, BagWriter
from fear_ros.bag.synthetic import rollout, write_pipeline_bag
from fear_ros.config import BagInput, ConfigError, EnvConfig, bag_input_from_dict
from fear_ros.records import EnvInfo, StepEvent
from msg_adapters.arrays import from_array
from msg_adapters.env_info import env_info_to_msg
from msg_adapters.observation import observation_to_msg
from msg_adapters.scalars import event_to_msg, flag_to_msg, reward_to_msg

TOPICS = {
    "observation": ("/observation", "std_msgs/msg/Float32MultiArray"),
    "reward": ("/reward", "std_msgs/msg/Float32"),
    "catastrophe": ("/catastrophe", "std_msgs/msg/Bool"),
    "event": ("/episode_event", "std_msgs/msg/UInt8"),
}


def cartpole_log(steps: int = 120):
    """Short CartPole episodes under random actions: many resets, terminations and catastrophes."""
    return rollout(EnvConfig(env_id="CartPole-v0"), steps, seed=1)


def write_recording(path, info, log, lost=(), first=1, numbers=True, shuffle_seed=0):
    """The pipeline topics as a recorder saw them: ``lost`` (index, part) pairs missing, from record ``first`` on.

    Within a topic the bag keeps order; across topics the receive times are shuffled by up to 3 records.
    """
    rng = np.random.default_rng(shuffle_seed)
    with BagWriter(path) as bag:
        bag.add_topic("/env_info", "std_msgs/msg/String")
        bag.write("/env_info", 0, serialize(env_info_to_msg(info)), 1 if numbers else None)
        for topic, msgtype in TOPICS.values():
            bag.add_topic(topic, msgtype)
        for index, record in enumerate(log, start=1):
            if index < first:
                continue
            messages = {
                "observation": observation_to_msg(record["observation"]),
                "reward": reward_to_msg(record["reward"]),
                "catastrophe": flag_to_msg(record["catastrophe"]),
                "event": event_to_msg(int(record["event"])),
            }
            for part, (topic, _) in TOPICS.items():
                if (index, part) in lost:
                    continue
                stamp = index * 1000 + int(rng.integers(0, 3000))
                bag.write(topic, stamp, serialize(messages[part]), index if numbers else None)
    return path


def assert_records_match(records, log, indices):
    assert [r.index for r in records] == indices
    for record in records:
        expected = log[record.index - 1]
        assert np.array_equal(record.observation, expected["observation"])
        assert record.reward == pytest.approx(expected["reward"])
        assert record.catastrophe == expected["catastrophe"] and record.event == expected["event"]


def test_sequence_pairing_restores_records_and_detects_loss_and_late_start(tmp_path):
    info, log = cartpole_log()
    lost = {(7, "reward"), (30, "observation")}
    recording = read_bag(write_recording(tmp_path / "bag", info, log, lost=lost, first=3), BagInput())
    assert recording.pairing == "sequence" and recording.env_info == info
    kept = [i for i in range(3, len(log) + 1) if i not in (7, 30)]
    assert_records_match(recording.records, log, kept)
    gaps = [r.index for r in recording.records if r.gap_before]
    assert gaps == [3, 8, 31]  # the late start, then the record after each lost one
    assert recording.stats.lost_records == 2
    assert recording.observation_shape == (4,) and recording.observation_dtype == "float32"


def test_episodes_start_at_resets_and_after_ends(tmp_path):
    info, log = cartpole_log()
    recording = read_bag(write_recording(tmp_path / "bag", info, log), BagInput())
    episodes = recording.episodes()
    assert sum(len(e) for e in episodes) == len(log)
    assert all(e[0].event == StepEvent.RESET for e in episodes)
    assert all(e[-1].event.ends_episode for e in episodes[:-1])
    assert recording.catastrophes == sum(r["catastrophe"] for r in log) > 3


def test_order_pairing_without_sequence_numbers_and_its_refusal_to_guess(tmp_path):
    info, log = cartpole_log()
    recording = read_bag(write_recording(tmp_path / "complete", info, log, numbers=False), BagInput())
    assert recording.pairing == "order"
    assert_records_match(recording.records, log, list(range(1, len(log) + 1)))
    with pytest.raises(BagError, match="different message counts"):
        read_bag(write_recording(tmp_path / "lossy", info, log, lost={(9, "reward")}, numbers=False), BagInput())
    with pytest.raises(BagError, match="not a reset"):
        read_bag(write_recording(tmp_path / "late", info, log, first=2, numbers=False), BagInput())


def robot_bag(path, states, flags):
    """A stand-in robot stack: /robot/state Float32MultiArray and /robot/bumper Bool at given stamps (ns)."""
    with BagWriter(path) as bag:
        bag.add_topic("/robot/state", "std_msgs/msg/Float32MultiArray")
        bag.add_topic("/robot/bumper", "std_msgs/msg/Bool")
        for stamp, value in states:
            bag.write(
                "/robot/state", stamp, serialize(from_array(np.array([value], np.float32), msg_type=Float32MultiArray))
            )
        for stamp, flag in flags:
            bag.write("/robot/bumper", stamp, serialize(Bool(data=flag)))
    return path


ROBOT = {"observation_topic": "/robot/state", "catastrophe_topic": "/robot/bumper"}


def events(recording):
    return [(float(r.observation[0]), r.catastrophe, r.event.name) for r in recording.records]


def test_timestamp_pairing_rising_edges_held_flags_and_gaps(tmp_path):
    states = [(t * 10, float(t)) for t in range(1, 12)]  # state t at 10 t ns
    # bumper at 10 Hz-ish: False, rises at 35 (between states 3 and 4), held True until 62, rises again at 90
    flags = [(5, False), (35, True), (45, True), (55, True), (62, False), (90, True), (100, False)]
    bag_input = bag_input_from_dict({**ROBOT, "max_gap_s": 0})
    recording = read_bag(robot_bag(tmp_path / "bag", states, flags), bag_input)
    assert recording.pairing == "timestamp"
    assert events(recording) == [
        (1.0, False, "RESET"),
        (2.0, False, "STEP"),
        (3.0, False, "STEP"),
        (4.0, True, "TERMINATED"),  # the first state after the flag rose at 35
        # 5 and 6 were taken while the bumper stayed pressed: skipped
        (7.0, False, "RESET"),
        (8.0, False, "STEP"),
        (9.0, True, "TERMINATED"),  # a flag at 90 belongs to the state at 90
        (10.0, False, "RESET"),
        (11.0, False, "STEP"),
    ]
    assert recording.stats.skipped_observations == 2


def test_timestamp_pairing_every_mode_non_terminal_and_gap_truncation(tmp_path):
    states = [(10, 1.0), (20, 2.0), (30, 3.0), (1_000_000_000, 4.0), (1_000_000_010, 5.0)]
    flags = [(15, True), (25, True), (27, True)]  # a contact topic that publishes only True
    bag_input = bag_input_from_dict(
        {**ROBOT, "flag_mode": "every", "catastrophe_ends_episode": False, "max_gap_s": 0.5}
    )
    recording = read_bag(robot_bag(tmp_path / "bag", states, flags), bag_input)
    assert events(recording) == [
        (1.0, False, "RESET"),
        (2.0, True, "STEP"),  # the flag at 15
        (3.0, True, "STEP"),  # two flags in (20, 30] count once
        (3.0, False, "TRUNCATED"),  # a 1 s gap: the episode is cut, its tail unlabelled
        (4.0, False, "RESET"),
        (5.0, False, "STEP"),
    ]


def test_topic_names_resolve_in_a_namespace_and_config_is_checked():
    assert resolve_topic("observation", ["/robot1/observation", "/robot1/reward"]) == "/robot1/observation"
    assert resolve_topic("observation", ["/observation", "/robot1/observation"]) == "/observation"
    assert resolve_topic("/robot/scan", ["/robot/scan"]) == "/robot/scan" and resolve_topic("scan", ["/x"]) is None
    with pytest.raises(BagError, match="ambiguous"):
        resolve_topic("observation", ["/robot1/observation", "/robot2/observation"])
    with pytest.raises(ConfigError, match="unknown"):
        bag_input_from_dict({"observaton_topic": "x"})
    with pytest.raises(ConfigError, match="flag_mode"):
        bag_input_from_dict({"flag_mode": "sometimes"})
    assert bag_input_from_dict({"observation_options": {"num_beams": 8}}).options() == {"num_beams": 8}


def test_image_observations_come_back_as_the_env_published_them(tmp_path):
    rng = np.random.default_rng(0)
    frames = [rng.integers(0, 256, (4, 6, 5), dtype=np.uint8) for _ in range(3)]
    events = [StepEvent.RESET, StepEvent.STEP, StepEvent.TERMINATED]
    log = [
        {"observation": frame, "reward": 1.0, "catastrophe": i == 2, "event": event}
        for i, (frame, event) in enumerate(zip(frames, events, strict=True))
    ]
    info = EnvInfo("frames", (4, 6, 5), "uint8", 3)
    recording = read_bag(write_pipeline_bag(tmp_path / "bag", info, log))
    assert [r.event for r in recording.records] == events
    assert recording.observation_shape == (4, 6, 5) and recording.observation_dtype == "uint8"
    for record, frame in zip(recording.records, frames, strict=True):
        assert record.observation.dtype == np.uint8 and np.array_equal(record.observation, frame)
