"""The executed command reaches fear_node with its record, and F(s, u) learns from the pairs.

Unit level: step_record version 2 (the carrier) round-trips exactly and refuses what would poison
F(s, u); the assembler releases a record's command and stamp with it, also across a duplicate and a
loss; :class:`CommandRecordPairing` cuts (state, command) windows where F(s) cuts state windows
(worked by hand). End to end (slow): the lockstep pipeline with ``command_fear`` on learns F(s, u)
exactly as before for F(s) and Q, publishes ``command_fear_model`` and keeps F(s, u) in fear.pt.
"""

from __future__ import annotations

import array
from pathlib import Path

import numpy as np
import pytest
import torch

from fear_ros.config import CommonConfig, FearConfig
from fear_ros.core.command_fear import CommandEncoding, CommandFearLearner
from fear_ros.core.command_records import CommandRecordPairing
from fear_ros.core.stepping import StepAssembler
from fear_ros.records import ExecutedCommand, StepEvent, StepRecord
from msg_adapters import MessageRejected
from msg_adapters.danger import stamped_danger_from_msg, stamped_danger_to_msg
from msg_adapters.step_record import HEADER_V2_BYTES, LABEL, LABEL_V2, msg_to_record, record_to_msg

REPO = Path(__file__).resolve().parents[1]

# --- the carrier: step_record version 2 ----------------------------------------------------------


def test_a_record_with_a_command_and_stamp_travels_as_version_2_exactly():
    observation = np.array([0.5, -1.25, 3.0], np.float64)
    command = ExecutedCommand(action=3, twist=(0.25, -0.75))
    msg = record_to_msg(9, observation, 1.5, True, StepEvent.TERMINATED, "float64", command, 1_234_567_890_123)
    assert msg.layout.dim[0].label == LABEL_V2 and len(msg.data) == HEADER_V2_BYTES + observation.nbytes
    step = msg_to_record(msg, (3,), "float64")
    assert (step.index, step.reward, step.catastrophe, step.event) == (9, 1.5, True, StepEvent.TERMINATED)
    assert step.command == command and step.stamp_ns == 1_234_567_890_123
    assert np.array_equal(step.observation, observation)


@pytest.mark.parametrize(
    "command",
    [
        ExecutedCommand(action=0),
        ExecutedCommand(twist=(-0.1, 2.0)),
        ExecutedCommand(action=-7),
        ExecutedCommand(twist=(0.0, 0.0), replaced=True),  # a shield's stop instead of the request
        ExecutedCommand(action=2, twist=(0.25, 0.0), replaced=True),
    ],
)
def test_either_part_of_a_command_travels_alone(command):
    msg = record_to_msg(1, np.zeros(2, np.float32), 0.0, False, StepEvent.STEP, "float32", command)
    assert msg_to_record(msg, (2,), "float32").command == command


def test_a_record_without_command_or_stamp_stays_version_1():
    msg = record_to_msg(1, np.zeros(2, np.float32), 0.0, False, StepEvent.RESET, "float32")
    assert msg.layout.dim[0].label == LABEL
    step = msg_to_record(msg, (2,), "float32")
    assert step.command is None and step.stamp_ns == 0


@pytest.mark.parametrize(
    ("command", "stamp", "kind"),
    [
        (ExecutedCommand(twist=(float("nan"), 0.0)), 0, "nan"),
        (ExecutedCommand(twist=(0.0, float("inf"))), 0, "nan"),
        (ExecutedCommand(action=2**31), 0, "range"),
        (ExecutedCommand(action=1.5), 0, "dtype"),
        (ExecutedCommand(action=True), 0, "dtype"),
        (None, -1, "range"),
    ],
)
def test_packing_refuses_a_command_or_stamp_that_would_poison_f_su(command, stamp, kind):
    with pytest.raises(MessageRejected) as error:
        record_to_msg(1, np.zeros(2, np.float32), 0.0, False, StepEvent.STEP, "float32", command, stamp)
    assert error.value.kind == kind


def _edited_v2(offset: int, raw: bytes):
    msg = record_to_msg(1, np.zeros(2, np.float32), 0.0, False, StepEvent.STEP, "float32", ExecutedCommand(action=1))
    data = bytearray(msg.data)
    data[offset : offset + len(raw)] = raw
    msg.data = array.array("B", bytes(data))
    return msg


@pytest.mark.parametrize(
    ("offset", "raw", "kind"),
    [
        (14, bytes([4]), "range"),  # "replaced" with no command
        (14, bytes([9]), "range"),  # an unknown command flag
        (14, bytes([2]) + bytes(17) + np.float64(np.nan).tobytes(), "nan"),  # a twist flagged, NaN in it
    ],
)
def test_unpacking_refuses_bad_command_fields(offset, raw, kind):
    with pytest.raises(MessageRejected) as error:
        msg_to_record(_edited_v2(offset, raw), (2,), "float32")
    assert error.value.kind == kind


def test_a_version_2_record_of_the_wrong_length_is_refused():
    msg = record_to_msg(1, np.zeros(3, np.float32), 0.0, False, StepEvent.STEP, "float32", ExecutedCommand(action=1))
    with pytest.raises(MessageRejected) as error:
        msg_to_record(msg, (2,), "float32")
    assert error.value.kind == "size"


def test_the_assembler_releases_command_and_stamp_with_their_record_through_duplicates_and_loss():
    assembler = StepAssembler()

    def parts(i: int) -> dict:
        return {
            "observation": i,
            "reward": 0.0,
            "catastrophe": False,
            "event": StepEvent.STEP,
            "command": ExecutedCommand(action=i),
            "stamp_ns": 100 * i,
        }

    released = assembler.add_record(1, parts(1)) + assembler.add_record(1, parts(1)) + assembler.add_record(3, parts(3))
    assert [(r.index, r.command.action, r.stamp_ns, r.gap_before) for r in released] == [
        (1, 1, 100, False),
        (3, 3, 300, True),  # record 2 was lost: its command is not carried over to record 3
    ]
    assert assembler.stats.duplicates == 1 and assembler.stats.lost == 1
    plain = {"observation": 4, "reward": 0.0, "catastrophe": False, "event": StepEvent.STEP}
    (record,) = assembler.add_record(4, plain)  # a version 1 record: no command, no stamp
    assert record.command is None and record.stamp_ns == 0
    with pytest.raises(ValueError):
        assembler.add_record(5, {**plain, "something": 1})


def test_stamped_danger_round_trips_and_refuses_scores_outside_zero_one():
    msg = stamped_danger_to_msg(0.75, 12_500_000_001, "robot2")
    assert stamped_danger_from_msg(msg) == (0.75, 12_500_000_001) and msg.header.frame_id == "robot2"
    for bad in (float("nan"), -0.1, 1.5):
        with pytest.raises(MessageRejected):
            stamped_danger_to_msg(bad, 0)
    msg.vector.x = float("nan")
    with pytest.raises(MessageRejected):
        stamped_danger_from_msg(msg)


# --- pairing records with their commands ---------------------------------------------------------


def pairing(fear_radius: int = 2, num_actions: int = 3, **fear) -> CommandRecordPairing:
    common = CommonConfig(seed=0, hidden_sizes=[8])
    config = FearConfig(fear_radius=fear_radius, holdout_fraction=0.0, command_fear=True, **fear)
    learner = CommandFearLearner(common, config, 1, CommandEncoding.discrete(num_actions), torch.device("cpu"))
    return CommandRecordPairing(learner)


def rec(value: float, event=StepEvent.STEP, action=None, catastrophe=False, gap=False, replaced=False) -> StepRecord:
    command = None if action is None else ExecutedCommand(action=action, replaced=replaced)
    return StepRecord(0, np.array([value], np.float32), 0.0, catastrophe, event, gap, command=command)


def rows(pairs: np.ndarray) -> list[tuple[float, int]]:
    """(state, action) of one-hot input rows [state, one-hot(3)]."""
    return [(float(row[0]), int(np.argmax(row[1:]))) for row in pairs]


def test_the_danger_window_is_the_last_k_r_pairs_of_state_and_the_command_executed_there():
    p = pairing(fear_radius=2)
    stream = [
        rec(1.0, StepEvent.RESET),
        rec(2.0, action=0),  # (1, 0)
        rec(3.0, action=1),  # (2, 1)
        rec(4.0, action=2),  # (3, 2)
    ]
    for record in stream:
        assert p.record("a", record) == []
    dangerous = p.record("a", rec(5.0, StepEvent.TERMINATED, action=1, catastrophe=True))  # (4, 1) then crash
    assert rows(np.array(dangerous)) == [(3.0, 2), (4.0, 1)]
    buffers = p.learner.buffers
    assert rows(buffers.danger.contents()) == [(3.0, 2), (4.0, 1)]
    assert rows(buffers.safe.contents()) == [(1.0, 0), (2.0, 1)]
    assert p.counts.pairs == 4


def test_sources_keep_their_own_windows():
    p = pairing(fear_radius=3)
    p.record("a", rec(1.0, StepEvent.RESET))
    p.record("b", rec(10.0, StepEvent.RESET))
    p.record("a", rec(2.0, action=0))
    p.record("b", rec(11.0, action=2))
    dangerous = p.record("b", rec(12.0, StepEvent.TERMINATED, action=1, catastrophe=True))
    assert rows(np.array(dangerous)) == [(10.0, 2), (11.0, 1)]  # robot a's (1, 0) is not robot b's danger


def test_a_lost_record_or_a_record_without_its_command_leaves_the_window_unlabelled():
    p = pairing(fear_radius=2)
    p.record("a", rec(1.0, StepEvent.RESET))
    p.record("a", rec(2.0, action=0))
    p.record("a", rec(3.0, action=1, gap=True))  # records were lost before this one
    p.record("a", rec(4.0, action=None))  # an old publisher: no command
    dangerous = p.record("a", rec(5.0, StepEvent.TERMINATED, action=2, catastrophe=True))
    assert rows(np.array(dangerous)) == [(4.0, 2)]  # only the pair formed after the last break
    assert p.counts.unpaired == 1 and p.learner.buffers.counts.interrupted_segments == 2
    assert len(p.learner.buffers.safe) == 0  # nothing guessed: the broken windows went unlabelled


def test_a_command_the_encoding_refuses_is_counted_not_learned():
    p = pairing(num_actions=3)
    p.record("a", rec(1.0, StepEvent.RESET))
    p.record("a", rec(2.0, action=7))
    assert p.counts.bad_commands == 1 and p.counts.pairs == 0


def test_a_life_loss_closes_the_window_and_the_next_pair_starts_a_new_one():
    p = pairing(fear_radius=5)
    p.record("a", rec(1.0, StepEvent.RESET))
    first = p.record("a", rec(2.0, action=0, catastrophe=True))  # a catastrophe that does not end the episode
    p.record("a", rec(3.0, action=1))
    second = p.record("a", rec(4.0, StepEvent.TERMINATED, action=2, catastrophe=True))
    assert rows(np.array(first)) == [(1.0, 0)] and rows(np.array(second)) == [(2.0, 1), (3.0, 2)]


def test_the_record_after_an_episode_end_pairs_nothing():
    p = pairing(fear_radius=1)
    p.record("a", rec(1.0, StepEvent.RESET))
    p.record("a", rec(2.0, StepEvent.TRUNCATED, action=0))  # time limit: unlabelled
    p.record("a", rec(7.0, StepEvent.RESET))  # the new episode's first state
    p.record("a", rec(8.0, action=1))
    assert rows(p.learner.buffers.safe.contents()) == []  # (7, 1) waits in its window of k_r = 1
    assert p.counts.pairs == 2 and p.learner.buffers.counts.unlabelled == 1


# --- end to end: the pipeline learns F(s, u) exactly as the in-process trainer does -----------------


@pytest.mark.slow
def test_the_pipeline_learns_f_su_exactly_like_the_reference_trainer(tmp_path):
    """Same config and seed: fear_node's F(s, u) (commands from step_record v2) equals the trainer's."""
    import yaml

    from fear_ros.config import load_experiment
    from fear_ros.core.checkpoint import COMMAND_FEAR_KEY, FEAR_CHECKPOINT, load_checkpoint
    from fear_ros.core.trainer import Trainer
    from fear_ros.launcher import launch
    from fear_ros.run_plan import RunRequest

    document = yaml.safe_load((REPO / "config" / "adventure_seeker.yaml").read_text())
    document["/**/agent_node"]["ros__parameters"].update(total_steps=1500, checkpoint_interval=0, fear_sync="exact")
    document["/**/fear_node"]["ros__parameters"]["command_fear"] = True
    config = tmp_path / "adventure_seeker.yaml"
    config.write_text(yaml.safe_dump(document))
    reference = Trainer(load_experiment(config), tmp_path / "trainer").run(progress=False)
    summary = launch(RunRequest(str(config), str(tmp_path / "pipeline"), composed=True), progress=False)
    assert reference["catastrophes"] >= 2 and summary["catastrophes"] == reference["catastrophes"]
    trained, piped = (
        load_checkpoint(tmp_path / run / FEAR_CHECKPOINT)[COMMAND_FEAR_KEY] for run in ("trainer", "pipeline")
    )
    assert piped["updates"] == trained["updates"] > 0
    assert piped["buffers"]["counts"] == trained["buffers"]["counts"]
    for name, tensor in trained["model"]["network"].items():
        assert torch.equal(piped["model"]["network"][name], tensor), name


@pytest.mark.parametrize("safe_under_shield", [False, True])
def test_a_replaced_command_withholds_the_pairs_before_it_from_d_s_unless_configured(safe_under_shield):
    """The shield replaced (3, 2): (1, 0) and (2, 1) were safe only because it acted; a crash still counts."""
    p = pairing(fear_radius=2, command_fear_safe_under_shield=safe_under_shield)
    for record in [
        rec(1.0, StepEvent.RESET),
        rec(2.0, action=0),  # (1, 0)
        rec(3.0, action=1),  # (2, 1)
        rec(4.0, action=2, replaced=True),  # (3, 2): the shield's command, not the controller's
        rec(5.0, action=0),  # (4, 0)
        rec(6.0, action=0),  # (5, 0)
        rec(7.0, action=0),  # (6, 0)
    ]:
        p.record("a", record)
    buffers = p.learner.buffers
    if safe_under_shield:
        assert rows(buffers.safe.contents()) == [(1.0, 0), (2.0, 1), (3.0, 2), (4.0, 0)]
        assert buffers.counts.withheld == 0
    else:
        assert rows(buffers.safe.contents()) == [(3.0, 2), (4.0, 0)], "the replacement's own pair keeps its label"
        assert buffers.counts.withheld == 2
    p.record("a", rec(8.0, action=1, replaced=True))  # (7, 1) replaced, and still a crash after it:
    dangerous = p.record("a", rec(9.0, StepEvent.TERMINATED, action=1, catastrophe=True))
    assert rows(np.array(dangerous)) == [(7.0, 1), (8.0, 1)]  # the window is dangerous, withheld or not
