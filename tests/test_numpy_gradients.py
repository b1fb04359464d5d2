"""The numpy MLP updates against torch's autograd: the same losses and gradients to float32 rounding."""

import copy

import numpy as np
import pytest
import torch
from torch import nn

from fear_ros.core.fear import FearModel
from fear_ros.core.gradient_step import PendingUpdate, apply_updates
from fear_ros.core.networks import NatureCNN, build_mlp
from fear_ros.core.numpy_gradients import MLPGradients, binary_cross_entropy_with_logits, smooth_l1_loss_of_taken
from tests.test_dqn import filled_agent, small_fear

RNG = np.random.default_rng(7)
STATES = RNG.normal(size=(32, 4)).astype(np.float32) * 3  # wide enough that some Huber differences pass 1
ACTIONS = RNG.integers(0, 3, size=32)
TARGETS = RNG.normal(size=32).astype(np.float32) * 3
LABELS = np.concatenate([np.ones(16, np.float32), np.zeros(16, np.float32)])


def torch_gradients(network: nn.Module, loss: torch.Tensor) -> list[np.ndarray]:
    network.zero_grad(set_to_none=True)
    loss.backward()
    return [p.grad.numpy().copy() for p in network.parameters()]


def numpy_gradients(network: nn.Module) -> list[np.ndarray]:
    return [p.grad.numpy().copy() for p in network.parameters()]


def assert_close(numpy_values: list[np.ndarray], torch_values: list[np.ndarray]) -> None:
    for ours, theirs in zip(numpy_values, torch_values, strict=True):
        np.testing.assert_allclose(ours, theirs, rtol=1e-5, atol=1e-6)


@pytest.mark.parametrize("hidden_sizes", [[128], [64, 32]])
def test_huber_loss_of_the_taken_action_and_its_gradients_match_torch(hidden_sizes: list[int]) -> None:
    network = build_mlp(4, hidden_sizes, 3)
    gradients = MLPGradients.of(network)
    activations = gradients.activations(STATES)
    loss, output_gradient = smooth_l1_loss_of_taken(activations[-1], ACTIONS, TARGETS)
    gradients.backward_from(activations, output_gradient)
    ours = numpy_gradients(network)

    q_taken = network(torch.from_numpy(STATES)).gather(1, torch.from_numpy(ACTIONS)[:, None]).squeeze(1)
    reference = nn.functional.smooth_l1_loss(q_taken, torch.from_numpy(TARGETS))
    differences = (q_taken - torch.from_numpy(TARGETS)).abs()
    assert (differences < 1).any() and (differences > 1).any(), "both branches of the Huber loss are exercised"
    assert loss == pytest.approx(float(reference.detach()), rel=1e-6)
    assert_close(ours, torch_gradients(network, reference))


@pytest.mark.parametrize("hidden_sizes", [[128], [64, 32]])
def test_binary_cross_entropy_and_its_gradients_match_torch(hidden_sizes: list[int]) -> None:
    network = build_mlp(4, hidden_sizes, 1)
    gradients = MLPGradients.of(network)
    activations = gradients.activations(STATES)
    loss, output_gradient = binary_cross_entropy_with_logits(activations[-1], LABELS)
    gradients.backward_from(activations, output_gradient)
    ours = numpy_gradients(network)

    logits = network(torch.from_numpy(STATES)).squeeze(-1)
    reference = nn.functional.binary_cross_entropy_with_logits(logits, torch.from_numpy(LABELS))
    assert loss == pytest.approx(float(reference.detach()), rel=1e-6)
    assert_close(ours, torch_gradients(network, reference))


def test_bce_of_large_logits_stays_finite() -> None:
    logits = np.array([[200.0], [-200.0], [0.0]], np.float32)
    loss, gradient = binary_cross_entropy_with_logits(logits, np.array([0.0, 1.0, 1.0], np.float32))
    reference = nn.functional.binary_cross_entropy_with_logits(
        torch.from_numpy(logits[:, 0]), torch.tensor([0.0, 1.0, 1.0])
    )
    assert np.isfinite(loss) and loss == pytest.approx(float(reference.detach()), rel=1e-6)
    np.testing.assert_allclose(gradient[:, 0], [1 / 3, -1 / 3, -0.5 / 3], rtol=1e-6)


def test_the_agents_q_update_is_the_torch_update_on_the_same_batch() -> None:
    """DQNAgent's numpy path: the batch torch would sample, its IF targets with F(s'), Huber, the gradients."""
    agent = filled_agent(fear_factor=3.0, phase_in_steps=1, gamma=0.9)
    fear = small_fear()
    replay_state = copy.deepcopy(agent.replay.rng.bit_generator.state)
    update = agent.pending_update(1, fear)
    assert update.gradients_ready
    ours = numpy_gradients(agent.q_network)

    agent.replay.rng.bit_generator.state = replay_state
    batch = agent.replay.sample(agent.config.batch_size, torch.device("cpu"))
    targets = agent.compute_targets(batch, fear, agent.fear_factor(1))
    q_taken = agent.q_network(batch.observations).gather(1, batch.actions[:, None]).squeeze(1)
    reference = nn.functional.smooth_l1_loss(q_taken, targets)
    assert float(update.loss) == pytest.approx(float(reference.detach()), rel=1e-5)
    assert_close(ours, torch_gradients(agent.q_network, reference))


def test_double_dqn_targets_take_the_online_argmax_in_numpy_too() -> None:
    agent = filled_agent(double_dqn=True, fear_factor=0.0)
    with torch.no_grad():
        for p in agent.target_network.parameters():
            p.add_(0.5)  # the two networks disagree
    replay_state = copy.deepcopy(agent.replay.rng.bit_generator.state)
    update = agent.pending_update(1, None)
    agent.replay.rng.bit_generator.state = replay_state
    batch = agent.replay.sample(agent.config.batch_size, torch.device("cpu"))
    q_taken = agent.q_network(batch.observations).gather(1, batch.actions[:, None]).squeeze(1)
    reference = nn.functional.smooth_l1_loss(q_taken, agent.compute_targets(batch, None, 0.0))
    assert float(update.loss) == pytest.approx(float(reference.detach()), rel=1e-5)


def test_the_fear_models_update_is_the_torch_update() -> None:
    model = FearModel((4,), "float32", [128], 1e-3, seed=2, device=torch.device("cpu"))
    danger, safe = STATES[:16], STATES[16:]
    update = model.pending_update(danger, safe)
    assert update.gradients_ready
    ours = numpy_gradients(model.network)
    reference = model.loss(danger, safe)
    assert float(update.loss) == pytest.approx(float(reference.detach()), rel=1e-6)
    assert_close(ours, torch_gradients(model.network, reference))


def test_numpy_and_torch_updates_learn_alike_over_many_steps() -> None:
    """Forty Adam steps of the numpy update stay within float rounding of torch's own."""
    ours = FearModel((4,), "float32", [128], 1e-2, seed=2, device=torch.device("cpu"))
    theirs = copy.deepcopy(ours)
    optimizer = theirs.optimizer
    for _ in range(40):
        danger, safe = RNG.normal(size=(16, 4)).astype(np.float32) + 1, RNG.normal(size=(16, 4)).astype(np.float32)
        apply_updates([ours.pending_update(danger, safe)])
        optimizer.zero_grad(set_to_none=True)
        theirs.loss(danger, safe).backward()
        optimizer.step()
    for mine, reference in zip(ours.network.parameters(), theirs.network.parameters(), strict=True):
        np.testing.assert_allclose(mine.detach().numpy(), reference.detach().numpy(), rtol=1e-4, atol=1e-5)


def test_ready_gradients_skip_the_backward_beside_a_torch_loss() -> None:
    """One update from numpy gradients and one from a torch loss in one apply_updates: each steps as if alone."""
    numpy_net, torch_net = build_mlp(4, [8], 1), build_mlp(4, [8], 2)
    numpy_opt = torch.optim.Adam(numpy_net.parameters(), 1e-2, fused=True)
    torch_opt = torch.optim.Adam(torch_net.parameters(), 1e-2, fused=True)
    numpy_alone, torch_alone = copy.deepcopy(numpy_net), copy.deepcopy(torch_net)
    gradients = MLPGradients.of(numpy_net)
    activations = gradients.activations(STATES)
    loss, output_gradient = binary_cross_entropy_with_logits(activations[-1], LABELS)
    gradients.backward_from(activations, output_gradient)
    torch_loss = torch_net(torch.from_numpy(STATES)).pow(2).mean()
    apply_updates(
        [PendingUpdate(torch.tensor(loss), numpy_opt, 0.1, gradients_ready=True), PendingUpdate(torch_loss, torch_opt)]
    )

    alone_opt = torch.optim.Adam(numpy_alone.parameters(), 1e-2, fused=True)
    alone_opt.zero_grad()
    nn.functional.binary_cross_entropy_with_logits(
        numpy_alone(torch.from_numpy(STATES)).squeeze(-1), torch.from_numpy(LABELS)
    ).backward()
    nn.utils.clip_grad_norm_(numpy_alone.parameters(), 0.1)
    alone_opt.step()
    torch_alone_opt = torch.optim.Adam(torch_alone.parameters(), 1e-2, fused=True)
    torch_alone(torch.from_numpy(STATES)).pow(2).mean().backward()
    torch_alone_opt.step()
    for mine, reference in zip(numpy_net.parameters(), numpy_alone.parameters(), strict=True):
        np.testing.assert_allclose(mine.detach().numpy(), reference.detach().numpy(), rtol=1e-5, atol=1e-6)
    for mine, reference in zip(torch_net.parameters(), torch_alone.parameters(), strict=True):
        assert torch.equal(mine, reference)


def test_a_cnn_keeps_torch_autograd_and_new_parameter_memory_rebuilds_the_views() -> None:
    assert MLPGradients.of(NatureCNN(4, 84, 84, 1)) is None
    network = build_mlp(4, [8], 1)
    gradients = MLPGradients.of(network)
    assert MLPGradients.refreshed(gradients, network) is gradients
    nn.utils.vector_to_parameters(torch.zeros(sum(p.numel() for p in network.parameters())), network.parameters())
    rebuilt = MLPGradients.refreshed(gradients, network)
    assert rebuilt is not gradients
    activations = rebuilt.activations(STATES)
    assert np.all(activations[-1] == 0)  # the views read the new (zero) parameters
