"""apply_updates: one backward and one fused Adam call over independent losses, bit for bit the plain calls."""

import copy
import io

import numpy as np
import pytest
import torch
from torch import nn

from fear_ros.core.gradient_step import (
    PendingUpdate,
    apply_updates,
    clip_coefficient,
    clip_gradients,
    is_plain_fused_adam,
)
from fear_ros.core.networks import build_mlp


def network(seed: int, outputs: int) -> nn.Module:
    torch.manual_seed(seed)
    return build_mlp(4, [16], outputs)


def q_loss(net: nn.Module, inputs: torch.Tensor) -> torch.Tensor:
    # Large targets: the gradient norm is far above the clip, so the clip changes the step.
    return nn.functional.smooth_l1_loss(net(inputs).max(dim=1).values, torch.full((len(inputs),), 50.0))


def fear_loss(net: nn.Module, inputs: torch.Tensor) -> torch.Tensor:
    labels = (inputs[:, 0] > 0).float()
    return nn.functional.binary_cross_entropy_with_logits(net(inputs).squeeze(-1), labels)


def plain_step(loss: torch.Tensor, optimizer: torch.optim.Optimizer, max_grad_norm: float) -> None:
    optimizer.zero_grad(set_to_none=True)
    loss.backward()
    if max_grad_norm > 0:
        nn.utils.clip_grad_norm_([p for g in optimizer.param_groups for p in g["params"]], max_grad_norm)
    optimizer.step()


def same(a: nn.Module, b: nn.Module) -> bool:
    return all(torch.equal(x, y) for x, y in zip(a.parameters(), b.parameters(), strict=True))


@pytest.mark.parametrize("fear_lr", [1e-3, 3e-3])  # one shared kernel call, and one per learning rate
def test_joint_update_equals_separate_plain_updates_bit_for_bit(fear_lr):
    q, fear = network(0, 2), network(1, 1)
    q_ref, fear_ref = copy.deepcopy(q), copy.deepcopy(fear)
    optimizers = [
        torch.optim.Adam(q.parameters(), lr=1e-3, fused=True),
        torch.optim.Adam(fear.parameters(), fear_lr, fused=True),
    ]
    references = [
        torch.optim.Adam(q_ref.parameters(), lr=1e-3, fused=True),
        torch.optim.Adam(fear_ref.parameters(), lr=fear_lr, fused=True),
    ]
    generator = torch.Generator().manual_seed(2)
    for step in range(30):
        inputs = torch.randn(32, 4, generator=generator)
        updates = [PendingUpdate(q_loss(q, inputs), optimizers[0], 10.0)]
        if step % 3:  # the fear update is sometimes not due: its step count falls behind Q's
            updates.append(PendingUpdate(fear_loss(fear, inputs), optimizers[1]))
            plain_step(fear_loss(fear_ref, inputs), references[1], 0.0)
        plain_step(q_loss(q_ref, inputs), references[0], 10.0)
        apply_updates(updates)
    assert same(q, q_ref) and same(fear, fear_ref)
    assert not same(q, network(0, 2))
    for optimizer, reference in zip(optimizers, references, strict=True):
        mine, theirs = optimizer.state_dict()["state"], reference.state_dict()["state"]
        assert mine.keys() == theirs.keys()
        for key, state in mine.items():
            assert all(torch.equal(value, theirs[key][name]) for name, value in state.items())
    assert optimizers[1].state_dict()["state"][0]["step"].item() == 20


def test_loaded_optimizer_state_is_what_the_next_step_uses():
    """A checkpoint loaded into a stepped optimizer replaces its moments: the fast path must follow."""
    net, reference = network(0, 2), network(0, 2)
    optimizer = torch.optim.Adam(net.parameters(), lr=1e-2, fused=True)
    plain = torch.optim.Adam(reference.parameters(), lr=1e-2, fused=True)
    inputs = torch.randn(16, 4, generator=torch.Generator().manual_seed(3))
    for _ in range(3):
        plain_step(q_loss(reference, inputs), plain, 0.0)
    saved_net, saved_plain = copy.deepcopy(reference.state_dict()), copy.deepcopy(plain.state_dict())
    apply_updates([PendingUpdate(q_loss(net, inputs), optimizer)])  # a plan built on other moments
    net.load_state_dict(saved_net)
    optimizer.load_state_dict(saved_plain)
    for _ in range(2):
        apply_updates([PendingUpdate(q_loss(net, inputs), optimizer)])
        plain_step(q_loss(reference, inputs), plain, 0.0)
    assert same(net, reference)
    assert optimizer.state_dict()["state"][0]["step"].item() == 5


def test_step_counts_of_the_fast_path_save_load_and_count_under_torch_step():
    """The fast path keeps each parameter's step count as an element of one tensor: a checkpoint of it
    (torch.save, weights-only load) continues exactly, and torch's own step() counts the same tensors."""
    net, reference = network(0, 2), network(0, 2)
    optimizer = torch.optim.Adam(net.parameters(), lr=1e-2, fused=True)
    plain = torch.optim.Adam(reference.parameters(), lr=1e-2, fused=True)
    inputs = torch.randn(16, 4, generator=torch.Generator().manual_seed(4))
    for _ in range(2):
        apply_updates([PendingUpdate(q_loss(net, inputs), optimizer)])
        plain_step(q_loss(reference, inputs), plain, 0.0)
    saved = io.BytesIO()
    torch.save(optimizer.state_dict(), saved)
    saved.seek(0)
    restored_net = copy.deepcopy(net)
    restored = torch.optim.Adam(restored_net.parameters(), lr=1e-2, fused=True)
    restored.load_state_dict(torch.load(saved, weights_only=True))
    for _ in range(2):
        apply_updates([PendingUpdate(q_loss(restored_net, inputs), restored)])
        plain_step(q_loss(reference, inputs), plain, 0.0)
    assert same(restored_net, reference)
    net[-1].bias.requires_grad_(False)  # no gradient: torch's step() skips it, the others count on
    apply_updates([PendingUpdate(q_loss(net, inputs), optimizer)])
    assert [state["step"].item() for state in optimizer.state_dict()["state"].values()] == [3.0, 3.0, 3.0, 2.0]


def test_clip_gradients_is_clip_grad_norm_bit_for_bit():
    gradients = [torch.randn(16, 4) * 30, torch.randn(16) * 30, torch.randn(2, 16)]
    expected = [g.clone() for g in gradients]
    parameters = [nn.Parameter(torch.zeros_like(g)) for g in expected]
    for parameter, gradient in zip(parameters, expected, strict=True):
        parameter.grad = gradient
    nn.utils.clip_grad_norm_(parameters, 10.0)
    clip_gradients(gradients, 10.0)
    assert all(torch.equal(a, p.grad) for a, p in zip(gradients, parameters, strict=True))
    assert torch.linalg.vector_norm(torch.cat([g.flatten() for g in gradients])).item() == pytest.approx(10.0, rel=1e-5)


def test_other_optimizers_take_their_own_step():
    net = network(0, 2)
    rmsprop = torch.optim.RMSprop(net.parameters(), lr=1e-2)
    unfused = torch.optim.Adam(network(1, 2).parameters(), lr=1e-2, fused=False)
    assert not is_plain_fused_adam(rmsprop) and not is_plain_fused_adam(unfused)
    assert is_plain_fused_adam(torch.optim.Adam(net.parameters(), fused=True))
    reference = copy.deepcopy(net)
    reference_rmsprop = torch.optim.RMSprop(reference.parameters(), lr=1e-2)
    inputs = torch.randn(8, 4)
    apply_updates([PendingUpdate(q_loss(net, inputs), rmsprop, 1.0)])
    plain_step(q_loss(reference, inputs), reference_rmsprop, 1.0)
    assert same(net, reference) and not same(net, network(0, 2))


def test_clip_coefficient_on_the_host_is_torch_float32_arithmetic_bit_for_bit():
    # Norms over many magnitudes, the clip boundary itself and its float32 neighbours, zero, inf and NaN.
    generator = np.random.default_rng(0)
    boundary = np.float32(10.0) - np.float32(1e-6)
    norms = np.concatenate(
        [
            np.float32(10.0) ** generator.uniform(-8, 8, 20_000).astype(np.float32),
            np.nextafter(boundary, np.float32(np.inf)) * np.ones(1, np.float32),
            np.array([boundary, np.nextafter(boundary, np.float32(0)), 0.0, np.inf, np.nan], np.float32),
        ]
    )
    for max_norm in (10.0, 0.5, 1e3):
        expected = (max_norm / (torch.from_numpy(norms) + 1e-6)).numpy()
        host = np.array([clip_coefficient(float(norm), max_norm) for norm in norms], np.float32)
        assert host.tobytes() == expected.tobytes()


@pytest.mark.parametrize("scale", [1e-3, 30.0, float("nan")])  # no clip (the multiply skipped), a clip, NaN
def test_clip_gradients_matches_clip_grad_norm_below_and_above_the_norm(scale):
    gradients = [torch.randn(16, 4) * scale, torch.randn(16) * scale]
    parameters = [nn.Parameter(torch.zeros_like(g)) for g in gradients]
    for parameter, gradient in zip(parameters, gradients, strict=True):
        parameter.grad = gradient.clone()
    nn.utils.clip_grad_norm_(parameters, 10.0)
    clip_gradients(gradients, 10.0)
    assert all(a.numpy().tobytes() == p.grad.numpy().tobytes() for a, p in zip(gradients, parameters, strict=True))


def test_the_unit_gradient_given_to_backward_is_never_written():
    # A loss that is a parameter itself hands d loss straight to the parameter's gradient, which the clip
    # then scales in place: the unit the next update starts from must still be 1.
    weights = [nn.Parameter(torch.tensor(2.0)) for _ in range(2)]
    optimizers = [torch.optim.Adam([w], lr=0.1, fused=True) for w in weights]
    for _ in range(3):
        apply_updates([PendingUpdate(weights[0], optimizers[0], 0.5)])
        plain_step(weights[1], optimizers[1], 0.5)
        assert torch.equal(weights[0].grad, weights[1].grad) and torch.equal(weights[0], weights[1])
    assert weights[0].grad.item() == pytest.approx(0.5)


def test_a_loss_that_is_not_a_scalar_is_refused():
    net = network(0, 2)
    optimizer = torch.optim.Adam(net.parameters(), lr=1e-3, fused=True)
    with pytest.raises(ValueError, match="scalar"):
        apply_updates([PendingUpdate(net(torch.randn(8, 4)).sum(dim=1), optimizer)])
