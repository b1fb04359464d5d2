"""F(s, u): command encodings, the k_r labelling of (state, command) pairs, snapshots, and the point of it all:
at the same state, the command that drives into the wall scores above the one that drives away."""

import csv
import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest
import torch

from fear_ros.config import CommonConfig, ConfigError, FearConfig, load_experiment
from fear_ros.core.checkpoint import COMMAND_FEAR_KEY, FEAR_CHECKPOINT, FEAR_FORMAT, load_checkpoint
from fear_ros.core.command_fear import (
    CommandEncoding,
    CommandFearLearner,
    CommandFearModel,
    command_encoding_from_config,
    command_state_size,
    split_inputs,
)
from fear_ros.core.trainer import Trainer

CPU = torch.device("cpu")
CONFIG_DIR = Path(__file__).resolve().parents[1] / "config"


def learner(fear_radius=3, encoding=None, holdout_fraction=0.0, **fear) -> CommandFearLearner:
    config = FearConfig(fear_radius=fear_radius, holdout_fraction=holdout_fraction, **fear)
    return CommandFearLearner(CommonConfig(hidden_sizes=[8]), config, 1, encoding or CommandEncoding.discrete(2), CPU)


def states_of(rows: np.ndarray) -> list[float]:
    return [float(v) for v in rows[:, 0]]


# --- encodings -----------------------------------------------------------------------------------


def test_discrete_encoding_is_one_hot_and_refuses_what_it_cannot_judge():
    encoding = CommandEncoding.discrete(3)
    assert encoding.size == 3
    assert encoding.encode(np.array([2, 0])).tolist() == [[0, 0, 1], [1, 0, 0]]
    assert encoding.encode(np.int64(1)).tolist() == [[0, 1, 0]]
    for bad in (np.array([3]), np.array([-1]), np.array([0.5]), np.array([True]), np.zeros((2, 2), int)):
        with pytest.raises(ValueError):
            encoding.encode(bad)


def test_twist_encoding_divides_by_the_limits_and_clips():
    encoding = CommandEncoding.twist(0.5, 2.0)
    assert encoding.size == 2
    encoded = encoding.encode(np.array([[0.25, -1.0], [1.0, 8.0], [-0.5, 0.0]]))
    assert encoded.dtype == np.float32
    assert encoded.tolist() == [[0.5, -0.5], [1.0, 1.0], [-1.0, 0.0]]
    assert encoding.encode([0.5, 2.0]).tolist() == [[1.0, 1.0]]  # one command is a batch of one
    with pytest.raises(ValueError, match="not finite"):
        encoding.encode(np.array([[np.nan, 0.0]]))
    with pytest.raises(ValueError, match="shape"):
        encoding.encode(np.zeros((2, 3)))
    with pytest.raises(ValueError, match="max_linear_x"):
        CommandEncoding.twist(0.0, 1.0)


def test_encodings_round_trip_through_json():
    for encoding in (CommandEncoding.discrete(5), CommandEncoding.twist(0.5, 2.0)):
        again = CommandEncoding.from_dict(json.loads(json.dumps(encoding.to_dict())))
        assert again == encoding and again.size == encoding.size
    assert CommandEncoding.twist(0.5, 2.0) != CommandEncoding.twist(0.5, 1.0)
    with pytest.raises(ValueError):
        CommandEncoding.from_dict({"kind": "joystick"})


def test_encoding_from_config_and_image_states_are_refused():
    assert command_encoding_from_config(FearConfig(), 4) == CommandEncoding.discrete(4)
    twist = FearConfig(command_encoding="twist", command_max_linear_x=0.5, command_max_angular_z=2.0)
    assert command_encoding_from_config(twist, 4) == CommandEncoding.twist(0.5, 2.0)
    assert command_state_size((30,), "float32") == 30
    with pytest.raises(ConfigError, match="vector states"):
        command_state_size((4, 84, 84), "uint8")


# --- labelling: exactly the last k_r (state, command) pairs --------------------------------------


def test_the_danger_pairs_are_the_last_k_r_before_the_catastrophe():
    fear = learner(fear_radius=3)
    for t in range(6):
        fear.observe(np.array([t]), t % 2, False, False, False)
    labelled = fear.observe(np.array([6]), 0, True, True, False)  # the record after (6, 0) is a crash
    danger, safe = fear.buffers.danger.contents(), fear.buffers.safe.contents()
    assert states_of(danger) == [4.0, 5.0, 6.0] and states_of(np.array(labelled)) == [4.0, 5.0, 6.0]
    assert states_of(safe) == [0.0, 1.0, 2.0, 3.0]
    # Each row carries the command that was executed at its state.
    _, commands = split_inputs(danger, 1)
    assert commands.tolist() == [[1, 0], [0, 1], [1, 0]]
    counts = fear.buffers.counts
    assert (counts.danger, counts.safe, counts.catastrophes) == (3, 4, 1)


def test_a_short_segment_goes_to_danger_whole_and_truncation_tails_stay_unlabelled():
    fear = learner(fear_radius=3)
    fear.observe(np.array([0]), 0, False, False, False)
    fear.observe(np.array([1]), 1, True, True, False)
    assert states_of(fear.buffers.danger.contents()) == [0.0, 1.0]
    for t in range(10, 15):
        fear.observe(np.array([t]), 0, False, False, t == 14)  # time limit after (14, 0)
    assert states_of(fear.buffers.safe.contents()) == [10.0, 11.0]
    assert fear.buffers.counts.unlabelled == 3  # 12, 13, 14: nobody knows whether they were dangerous
    for t in range(20, 23):
        fear.observe(np.array([t]), 1, False, t == 22, False)  # a goal: the tail is safe
    assert states_of(fear.buffers.safe.contents()) == [10.0, 11.0, 20.0, 21.0, 22.0]


def test_a_catastrophe_that_does_not_end_the_episode_closes_the_segment():
    fear = learner(fear_radius=2)
    for t in range(3):
        fear.observe(np.array([t]), 0, t == 2, False, False)  # a lost life after (2, 0), the game goes on
    fear.observe(np.array([3]), 1, False, False, False)
    fear.observe(np.array([4]), 1, True, True, False)
    assert states_of(fear.buffers.danger.contents()) == [1.0, 2.0, 3.0, 4.0]  # 3 started a new segment
    assert states_of(fear.buffers.safe.contents()) == [0.0]


def test_sources_never_mix_and_an_interruption_drops_the_open_window():
    fear = learner(fear_radius=2)
    for t in range(3):
        fear.observe(np.array([t]), 0, False, False, False, source="robot1")
        fear.observe(np.array([100 + t]), 1, False, False, False, source="robot2")
    fear.observe(np.array([3]), 0, True, True, False, source="robot1")
    assert states_of(fear.buffers.danger.contents()) == [2.0, 3.0]  # robot2's states are not in robot1's window
    fear.interrupt("robot2")
    fear.observe(np.array([200]), 1, True, True, False, source="robot2")
    assert states_of(fear.buffers.danger.contents()) == [2.0, 3.0, 200.0]
    assert 101.0 not in states_of(fear.buffers.safe.contents())
    assert 102.0 not in states_of(fear.buffers.safe.contents())


# --- the model -----------------------------------------------------------------------------------


def test_score_candidates_is_score_with_the_state_repeated():
    model = CommandFearModel(3, CommandEncoding.twist(0.5, 2.0), [16], 1e-3, seed=1, device=CPU)
    state = np.array([0.1, -0.2, 0.3], np.float32)
    commands = np.array([[0.5, 0.0], [0.0, 2.0], [-0.1, 0.0], [0.0, 0.0]])
    batched = model.score_candidates(state, commands)
    paired = model.score(np.tile(state, (4, 1)), commands)
    assert batched.shape == (4,) and np.allclose(batched, paired)
    assert np.all((batched >= 0) & (batched <= 1))
    assert len(set(batched.round(6).tolist())) > 1  # the command is an input: it changes the score
    with pytest.raises(ValueError, match="width"):
        model.score_candidates(np.zeros(4), commands)


def numpy_and_torch_scores(model: CommandFearModel, rows: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    return model.score_inputs(rows), model.torch_score_inputs(rows)


def test_the_numpy_scorer_equals_torch_and_follows_every_way_the_weights_change():
    # Two hidden layers, as a config may have; rows of the input width.
    model = CommandFearModel(30, CommandEncoding.twist(0.5, 2.0), [128, 16], 1e-3, seed=3, device=CPU)
    rows = np.random.default_rng(0).normal(size=(8, model.input_size)).astype(np.float32)
    scores, reference = numpy_and_torch_scores(model, rows)
    assert model._numpy_forward is not None  # the hot path is numpy, not the fallback
    assert scores.dtype == np.float32 and np.abs(scores - reference).max() <= 1e-6
    changes = {
        # a snapshot: vector_to_parameters gives every parameter new memory
        "snapshot": lambda: model.load_flat_parameters(
            CommandFearModel(30, model.encoding, [128, 16], 1e-3, seed=4, device=CPU).flat_parameters()
        ),
        # a checkpoint: load_state_dict copies into the parameters' memory
        "checkpoint": lambda: model.load_state_dict(
            CommandFearModel(30, model.encoding, [128, 16], 1e-3, seed=5, device=CPU).state_dict()
        ),
        # training: the optimiser steps in place
        "update": lambda: model.update(rows[:4] * 3.0, rows[4:]),
        # a hand-set weight
        "in place": lambda: model.network[-1].bias.data.add_(1.0),
    }
    for name, change in changes.items():
        before = model.score_inputs(rows)
        change()
        scores, reference = numpy_and_torch_scores(model, rows)
        assert not np.allclose(scores, before, atol=1e-4), name  # the change moved the scores ...
        assert np.abs(scores - reference).max() <= 1e-6, name  # ... and numpy sees what torch sees


def test_the_numpy_scorer_scores_a_broken_model_nan_as_torch_does():
    model = CommandFearModel(1, CommandEncoding.twist(0.5, 1.0), [2], 1e-3, seed=0, device=CPU)
    # The hidden unit overflows to inf for forward commands, and its output weight 0 makes 0 * inf = NaN.
    model.load_flat_parameters(np.array([0, 3e38, 0, 0, 0, 0, 3e38, 0, 0, 0, 0], np.float32))
    commands = np.array([[0.5, 0.0], [0.0, 0.0]])
    scores = model.score_candidates(np.zeros(1), commands)
    reference = model.torch_score_inputs(model.inputs(np.zeros((2, 1)), commands))
    assert np.isnan(scores[0]) and np.isnan(reference[0]) and scores[1] == reference[1] == 0.5


def test_fingerprint_covers_the_encoding_and_snapshots_round_trip():
    a = CommandFearModel(3, CommandEncoding.twist(0.5, 2.0), [8], 1e-3, seed=0, device=CPU)
    b = CommandFearModel(3, CommandEncoding.twist(0.5, 2.0), [8], 1e-3, seed=9, device=CPU)
    other_limits = CommandFearModel(3, CommandEncoding.twist(1.0, 2.0), [8], 1e-3, seed=0, device=CPU)
    discrete = CommandFearModel(3, CommandEncoding.discrete(2), [8], 1e-3, seed=0, device=CPU)
    assert a.fingerprint == b.fingerprint
    assert len({a.fingerprint, other_limits.fingerprint, discrete.fingerprint}) == 3
    assert all(c in "0123456789abcdef" for c in a.fingerprint)
    state, commands = np.zeros(3), np.array([[0.5, 1.0], [0.0, -1.0]])
    assert not np.allclose(a.score_candidates(state, commands), b.score_candidates(state, commands))
    b.load_flat_parameters(a.flat_parameters())
    assert np.array_equal(a.score_candidates(state, commands), b.score_candidates(state, commands))
    assert a.flat_parameters().dtype == np.float32 and a.flat_parameters().shape == (a.num_parameters,)
    with pytest.raises(ValueError, match="parameters"):
        b.load_flat_parameters(np.zeros(3, np.float32))
    with pytest.raises(ValueError, match="NaN"):
        b.load_flat_parameters(np.full(a.num_parameters, np.nan, np.float32))
    with pytest.raises(ValueError, match="encodes|width"):
        other_limits.load_state_dict(a.state_dict())


def test_learner_state_round_trips():
    fear = learner(fear_radius=2, holdout_fraction=0.3)
    for t in range(40):
        fear.observe(np.array([t % 7]), t % 2, t % 7 == 6, t % 7 == 6, False)
        fear.train_step(t + 1)
    again = learner(fear_radius=2, holdout_fraction=0.3)
    again.load_state_dict(fear.state_dict())
    assert again.updates == fear.updates > 0
    assert np.array_equal(again.buffers.danger.contents(), fear.buffers.danger.contents())
    assert np.array_equal(again.model.flat_parameters(), fear.model.flat_parameters())
    assert again.train_step(41) == fear.train_step(41)  # same sampling stream
    # 5 crashes x 2 danger pairs; 5 x 5 safe + 3 of the open tail (its last 2 still unlabelled).
    assert again.base_rate() == pytest.approx(10 / 38)


def wall_episodes(learner: CommandFearLearner, episodes: int, rng: np.random.Generator) -> None:
    """A 1-D corridor with a wall at 1: action 1 moves toward it, action 0 away (a soft wall at 0)."""
    for _ in range(episodes):
        x = rng.uniform(0.0, 1.0)
        for _ in range(200):
            action = int(rng.integers(0, 2))
            nxt = min(max(x + (0.05 if action else -0.05) + rng.normal(0, 0.005), 0.0), 1.5)
            crash = nxt >= 1.0
            learner.observe(np.array([x]), action, crash, crash, False)
            if crash:
                break
            x = nxt


@pytest.fixture
def one_torch_thread():
    """As the trainer and the nodes run (configure_torch): two threads on two busy cores are 5x slower."""
    previous = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(previous)


def test_at_the_same_state_the_command_toward_the_wall_is_the_dangerous_one(one_torch_thread):
    config = FearConfig(fear_radius=2, holdout_fraction=0.0, fear_batch_size=64, fear_learning_rate=3e-3)
    fear = CommandFearLearner(CommonConfig(hidden_sizes=[32], seed=3), config, 1, CommandEncoding.discrete(2), CPU)
    wall_episodes(fear, 150, np.random.default_rng(3))
    assert len(fear.buffers.danger) > 100 and len(fear.buffers.safe) > 1000
    for step in range(1, 1001):
        fear.train_step(step)
    near, far = np.array([0.96]), np.array([0.3])
    toward_near, away_near = fear.model.score_candidates(near, np.array([1, 0]))
    toward_far, away_far = fear.model.score_candidates(far, np.array([1, 0]))
    # Same state, different commands: this is what F(s) cannot say.
    assert toward_near - away_near > 0.4, (toward_near, away_near)
    assert toward_near > 0.7 and away_far < 0.2 and toward_far < 0.2


# --- in process: F(s, u) next to F(s), and nothing else changes -------------------------------------


@pytest.mark.slow
def test_turning_it_on_leaves_metrics_byte_identical_and_checkpoints_it(tmp_path):
    base = load_experiment(CONFIG_DIR / "adventure_seeker.yaml")
    base = dataclasses.replace(
        base, agent=dataclasses.replace(base.agent, total_steps=1500, learning_starts=200, checkpoint_interval=0)
    )
    on = dataclasses.replace(base, fear=dataclasses.replace(base.fear, command_fear=True))
    summary_off = Trainer(base, tmp_path / "off").run(progress=False)
    trainer = Trainer(on, tmp_path / "on")
    summary_on = trainer.run(progress=False)
    assert (tmp_path / "on" / "metrics.csv").read_bytes() == (tmp_path / "off" / "metrics.csv").read_bytes()
    assert len(list(csv.reader((tmp_path / "on" / "metrics.csv").open()))) > 2
    assert summary_on["fear_updates"] == summary_off["fear_updates"]
    assert summary_on["command_fear_updates"] > 0 and "command_fear_updates" not in summary_off
    payload = load_checkpoint(tmp_path / "on" / FEAR_CHECKPOINT, FEAR_FORMAT)
    assert COMMAND_FEAR_KEY in payload and COMMAND_FEAR_KEY not in load_checkpoint(tmp_path / "off" / FEAR_CHECKPOINT)
    # F(s) in fear.pt is the same network either way.
    off_model = load_checkpoint(tmp_path / "off" / FEAR_CHECKPOINT)["fear"]["model"]["network"]
    for name, tensor in payload["fear"]["model"]["network"].items():
        assert torch.equal(tensor, off_model[name])
    # Resume restores F(s, u) with its buffers.
    resumed = Trainer(on, tmp_path / "resumed")
    resumed.resume(tmp_path / "on")
    restored, original = resumed.learners.command_fear, trainer.learners.command_fear
    assert restored.updates == original.updates
    assert np.array_equal(restored.model.flat_parameters(), original.model.flat_parameters())
    assert len(restored.buffers.danger) == len(original.buffers.danger) > 0


def test_in_process_twist_encoding_is_a_config_error(tmp_path):
    base = load_experiment(CONFIG_DIR / "adventure_seeker.yaml")
    twist = dataclasses.replace(base, fear=dataclasses.replace(base.fear, command_fear=True, command_encoding="twist"))
    with pytest.raises(ConfigError, match="discrete"):
        Trainer(twist, tmp_path)
