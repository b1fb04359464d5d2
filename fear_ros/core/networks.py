"""Network builders shared by the Q-network and the fear model.

The paper uses the same architecture for both, differing only in the output layer:
``num_actions`` Q-values for DQN, a single logit (sigmoid applied by the fear model) for F.
Vector observations get an MLP; uint8 image stacks (C, H, W) get the Nature-DQN CNN.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import nn

from fear_ros.core.spaces import is_image_observation


class NatureCNN(nn.Module):
    """Mnih et al. (2015) torso: three conv layers and a 512-unit layer; pixels scaled from uint8."""

    def __init__(self, in_channels: int, height: int, width: int, num_outputs: int) -> None:
        super().__init__()
        self.conv = nn.Sequential(
            nn.Conv2d(in_channels, 32, kernel_size=8, stride=4),
            nn.ReLU(),
            nn.Conv2d(32, 64, kernel_size=4, stride=2),
            nn.ReLU(),
            nn.Conv2d(64, 64, kernel_size=3, stride=1),
            nn.ReLU(),
            nn.Flatten(),
        )
        with torch.no_grad():
            flat = self.conv(torch.zeros(1, in_channels, height, width)).shape[1]
        self.head = nn.Sequential(nn.Linear(flat, 512), nn.ReLU(), nn.Linear(512, num_outputs))

    def forward(self, observations: torch.Tensor) -> torch.Tensor:
        return self.head(self.conv(scaled_pixels(observations)))


def scaled_pixels(observations: torch.Tensor) -> torch.Tensor:
    """uint8 pixels as float32 in [0, 1], the same values as ``observations.float() / 255``.

    One allocation, one casting copy and an in-place divide: half the time of ``float() / 255``, which
    allocates twice (2.3 -> 1.1 ms for 32 stacks on one CPU thread). A CPU batch comes out channels-last
    (NHWC): oneDNN's convolution backward is ~1.3x faster on it than on NCHW, and the layout changes the
    summation order only, not the network (its parameters stay contiguous, as fear snapshots flatten them).
    """
    channels_last = observations.device.type == "cpu" and observations.dim() == 4
    layout = torch.channels_last if channels_last else torch.contiguous_format
    pixels = torch.empty(observations.shape, dtype=torch.float32, device=observations.device, memory_format=layout)
    pixels.copy_(observations)
    return pixels.div_(255.0)


class MLP(nn.Sequential):
    """``nn.Sequential`` whose forward calls each layer's ``forward`` directly.

    Module hooks are skipped (none is used here): the hook dispatch of ``Module.__call__`` for five
    small layers costs about as much as their arithmetic on a batch of 32 CartPole states.
    """

    def forward(self, inputs: torch.Tensor) -> torch.Tensor:
        for layer in self._modules.values():
            inputs = layer.forward(inputs)
        return inputs


def build_mlp(input_size: int, hidden_sizes: Sequence[int], num_outputs: int) -> MLP:
    """Fully connected ReLU network; the paper's toy problems use one hidden layer of 128 units."""
    layers: list[nn.Module] = [nn.Flatten()]
    previous = input_size
    for width in hidden_sizes:
        layers += [nn.Linear(previous, width), nn.ReLU()]
        previous = width
    layers.append(nn.Linear(previous, num_outputs))
    return MLP(*layers)


def build_network(
    observation_shape: Sequence[int],
    observation_dtype: str,
    hidden_sizes: Sequence[int],
    num_outputs: int,
    seed: int,
) -> nn.Module:
    """Build the architecture for these observations, initialised from ``seed`` alone.

    Seeding here (not from the global RNG) makes a network identical whichever process builds it,
    so the in-process trainer and the ROS nodes start from the same weights.
    """
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        if is_image_observation(observation_shape, observation_dtype):
            channels, height, width = observation_shape
            return NatureCNN(channels, height, width, num_outputs)
        input_size = 1
        for size in observation_shape:
            input_size *= int(size)
        return build_mlp(input_size, hidden_sizes, num_outputs)


def architecture_fingerprint(network: nn.Module) -> str:
    """Short hash of parameter names and shapes: a snapshot for another architecture is refused."""
    import hashlib

    description = ";".join(f"{name}:{tuple(p.shape)}" for name, p in network.named_parameters())
    return hashlib.sha1(description.encode()).hexdigest()[:12]
