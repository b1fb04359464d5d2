"""The fear model: balanced BCE updates learn to separate danger from safe; snapshots round-trip."""

import numpy as np
import pytest
import torch

from fear_ros.config import CommonConfig, FearConfig
from fear_ros.core.fear import FearLearner, FearModel


def test_fear_model_learns_a_separable_danger_region():
    model = FearModel((1,), "float32", [32], 1e-2, seed=0, device=torch.device("cpu"))
    rng = np.random.default_rng(0)
    for _ in range(300):
        danger = rng.uniform(0.9, 1.0, size=(16, 1)).astype(np.float32)
        safe = rng.uniform(0.0, 0.8, size=(16, 1)).astype(np.float32)
        model.update(danger, safe)
    scores = model.score(np.array([[0.2], [0.5], [0.95]], np.float32))
    assert scores[0] < 0.2 and scores[1] < 0.3 and scores[2] > 0.8
    assert torch.all((scores >= 0) & (scores <= 1))


def test_flat_parameter_round_trip_and_size_check():
    a = FearModel((3,), "float32", [8], 1e-3, seed=0, device=torch.device("cpu"))
    b = FearModel((3,), "float32", [8], 1e-3, seed=5, device=torch.device("cpu"))
    states = np.random.default_rng(1).normal(size=(4, 3)).astype(np.float32)
    assert not torch.equal(a.score(states), b.score(states))
    b.load_flat_parameters(a.flat_parameters())
    assert torch.equal(a.score(states), b.score(states))
    with pytest.raises(ValueError, match="parameters"):
        b.load_flat_parameters(np.zeros(3, np.float32))


def test_same_seed_gives_identical_initial_weights():
    a = FearModel((3,), "float32", [8], 1e-3, seed=7, device=torch.device("cpu"))
    torch.manual_seed(123)  # the global RNG must not matter
    b = FearModel((3,), "float32", [8], 1e-3, seed=7, device=torch.device("cpu"))
    assert np.array_equal(a.flat_parameters(), b.flat_parameters())


def test_learner_waits_for_both_buffers_then_trains_balanced():
    learner = FearLearner(
        CommonConfig(hidden_sizes=[8]),
        FearConfig(fear_radius=2, holdout_fraction=0.0),
        (1,),
        "float32",
        torch.device("cpu"),
    )
    for value in range(3):
        learner.record(np.array([value], np.float32), False, False, False)
    assert learner.train_step(1) is None  # D_S has a state but D_D is empty
    learner.record(np.array([9], np.float32), True, True, False)
    assert learner.train_step(2) is not None
    assert learner.updates == 1


def test_score_inputs_is_numpy_for_an_mlp_and_torch_for_pixels():
    """fear_node scores each record with score_inputs: equal to F.score (to 1e-6) for vectors, exactly for pixels."""
    mlp = FearModel((4,), "float32", [128], 1e-3, seed=0, device=torch.device("cpu"))
    states = np.random.default_rng(2).normal(size=(1, 4)).astype(np.float32)
    fast = mlp.score_inputs(states)
    assert mlp._numpy_forward is not None and fast.dtype == np.float32 and fast.shape == (1,)
    assert abs(float(fast[0]) - float(mlp.score(states)[0])) <= 1e-6
    mlp.update(states * 3.0, states)  # an update changes what it scores, with nothing to refresh
    assert abs(float(mlp.score_inputs(states)[0]) - float(mlp.score(states)[0])) <= 1e-6

    cnn = FearModel((4, 84, 84), "uint8", [512], 1e-3, seed=0, device=torch.device("cpu"))
    frames = np.random.default_rng(3).integers(0, 256, size=(1, 4, 84, 84), dtype=np.uint8)
    assert cnn.score_inputs(frames)[0] == cnn.score(frames)[0].item()  # the CNN scales uint8 pixels itself
    assert cnn._numpy_forward is None


def test_score_inputs_takes_read_only_pixels_without_a_warning():
    """Observations decoded from messages are read-only views; torch must get a writable copy, not warn."""
    import warnings

    cnn = FearModel((4, 84, 84), "uint8", [512], 1e-3, seed=0, device=torch.device("cpu"))
    frames = np.zeros((1, 4, 84, 84), np.uint8)
    frames.flags.writeable = False
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert 0.0 <= cnn.score_inputs(frames)[0] <= 1.0
