"""Replay: a fear model's danger over a recorded trajectory, offline and through bag_env_node + fear_node."""

import csv
from pathlib import Path

import numpy as np
import pytest

from fear_ros.bag.offline import train_fear_from_bags
from fear_ros.bag.records import read_bag
from fear_ros.bag.synthetic import rollout, write_pipeline_bag
from fear_ros.cli import main
from fear_ros.config import load_experiment
from fear_ros.nodes.bag_env_node import REALTIME_GRACE_S, realtime_replay_over, replay_schedule
from fear_ros.records import StepEvent, StepRecord

CONFIG = Path(__file__).resolve().parents[1] / "config" / "adventure_seeker.yaml"


@pytest.fixture(scope="module")
def seeker(tmp_path_factory):
    """A short Adventure Seeker bag and a fear.pt trained on another recording."""
    root = tmp_path_factory.mktemp("replay")
    config = load_experiment(CONFIG)
    train_bag = write_pipeline_bag(root / "train", *rollout(config.env, 3000, seed=21))
    train_fear_from_bags([train_bag], config, root / "fear", updates=500)
    bag = write_pipeline_bag(root / "bag", *rollout(config.env, 400, seed=22))
    return bag, root / "fear" / "fear.pt"


def read_csv(path: Path) -> list[dict]:
    with path.open() as stream:
        return list(csv.DictReader(stream))


def test_offline_replay_plots_danger_with_catastrophes(seeker, tmp_path):
    bag, checkpoint = seeker
    assert main(["replay", str(bag), "--fear-checkpoint", str(checkpoint), "-o", str(tmp_path)]) == 0
    rows = read_csv(tmp_path / "danger.csv")
    recording = read_bag(bag)
    assert len(rows) == len(recording.records) and (tmp_path / "danger.png").stat().st_size > 0
    assert sum(int(r["catastrophe"]) for r in rows) == recording.catastrophes >= 1
    assert all(0.0 <= float(r["danger"]) <= 1.0 for r in rows)
    times = [float(r["time_s"]) for r in rows]
    assert times == sorted(times) and times[0] == 0.0
    # the state that fell is preceded by rising danger: the last k_r states score above the episode's start
    crash = next(i for i, r in enumerate(rows) if int(r["catastrophe"]))
    assert float(rows[crash - 1]["danger"]) > float(
        rows[int(np.flatnonzero([r["event"] == "RESET" for r in rows[:crash]])[-1])]["danger"]
    )


def test_lockstep_replay_through_the_nodes_scores_every_record_like_offline(seeker, tmp_path):
    bag, checkpoint = seeker
    assert main(["replay", str(bag), "--fear-checkpoint", str(checkpoint), "-o", str(tmp_path / "offline")]) == 0
    code = main(["replay", str(bag), "--lockstep", "--fear-checkpoint", str(checkpoint), "-o", str(tmp_path / "nodes")])
    assert code == 0
    offline = [float(r["danger"]) for r in read_csv(tmp_path / "offline" / "danger.csv")]
    online = [float(r["danger"]) for r in read_csv(tmp_path / "nodes" / "danger.csv")]
    assert len(online) == len(offline)  # every record published, received whole and scored, in order
    assert np.allclose(online, offline, atol=1e-6)  # a frozen fear_node = the offline model
    assert (tmp_path / "nodes" / "danger.png").stat().st_size > 0


def test_realtime_replay_keeps_the_recorded_pace(seeker, tmp_path):
    bag, checkpoint = seeker  # 2 ms between records: about 0.8 s of recording
    code = main(["replay", str(bag), "--realtime", "--fear-checkpoint", str(checkpoint), "-o", str(tmp_path)])
    assert code == 0
    assert len(read_csv(tmp_path / "danger.csv")) >= 0.9 * len(read_bag(bag).records)


def test_a_realtime_replay_waits_for_scores_that_keep_coming():
    # A busy machine's fear_node still scoring the burst of the last records: not over while scores come.
    assert not realtime_replay_over(380, 400, quiet_s=0.5)
    assert realtime_replay_over(400, 400, quiet_s=0.0)
    assert realtime_replay_over(380, 400, quiet_s=REALTIME_GRACE_S + 0.1)  # lost ones are not waited for forever


def test_a_gap_in_the_recording_ends_the_replayed_episode_unlabelled():
    def record(index, event, gap=False):
        return StepRecord(index, np.array([index], np.float32), 0.0, False, event, gap, stamp_ns=index)

    records = [
        record(1, StepEvent.RESET),
        record(2, StepEvent.STEP),
        record(4, StepEvent.STEP, gap=True),  # record 3 was lost
        record(5, StepEvent.TERMINATED),
        record(6, StepEvent.RESET),
        record(7, StepEvent.STEP),
    ]
    schedule = replay_schedule(records)
    assert [(r.index, r.event.name) for r in schedule] == [
        (1, "RESET"),
        (2, "STEP"),
        (2, "TRUNCATED"),  # the episode is cut where the gap began: its tail stays unlabelled
        (6, "RESET"),
        (7, "STEP"),
    ]
