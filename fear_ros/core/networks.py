"""Network builders shared by the Q-network and the fear model.

The paper uses the same architecture for both, differing only in the output layer:
``num_actions`` Q-values for DQN, a single logit (sigmoid applied by the fear model) for F.
Vector observations get an MLP; uint8 image stacks (C, H, W) get the Nature-DQN CNN.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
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


class NumpyMLP:
    """The forward pass of a CPU float32 Flatten/Linear/ReLU network in numpy, on views of its parameters.

    fear_node scores one state per record, a shield 8 rows per command, and the agent picks each greedy action
    from one row: there torch's per-call dispatch dominates (0.71 ms p50 against numpy's 0.26 on this VM for the
    shield's 8 rows after ~20 ms idle, same numbers to 1e-8; ~100 against ~16 µs for one CartPole action). The
    arrays are views of the parameters' memory, so in-place changes (optimiser steps, ``load_state_dict``,
    hand-set weights) are seen with nothing to refresh; a parameter given new memory (``vector_to_parameters``
    assigns ``.data``) makes :meth:`matches` false and the owner rebuilds (:meth:`refreshed`). The views keep the
    old memory alive, so an address is never reused while it is checked.
    """

    def __init__(self, network: nn.Module, layers: list[tuple[np.ndarray, np.ndarray] | None]) -> None:
        self.network = network
        #: ``(weight.T, bias)`` views per Linear, None per ReLU.
        self.layers = layers
        self._parameters = list(network.parameters())
        self._addresses = [parameter.data_ptr() for parameter in self._parameters]

    @classmethod
    def of(cls, network: nn.Module) -> NumpyMLP | None:
        """The numpy forward of ``network``, or None if it is not a CPU float32 Flatten/Linear/ReLU stack."""
        layers: list[tuple[np.ndarray, np.ndarray] | None] = []
        for layer in network.children():
            if isinstance(layer, nn.Linear):
                weight, bias = layer.weight, layer.bias
                if bias is None or weight.device.type != "cpu" or weight.dtype != torch.float32:
                    return None
                layers.append((weight.detach().numpy().T, bias.detach().numpy()))
            elif isinstance(layer, nn.ReLU):
                layers.append(None)
            elif not (isinstance(layer, nn.Flatten) and layer.start_dim == 1 and layer.end_dim == -1):
                return None
        # The first layer must make new memory (ReLU works in place).
        if not layers or layers[0] is None:
            return None
        return cls(network, layers)

    @classmethod
    def refreshed(cls, forward: NumpyMLP | None, network: nn.Module) -> NumpyMLP | None:
        """``forward`` while it still :meth:`matches` ``network``, else the numpy forward built anew (None for a
        network that has none: a CNN, a GPU)."""
        if forward is not None and forward.matches(network):
            return forward
        return cls.of(network)

    def matches(self, network: nn.Module) -> bool:
        """True while ``network`` is the network this was built from and no parameter has new memory."""
        return network is self.network and all(
            parameter.data_ptr() == address
            for parameter, address in zip(self._parameters, self._addresses, strict=True)
        )

    @property
    def num_outputs(self) -> int:
        """The width of the last layer (1 for a fear model's logit, one per action for a Q-network)."""
        last_linear = next(layer for layer in reversed(self.layers) if layer is not None)
        return last_linear[1].shape[0]

    def outputs(self, inputs: np.ndarray) -> np.ndarray:
        """network(inputs), float32 (n, num_outputs); NaN where torch gives NaN."""
        # Overflow to inf and 0 * inf = NaN are results here (a broken model scores NaN: the shield fails
        # safe), not warnings.
        with np.errstate(over="ignore", invalid="ignore"):
            return self._forward(inputs)

    def __call__(self, inputs: np.ndarray) -> np.ndarray:
        """sigmoid(network(inputs)) of a single-logit network, float32 (n,); NaN where torch gives NaN."""
        with np.errstate(over="ignore", invalid="ignore"):
            return 1.0 / (1.0 + np.exp(-self._forward(inputs)[:, 0]))

    def _forward(self, inputs: np.ndarray) -> np.ndarray:
        hidden = np.asarray(inputs, dtype=np.float32).reshape(len(inputs), -1)
        for layer in self.layers:
            if layer is None:
                np.maximum(hidden, 0.0, out=hidden)
            else:
                hidden = hidden @ layer[0]
                hidden += layer[1]
        return hidden
