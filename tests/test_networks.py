"""The Nature CNN's fast input path computes the network of Mnih et al. exactly as the plain NCHW one does."""

import torch
from torch import nn

from fear_ros.core.networks import NatureCNN, scaled_pixels


def plain_forward(network: NatureCNN, observations: torch.Tensor) -> torch.Tensor:
    """The textbook forward: NCHW floats ``observations.float() / 255`` through the same layers."""
    return network.head(network.conv(observations.float() / 255.0))


def stacks(batch: int, seed: int = 0) -> torch.Tensor:
    generator = torch.Generator().manual_seed(seed)
    return torch.randint(0, 256, (batch, 4, 84, 84), dtype=torch.uint8, generator=generator)


def test_scaled_pixels_are_the_pixels_over_255() -> None:
    pixels = torch.tensor([[[[0, 255], [51, 102]]]], dtype=torch.uint8)
    scaled = scaled_pixels(pixels)
    assert scaled.dtype == torch.float32
    assert torch.equal(scaled, torch.tensor([[[[0.0, 1.0], [0.2, 0.4]]]]))
    batch = stacks(3)
    assert torch.equal(scaled_pixels(batch), batch.float() / 255.0)


def test_cpu_batches_come_out_channels_last_and_single_stacks_contiguous() -> None:
    assert scaled_pixels(stacks(2)).is_contiguous(memory_format=torch.channels_last)
    single = scaled_pixels(stacks(1)[0])  # (C, H, W): no batch dimension to reorder
    assert single.is_contiguous()


def test_outputs_and_gradients_match_the_plain_nchw_network() -> None:
    torch.manual_seed(0)
    network = NatureCNN(4, 84, 84, 18)
    observations = stacks(32)
    targets = torch.randn(32, 18, generator=torch.Generator().manual_seed(1))

    def gradients(forward: torch.Tensor) -> list[torch.Tensor]:
        network.zero_grad()
        nn.functional.smooth_l1_loss(forward, targets).backward()
        return [p.grad.clone() for p in network.parameters()]

    fast, plain = network(observations), plain_forward(network, observations)
    torch.testing.assert_close(fast, plain, rtol=1e-5, atol=1e-6)
    for fast_grad, plain_grad in zip(
        gradients(network(observations)), gradients(plain_forward(network, observations)), strict=True
    ):
        torch.testing.assert_close(fast_grad, plain_grad, rtol=1e-4, atol=1e-7)


def test_parameters_and_gradients_stay_contiguous_for_flat_snapshots() -> None:
    network = NatureCNN(4, 84, 84, 1)
    network(stacks(4)).sum().backward()
    assert all(p.is_contiguous() and p.grad.is_contiguous() for p in network.parameters())
    vector = nn.utils.parameters_to_vector(network.parameters())  # what a fear snapshot carries
    assert vector.numel() == sum(p.numel() for p in network.parameters())
