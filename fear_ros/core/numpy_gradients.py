"""Gradients of a CPU MLP computed in numpy: the Q update and F's update without torch's per-op cost.

On CartPole's networks (4 -> 128 -> 2 and 4 -> 128 -> 1, batch 32) one torch op costs 5-10 µs of dispatch,
autograd bookkeeping included, for a few hundred flops; a numpy op on the same arrays costs 1-4 µs. A Q update
and an F update together are ~60 ops: with their forward and backward passes in numpy, the two updates and their
shared Adam step take ~570 µs of CPU against ~970 through torch (BENCHMARKS.md, "The MLP updates in numpy"),
and the CartPole trainer's whole step 0.62 ms against 1.1. The gradients are written into
the parameters' ``.grad``, so torch still clips them and makes the (fused Adam) step, and the parameters,
optimizer state and checkpoints are torch's as before.

The arithmetic is torch's (the same formulas for ReLU's, Huber's and BCE's backward), but numpy's matrix
products sum in another order than torch's, so results agree to float32 rounding (``tests/test_numpy_gradients.py``
checks 1e-5), not bit for bit. Every learner that runs the same network takes the same path (the trainer,
agent_node, fear_node), so the pipeline still learns exactly as the trainer does. A CNN, a GPU or any other
layer keeps torch's autograd: :meth:`MLPGradients.of` returns None for them.
"""

from __future__ import annotations

import numpy as np
import torch
from torch import nn

from fear_ros.core.networks import NumpyMLP


class MLPGradients:
    """Backpropagation through a CPU float32 Flatten/Linear/ReLU network, into its parameters' ``.grad``.

    Each parameter gets one gradient tensor for the network's life; :meth:`backward_from` overwrites it through
    a numpy view and assigns it to ``.grad`` (an optimizer's ``zero_grad`` may have set that to None).
    """

    def __init__(self, forward: NumpyMLP) -> None:
        self.forward = forward
        linears = [layer for layer in forward.network.children() if isinstance(layer, nn.Linear)]
        self._parameters = [(layer.weight, layer.bias) for layer in linears]
        self._gradients = [(torch.zeros_like(weight), torch.zeros_like(bias)) for weight, bias in self._parameters]
        self._views = [(weight.numpy(), bias.numpy()) for weight, bias in self._gradients]

    @classmethod
    def of(cls, network: nn.Module) -> MLPGradients | None:
        """The numpy backward of ``network``, or None where torch's autograd must do it (a CNN, a GPU)."""
        forward = NumpyMLP.of(network)
        return None if forward is None else cls(forward)

    @classmethod
    def refreshed(cls, gradients: MLPGradients | None, network: nn.Module) -> MLPGradients | None:
        """``gradients`` while its forward still matches ``network`` (no parameter got new memory), else anew."""
        if gradients is not None and gradients.forward.matches(network):
            return gradients
        return cls.of(network)

    def activations(self, inputs: np.ndarray) -> list[np.ndarray]:
        """The input of every Linear layer, then the network's output (what the backward pass reads)."""
        hidden = np.asarray(inputs, dtype=np.float32).reshape(len(inputs), -1)
        kept = [hidden]
        for layer in self.forward.layers:
            if layer is None:
                # In place: the kept Linear output becomes ReLU's output, the next Linear's input.
                np.maximum(hidden, 0.0, out=hidden)
            else:
                hidden = hidden @ layer[0]
                hidden += layer[1]
                kept.append(hidden)
        return kept

    def backward_from(self, activations: list[np.ndarray], output_gradient: np.ndarray) -> None:
        """Write d loss / d parameters into ``.grad``, given ``activations`` and d loss / d output.

        ReLU's backward passes the gradient where its output is positive (torch's ``threshold_backward``).
        """
        gradient = output_gradient
        linear_index = len(self._views) - 1
        for position in range(len(self.forward.layers) - 1, -1, -1):
            layer = self.forward.layers[position]
            if layer is None:
                gradient = gradient * (activations[linear_index + 1] > 0)
                continue
            weight_gradient, bias_gradient = self._views[linear_index]
            np.matmul(gradient.T, activations[linear_index], out=weight_gradient)
            gradient.sum(axis=0, out=bias_gradient)
            if linear_index > 0:
                gradient = gradient @ layer[0].T
            linear_index -= 1
        for (weight, bias), (weight_gradient, bias_gradient) in zip(self._parameters, self._gradients, strict=True):
            weight.grad = weight_gradient
            bias.grad = bias_gradient


def smooth_l1_loss_of_taken(
    q_values: np.ndarray, actions: np.ndarray, targets: np.ndarray
) -> tuple[np.float32, np.ndarray]:
    """Huber loss (beta 1, mean) of Q(s, a_taken) against ``targets``, and its gradient w.r.t. ``q_values``.

    ``torch.nn.functional.smooth_l1_loss(q_values.gather(1, actions[:, None]).squeeze(1), targets)``'s value and
    backward: the difference where it is within (-1, 1), its sign outside, times 1 / n.
    """
    rows = np.arange(len(actions))
    difference = q_values[rows, actions] - targets
    magnitude = np.abs(difference)
    loss = mean(np.where(magnitude < 1.0, 0.5 * difference * difference, magnitude - 0.5))
    gradient = np.zeros_like(q_values)
    gradient[rows, actions] = np.clip(difference, -1.0, 1.0) * np.float32(1.0 / len(actions))
    return loss, gradient


def binary_cross_entropy_with_logits(logits: np.ndarray, labels: np.ndarray) -> tuple[np.float32, np.ndarray]:
    """Mean BCE of single-logit outputs ``(n, 1)`` against 0/1 ``labels``, and its gradient w.r.t. ``logits``.

    ``torch.nn.functional.binary_cross_entropy_with_logits(logits.squeeze(-1), labels)``'s value (the
    overflow-free form) and backward, ``(sigmoid(x) - y) / n``.
    """
    x = logits[:, 0]
    with np.errstate(over="ignore"):
        loss = mean(np.maximum(x, 0.0) - x * labels + np.log1p(np.exp(-np.abs(x))))
        probabilities = 1.0 / (1.0 + np.exp(-x))
    gradient = ((probabilities - labels) * np.float32(1.0 / len(labels)))[:, None]
    return loss, gradient


def mean(values: np.ndarray) -> np.float32:
    """The float32 mean of a 1-d array (``ndarray.mean``'s Python wrapper costs more than the sum here)."""
    return np.add.reduce(values) / np.float32(len(values))


def loss_tensor(loss: np.float32) -> torch.Tensor:
    """A numpy loss as the 0-d float32 tensor a :class:`~fear_ros.core.gradient_step.PendingUpdate` carries
    (``torch.from_numpy`` of a 0-d array: a quarter of ``torch.tensor``'s cost)."""
    return torch.from_numpy(np.array(loss, dtype=np.float32))
