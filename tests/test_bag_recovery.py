"""A crash during recording: what a killed writer leaves, `fear-ros bag-recover`, and the readers' one-line refusal."""

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import numpy as np
import psutil
import pytest
import yaml
from rosbags.highlevel import AnyReader
from rosbags.rosbag2.storage_mcap import McapReader
from rosbags.typesys import Stores, get_typestore
from std_msgs.msg import Float32

from fear_ros.bag.adapters import serialize
from fear_ros.bag.records import read_bag
from fear_ros.bag.recovery import ORIGINALS_DIR, recover_bag
from fear_ros.bag.storage import SEQUENCE_KEY, BagError, BagWriter, SequenceRanges
from fear_ros.bag.synthetic import rollout, write_pipeline_bag
from fear_ros.cli import main
from fear_ros.config import load_experiment
from tests.configs import config_copy

CONFIG = Path(__file__).resolve().parents[1] / "config" / "adventure_seeker.yaml"
TYPESTORE = get_typestore(Stores.ROS2_JAZZY)
STEP_TOPICS = ("observation", "reward", "catastrophe", "episode_event")


def raw_messages(bag: Path) -> dict[str, list[bytes]]:
    """Every message's CDR bytes per topic, in bag order, as rosbags reads them."""
    found: dict[str, list[bytes]] = {}
    with AnyReader([bag], default_typestore=TYPESTORE) as reader:
        for connection, _, raw in reader.messages():
            found.setdefault(connection.topic, []).append(bytes(raw))
    return found


def sequence_runs(bag: Path) -> dict:
    info = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    return SequenceRanges.from_json(info["custom_data"][SEQUENCE_KEY])


@pytest.fixture(scope="module")
def seeker(tmp_path_factory):
    """An Adventure Seeker recording of 6,000 steps (about 1.5 MB: three chunks) and its records."""
    root = tmp_path_factory.mktemp("seeker")
    info, log = rollout(load_experiment(CONFIG).env, 6000, seed=11)
    return write_pipeline_bag(root / "bag", info, log), log


@contextmanager
def killed_before_close(destination: Path, **writer_options) -> Iterator[None]:
    """While active, BagWriter copies its bag to ``destination`` instead of closing: what a SIGKILL leaves.

    The copy reads what the OS holds, as a process that dies does; the writer is never closed.
    ``writer_options`` are added to every BagWriter made meanwhile (split and chunk sizes).
    """
    init = BagWriter.__init__

    def init_with_options(self, *args, **kwargs):
        init(self, *args, **writer_options, **kwargs)

    with pytest.MonkeyPatch.context() as patch:
        patch.setattr(BagWriter, "close", lambda self: shutil.copytree(self.path, destination))
        patch.setattr(BagWriter, "__init__", init_with_options)
        yield


def cut_in_half(bag: Path) -> tuple[Path, int]:
    """Truncate the bag's storage file to half its size; returns it and the cut offset."""
    storage = next(bag.glob("*.mcap"))
    cut = storage.stat().st_size // 2
    os.truncate(storage, cut)
    return storage, cut


def test_a_half_cut_mcap_gives_back_the_messages_of_its_complete_chunks(seeker, tmp_path):
    original, log = seeker
    intact = McapReader(next(original.glob("*.mcap")))  # rosbags' own index of the chunks: the oracle
    intact.open()
    chunks, topic_of = list(intact.chunks), {c.id: c.topic for c in intact.connections}
    intact.close()
    bag = shutil.copytree(original, tmp_path / "bag")
    _, cut = cut_in_half(bag)
    whole = [chunk for chunk in chunks if chunk.chunk_start_offset + chunk.chunk_length <= cut]
    assert 0 < len(whole) < len(chunks)
    expected = {}
    for chunk in whole:
        for channel, count in chunk.channel_count.items():
            expected[topic_of[channel]] = expected.get(topic_of[channel], 0) + count

    report = recover_bag(bag)

    assert report.recovered == expected and report.message_count > 5_000
    before = raw_messages(original)
    after = raw_messages(bag)
    assert {topic: len(items) for topic, items in after.items()} == expected
    assert all(after[topic] == before[topic][: len(after[topic])] for topic in after)  # each topic's first ones
    assert sequence_runs(bag)["/observation"] == [[1, expected["/observation"]]]
    assert (bag / ORIGINALS_DIR / "metadata.yaml").is_file()  # the damaged originals are kept
    recording = read_bag(bag)
    assert recording.pairing == "sequence" and recording.stats.lost_records == 0
    records = recording.records
    assert len(records) == min(expected[f"/{t}"] for t in STEP_TOPICS) and recording.catastrophes > 0
    assert all(
        np.array_equal(r.observation, e["observation"]) and r.catastrophe == e["catastrophe"]
        for r, e in zip(records, log, strict=False)
    )
    assert recover_bag(bag).files == []  # a readable bag is left alone


def test_fear_from_bag_on_the_unrecovered_truncated_bag_prints_one_line_and_fails(seeker, tmp_path):
    bag = shutil.copytree(seeker[0], tmp_path / "bag")
    cut_in_half(bag)
    done = subprocess.run(
        [sys.executable, "-m", "fear_ros.cli", "fear-from-bag", str(bag), "--config", str(CONFIG), "-o", "out"],
        cwd=tmp_path,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert done.returncode == 1 and not done.stdout
    assert len(done.stderr.splitlines()) == 1, done.stderr
    assert f"fear-ros bag-recover {bag}" in done.stderr and "Traceback" not in done.stderr


def test_replay_on_an_unfinished_bag_fails_in_one_line_naming_bag_recover(tmp_path, capsys):
    crash = tmp_path / "crashed"
    with killed_before_close(crash):
        write_pipeline_bag(tmp_path / "bag", *rollout(load_experiment(CONFIG).env, 6000, seed=3))
    assert not (crash / "metadata.yaml").exists() and (crash / "bag_0" / "bag_0.mcap").is_file()
    for mode in ([], ["--lockstep"]):
        code = main(["replay", str(crash), "--fear-checkpoint", "none.pt", "-o", str(tmp_path / "r"), *mode])
        error = capsys.readouterr().err
        assert code == 1 and len(error.splitlines()) == 1 and f"fear-ros bag-recover {crash}" in error, error


@pytest.mark.parametrize("storage", ["mcap", "sqlite3"])
def test_a_killed_writer_loses_at_most_the_pending_chunk(tmp_path, monkeypatch, storage):
    crash = tmp_path / "crashed"
    chunk_bytes = 4096
    data = [serialize(Float32(data=float(i))) for i in range(3_000)]
    bag = BagWriter(tmp_path / "bag", storage=storage, chunk_bytes=chunk_bytes, flush_interval_s=3600)
    bag.add_topic("/reward", "std_msgs/msg/Float32")
    for i, message in enumerate(data):
        bag.write("/reward", 1_000 + i, message, sequence_number=i + 1)
    shutil.copytree(bag.path, crash)  # the process dies here: no close
    assert not (crash / "metadata.yaml").exists()

    report = recover_bag(crash)

    values = raw_messages(crash)["/reward"]
    lost = len(data) - len(values)
    assert values == data[: len(values)] and report.recovered == {"/reward": len(values)}
    assert 0 <= lost <= chunk_bytes // (len(data[0]) + 31) + 1, lost  # 31: an MCAP message record's own bytes
    assert sequence_runs(crash) == {"/reward": [[1, len(values)]]}


def test_quiet_messages_are_flushed_after_the_interval(tmp_path):
    bag = BagWriter(tmp_path / "bag", flush_interval_s=0.05)
    bag.add_topic("/reward", "std_msgs/msg/Float32")
    bag.write("/reward", 1, serialize(Float32(data=1.0)), sequence_number=7)
    shutil.copytree(bag.path, tmp_path / "early")
    with pytest.raises(BagError, match="no complete chunk"):
        recover_bag(tmp_path / "early")
    time.sleep(0.1)
    bag.flush_if_due()  # what recorder_node's writer thread does when no message arrives
    shutil.copytree(bag.path, tmp_path / "late")
    assert recover_bag(tmp_path / "late").recovered == {"/reward": 1}
    assert sequence_runs(tmp_path / "late") == {"/reward": [[7, 1]]}


def test_a_crash_after_completed_splits_recovers_every_file_and_pairs_by_sequence(tmp_path, caplog):
    crash = tmp_path / "crashed"
    info, log = rollout(load_experiment(CONFIG).env, 6000, seed=5)
    # about 60 bytes of messages per step: a new file every ~1,700 steps, a chunk every ~90
    with killed_before_close(crash, split_bytes=100_000, chunk_bytes=16_384):
        write_pipeline_bag(tmp_path / "bag", info, log)
    listed = yaml.safe_load((crash / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert len(listed["relative_file_paths"]) >= 2 and (crash / f"bag_{len(listed['relative_file_paths'])}").is_dir()

    partial = read_bag(crash)  # the completed splits are read, with a warning
    assert "bag-recover" in caplog.text and 0 < len(partial.records) < len(log)

    report = recover_bag(crash)

    assert len(report.files) == len(listed["relative_file_paths"]) + 1 and report.sequences_kept
    recording = read_bag(crash)
    assert recording.pairing == "sequence" and recording.stats.lost_records == 0
    assert len(partial.records) < len(recording.records) <= len(log)
    assert len(log) - len(recording.records) <= 16_384 // (4 * 31) + 1  # at most the pending chunk
    assert all(
        np.array_equal(r.observation, e["observation"]) and r.event == e["event"]
        for r, e in zip(recording.records, log, strict=False)
    )


def fear_ros(*args: str, cwd: Path, timeout: float = 180) -> subprocess.CompletedProcess:
    """``fear-ros ARGS`` as a user runs it, to completion."""
    command = [sys.executable, "-m", "fear_ros.cli", *args]
    return subprocess.run(command, cwd=cwd, capture_output=True, text=True, timeout=timeout)


def wait_for_size(file: Path, size: int, launcher: subprocess.Popen, timeout_s: float) -> None:
    deadline = time.monotonic() + timeout_s
    while not (file.is_file() and file.stat().st_size > size):
        assert launcher.poll() is None, f"the launch ended (code {launcher.returncode}) before the bag grew"
        assert time.monotonic() < deadline, f"{file} did not grow past {size} bytes in {timeout_s} s"
        time.sleep(0.2)


@pytest.mark.slow
@pytest.mark.timeout(420)
def test_sigkill_of_the_recorder_mid_run_then_recover_and_learn_fear_from_the_bag(tmp_path, processes):
    bag = tmp_path / "bag"
    # Exact stepping: the bag is then a prefix of one seeded run, so what fear learns from it does not depend
    # on how far fear_node lagged (pipelined, the held-out ROC AUC ranged from 0.34 to above 0.8).
    config = config_copy(tmp_path, "adventure_seeker", {"/**/agent_node": {"fear_sync": "exact"}})
    command = [sys.executable, "-m", "fear_ros.cli", "launch", str(config), "--steps", "8000", "--record", str(bag)]
    with (tmp_path / "launch.log").open("w") as log:
        launcher = processes(
            [*command, "--no-progress", "--out", str(tmp_path / "run")], stdout=log, stderr=subprocess.STDOUT
        )
    # 1.5 MB is about 4,000 steps: a dozen episodes, most of them ended by a fall
    wait_for_size(bag / "bag_0" / "bag_0.mcap", 1_500_000, launcher, timeout_s=240)
    tree = psutil.Process(launcher.pid).children(recursive=True)
    recorder = [p for p in tree if "fear_ros.nodes.recorder_node" in " ".join(p.cmdline())]
    assert len(recorder) == 1, tree
    recorder[0].send_signal(signal.SIGKILL)
    recorder[0].wait(timeout=10)
    os.killpg(launcher.pid, signal.SIGINT)  # whether training went on without the recorder is not this test's business
    launcher.wait(timeout=60)
    assert not (bag / "metadata.yaml").exists()

    recovered = fear_ros("bag-recover", str(bag), cwd=tmp_path)

    assert recovered.returncode == 0, recovered.stderr
    counts = dict(line.strip().split(": ") for line in recovered.stdout.splitlines() if line.startswith("  /"))
    assert int(counts["/observation"]) > 2_000 and int(counts["/catastrophe"]) > 2_000, recovered.stdout
    options = ["--config", str(CONFIG), "-o", "fear", "--updates", "1000", "--holdout", "0.3"]
    learnt = fear_ros("fear-from-bag", str(bag), *options, cwd=tmp_path)
    assert learnt.returncode == 0, learnt.stderr
    report = json.loads((tmp_path / "fear" / "report.json").read_text())
    print(recovered.stdout, json.dumps(report["bags"][0]), json.dumps(report["held_out"]["roc_auc"]))
    assert report["bags"][0]["pairing"] == "sequence" and report["bags"][0]["catastrophes"] >= 3
    assert report["episodes"]["train"] >= 3 and report["episodes"]["held_out"] >= 1
    assert report["held_out"]["danger_states"] > 0 and report["held_out"]["roc_auc"] > 0.8
