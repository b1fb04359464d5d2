"""BagWriter: a rosbag2 bag AnyReader reads, split into several files, sequence runs kept, never overwritten."""

from pathlib import Path

import pytest
import yaml
from rosbags.highlevel import AnyReader
from rosbags.typesys import Stores, get_typestore
from std_msgs.msg import Float32

from fear_ros.bag.adapters import serialize
from fear_ros.bag.storage import SEQUENCE_KEY, BagError, BagWriter, SequenceRanges, qos_to_rosbags
from fear_ros.qos import STEP_QOS

TYPESTORE = get_typestore(Stores.ROS2_JAZZY)


def read_all(path: Path) -> list[tuple[str, int, float]]:
    with AnyReader([path], default_typestore=TYPESTORE) as reader:
        return [(c.topic, stamp, reader.deserialize(raw, c.msgtype).data) for c, stamp, raw in reader.messages()]


def metadata(path: Path) -> dict:
    return yaml.safe_load((path / "metadata.yaml").read_text())["rosbag2_bagfile_information"]


@pytest.mark.parametrize("storage", ["mcap", "sqlite3"])
def test_split_bag_reads_back_whole_and_in_order(tmp_path, storage):
    path = tmp_path / "bag"
    with BagWriter(path, storage=storage, split_bytes=8 * 10) as bag:  # a Float32 is 8 bytes: 10 per file
        bag.add_topic("/reward", "std_msgs/msg/Float32", [qos_to_rosbags(STEP_QOS)])
        for i in range(25):
            bag.write("/reward", 1_000 + i, serialize(Float32(data=float(i))), sequence_number=i + 1)
    info = metadata(path)
    extension = "mcap" if storage == "mcap" else "db3"
    assert info["relative_file_paths"] == [f"bag_{k}.{extension}" for k in range(3)]
    assert info["message_count"] == 25 and [f["message_count"] for f in info["files"]] == [10, 10, 5]
    assert info["topics_with_message_count"][0]["message_count"] == 25
    assert info["starting_time"]["nanoseconds_since_epoch"] == 1_000 and info["duration"]["nanoseconds"] == 24
    assert sorted(p.name for p in path.iterdir()) == sorted(["metadata.yaml", *info["relative_file_paths"]])
    assert read_all(path) == [("/reward", 1_000 + i, float(i)) for i in range(25)]
    assert SequenceRanges.from_json(info["custom_data"][SEQUENCE_KEY]) == {"/reward": [[1, 25]]}
    assert info["topics_with_message_count"][0]["topic_metadata"]["offered_qos_profiles"][0]["depth"] == 1000


def test_split_by_duration_and_completed_splits_are_readable_before_close(tmp_path):
    path = tmp_path / "bag"
    bag = BagWriter(path, split_duration_ns=100)
    bag.add_topic("/reward", "std_msgs/msg/Float32")
    for i in range(5):
        bag.write("/reward", i * 60, serialize(Float32(data=float(i))))
    # 0, 60 | 120, 180 | 240 (still open): metadata.yaml already lists the two finished files
    assert metadata(path)["message_count"] == 4 and len(bag.files) == 2
    assert [value for _, _, value in read_all(path)] == [0.0, 1.0, 2.0, 3.0]
    bag.close()
    bag.close()  # idempotent
    assert [value for _, _, value in read_all(path)] == [0.0, 1.0, 2.0, 3.0, 4.0]


def test_ties_move_later_per_topic_so_bag_order_is_receive_order(tmp_path):
    path = tmp_path / "bag"
    with BagWriter(path) as bag:
        bag.add_topic("/reward", "std_msgs/msg/Float32")
        stamps = [bag.write("/reward", 500, serialize(Float32(data=float(i)))) for i in range(3)]
    assert stamps == [500, 501, 502]
    assert [value for _, _, value in read_all(path)] == [0.0, 1.0, 2.0]


def test_sequence_runs_record_gaps_and_give_up_on_interleaved_publishers():
    ranges = SequenceRanges(max_runs=3)
    for number in (1, 3, 5, 7):
        ranges.add("/c", number)  # a fourth run
    for number in (1, 2, 3, 5, 6):
        ranges.add("/a", number)
    for number in (1, 1, 2, 2, 3):
        ranges.add("/b", number)
    assert ranges.runs["/a"] == [[1, 3], [5, 2]] and list(SequenceRanges.expand(ranges.runs["/a"])) == [1, 2, 3, 5, 6]
    assert ranges.runs["/b"] is None and ranges.runs["/c"] is None
    assert SequenceRanges.from_json(ranges.to_json()) == ranges.runs
    with pytest.raises(BagError):
        SequenceRanges.from_json('{"/a": [[1, 0]]}')


def test_never_overwrites_and_rejects_unknown_types(tmp_path):
    (tmp_path / "exists").mkdir()
    with pytest.raises(BagError, match="exists"):
        BagWriter(tmp_path / "exists")
    with BagWriter(tmp_path / "bag") as bag:
        with pytest.raises(BagError, match="no definition"):
            bag.add_topic("/x", "my_msgs/msg/Custom")
        with pytest.raises(BagError, match="not added"):
            bag.write("/x", 1, b"")
