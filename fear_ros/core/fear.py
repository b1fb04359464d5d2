"""The fear model F: S -> [0, 1], "probability that a catastrophe is at most k_r steps away".

``FearModel`` is the network and its optimiser; ``FearLearner`` adds the danger/safe buffers and
the per-step training rule. The reference trainer and fear_node both run a ``FearLearner``; the
agent keeps a ``FearModel`` replica refreshed from snapshots.
"""

from __future__ import annotations

from collections.abc import Hashable

import numpy as np
import torch
from torch import nn

from fear_ros.config import CommonConfig, FearConfig
from fear_ros.core.buffers import FearBuffers
from fear_ros.core.device import fused_if_supported
from fear_ros.core.gradient_step import PendingUpdate, apply_updates
from fear_ros.core.networks import NumpyMLP, architecture_fingerprint, build_network
from fear_ros.core.numpy_gradients import MLPGradients, binary_cross_entropy_with_logits, loss_tensor
from fear_ros.core.seeding import derive_seed, make_rng


class FearModel:
    """Same architecture as the Q-network but one logit out; trained with binary cross-entropy."""

    def __init__(
        self,
        observation_shape: tuple[int, ...],
        observation_dtype: str,
        hidden_sizes: list[int],
        learning_rate: float,
        seed: int,
        device: torch.device,
        seed_stream: str = "fear_network",
    ) -> None:
        self.device = device
        self.network: nn.Module = build_network(
            observation_shape, observation_dtype, hidden_sizes, 1, derive_seed(seed, seed_stream)
        ).to(device)
        self.optimizer = torch.optim.Adam(self.network.parameters(), lr=learning_rate, **fused_if_supported(device))
        self.fingerprint = architecture_fingerprint(self.network)
        self.num_parameters = sum(p.numel() for p in self.network.parameters())
        self._label_cache: dict[tuple[int, int, bool], torch.Tensor | np.ndarray] = {}
        self._numpy_forward: NumpyMLP | None = None
        #: The update's numpy backward (None: torch's autograd trains, for a CNN or a GPU).
        self._gradients = MLPGradients.of(self.network)

    def _as_tensor(self, states: np.ndarray | torch.Tensor) -> torch.Tensor:
        if isinstance(states, np.ndarray):
            # Observations decoded from messages are read-only views; torch wants writable memory.
            states = torch.from_numpy(states if states.flags.writeable else states.copy())
        return states.to(self.device)

    @torch.no_grad()
    def score(self, states: np.ndarray | torch.Tensor) -> torch.Tensor:
        """F(s) for a batch of states, in [0, 1], on the model's device."""
        return self.fear_of(self._as_tensor(states))

    def _numpy_scorer(self) -> NumpyMLP | None:
        forward = self._numpy_forward = NumpyMLP.refreshed(self._numpy_forward, self.network)
        if forward is not None and forward.num_outputs != 1:
            return None  # the sigmoid score is of a single logit
        return forward

    def score_inputs(self, inputs: np.ndarray) -> np.ndarray:
        """F of a batch of network inputs (states; F(s, u)'s state-command rows), as float32 numpy in [0, 1].

        For the per-message hot paths (fear_node's danger of each record, a shield's candidates): numpy on the
        parameters' memory (:class:`~fear_ros.core.networks.NumpyMLP`) where the network is a CPU float32 MLP,
        within 1e-6 of torch and several times faster on one row; torch otherwise (a CNN, a GPU).
        """
        forward = self._numpy_scorer()
        if forward is not None:
            return forward(inputs)
        return self.torch_score_inputs(inputs)

    @torch.inference_mode()
    def torch_score_inputs(self, inputs: np.ndarray) -> np.ndarray:
        """:meth:`score_inputs` through torch (any device, any architecture; the reference for the numpy path).

        Pixels stay uint8 (the CNN scales them); any other input is float32, as the network's weights.
        """
        inputs = np.ascontiguousarray(inputs, dtype=None if inputs.dtype == np.uint8 else np.float32)
        return torch.sigmoid(self.network(self._as_tensor(inputs)).squeeze(-1)).to("cpu").numpy()

    def fear_of(self, states: torch.Tensor) -> torch.Tensor:
        """F(s) for a batch already on the model's device; records a graph unless the caller is in no_grad.

        For callers already in ``torch.no_grad()`` (the Q targets): :meth:`score` without entering it again.
        """
        return torch.sigmoid(self.network(states).squeeze(-1))

    def loss(self, danger_states: np.ndarray, safe_states: np.ndarray) -> torch.Tensor:
        """The BCE loss of a balanced batch (danger labelled 1, safe 0), its gradient step not yet made."""
        states = self._as_tensor(np.concatenate([danger_states, safe_states]))
        labels = self._labels(len(danger_states), len(safe_states))
        return nn.functional.binary_cross_entropy_with_logits(self.network(states).squeeze(-1), labels)

    def _labels(self, danger: int, safe: int, as_numpy: bool = False) -> torch.Tensor | np.ndarray:
        # Built once per batch split: every update of a run has the same one.
        key = (danger, safe, as_numpy)
        if key not in self._label_cache:
            labels = torch.cat([torch.ones(danger), torch.zeros(safe)])
            self._label_cache[key] = labels.numpy() if as_numpy else labels.to(self.device)
        return self._label_cache[key]

    def pending_update(self, danger_states: np.ndarray, safe_states: np.ndarray) -> PendingUpdate:
        """This batch's update, for :func:`~fear_ros.core.gradient_step.apply_updates` to make with others.

        For a CPU MLP the loss and its gradients are computed in numpy (:mod:`fear_ros.core.numpy_gradients`).
        """
        gradients = self._gradients = MLPGradients.refreshed(self._gradients, self.network)
        if gradients is None:
            return PendingUpdate(self.loss(danger_states, safe_states), self.optimizer)
        activations = gradients.activations(np.concatenate([danger_states, safe_states]))
        labels = self._labels(len(danger_states), len(safe_states), as_numpy=True)
        loss, output_gradient = binary_cross_entropy_with_logits(activations[-1], labels)
        gradients.backward_from(activations, output_gradient)
        return PendingUpdate(loss_tensor(loss), self.optimizer, gradients_ready=True)

    def update(self, danger_states: np.ndarray, safe_states: np.ndarray) -> float:
        """One gradient step on a balanced batch (danger labelled 1, safe 0); returns the BCE loss."""
        update = self.pending_update(danger_states, safe_states)
        apply_updates([update])
        return float(update.loss.detach())

    def flat_parameters(self) -> np.ndarray:
        """All parameters as one float32 vector (what a snapshot message carries)."""
        vector = nn.utils.parameters_to_vector(self.network.parameters())
        return vector.detach().to("cpu", torch.float32).numpy()

    def load_flat_parameters(self, vector: np.ndarray) -> None:
        """Overwrite the parameters from :meth:`flat_parameters` output of the same architecture."""
        vector = np.asarray(vector, dtype=np.float32)
        if vector.shape != (self.num_parameters,):
            raise ValueError(f"fear snapshot has {vector.size} parameters, this model has {self.num_parameters}")
        if not np.all(np.isfinite(vector)):
            raise ValueError("fear snapshot holds NaN or infinite parameters")
        with torch.no_grad():
            nn.utils.vector_to_parameters(torch.from_numpy(vector.copy()).to(self.device), self.network.parameters())

    def copy_from(self, other: FearModel) -> None:
        """Make this replica equal to ``other`` (in-process snapshot)."""
        if other.fingerprint != self.fingerprint:
            raise ValueError(f"a fear model of architecture {other.fingerprint} cannot replace {self.fingerprint}")
        self.network.load_state_dict(other.network.state_dict())

    def state_dict(self) -> dict:
        return {"network": self.network.state_dict(), "optimizer": self.optimizer.state_dict()}

    def load_state_dict(self, state: dict) -> None:
        self.network.load_state_dict(state["network"])
        self.optimizer.load_state_dict(state["optimizer"])


def build_fear_model(
    common: CommonConfig,
    fear: FearConfig,
    observation_shape: tuple[int, ...],
    observation_dtype: str,
    device: torch.device,
) -> FearModel:
    """The fear model every component builds from the same config (identical initial weights)."""
    return FearModel(
        observation_shape, observation_dtype, common.hidden_sizes, fear.fear_learning_rate, common.seed, device
    )


class BalancedLearner:
    """What F(s) and F(s, u) learn alike: D_D and D_S, a model, and one balanced update per env step.

    Subclasses build the buffers, the model and the sampling stream with :meth:`_set_up`.
    """

    def _set_up(self, config: FearConfig, model: FearModel, buffers: FearBuffers, rng: np.random.Generator) -> None:
        self.config = config
        self.model = model
        self.buffers = buffers
        self.rng = rng
        self.updates = 0
        # The latest loss stays a tensor until asked for: no host round trip per update.
        self._last_loss: torch.Tensor | None = None

    @property
    def last_loss(self) -> float | None:
        """BCE loss of the latest update, or None before the first."""
        return None if self._last_loss is None else float(self._last_loss)

    def interrupt(self, source: Hashable = 0) -> None:
        """A record went missing: ``source``'s open window can no longer be labelled."""
        self.buffers.interrupt(source)

    def pending_update(self, step: int) -> PendingUpdate | None:
        """Env step ``step``'s (1-based) update on a balanced batch, to be made by ``apply_updates``.

        None when none is due: before ``fear_warmup_steps``, off ``fear_train_frequency``, or while a
        buffer is empty. The update is counted here; the caller makes it before the next step.
        """
        batch = self.pending_batch(step)
        return None if batch is None else self.update_on(batch)

    def pending_batch(self, step: int) -> tuple[np.ndarray, np.ndarray] | None:
        """The first half of :meth:`pending_update`: the balanced batch (danger, safe), drawn now, if due.

        The update is counted here. The draws are the learner's seeded stream, so they stay on the caller's
        thread, in step order; :meth:`update_on` may then run anywhere
        (:class:`~fear_ros.core.update_thread.UpdateThread`).
        """
        if step < self.config.fear_warmup_steps or not self.buffers.ready():
            return None
        if step % self.config.fear_train_frequency:
            return None
        half = self.config.fear_batch_size // 2
        danger = self.buffers.danger.sample(half, self.rng)
        safe = self.buffers.safe.sample(self.config.fear_batch_size - half, self.rng)
        self.updates += 1
        return danger, safe

    def update_on(self, batch: tuple[np.ndarray, np.ndarray]) -> PendingUpdate:
        """The second half of :meth:`pending_update`: the loss of a batch from :meth:`pending_batch`."""
        update = self.model.pending_update(*batch)
        self._last_loss = update.loss.detach()
        return update

    def train_step(self, step: int) -> float | None:
        """After env step ``step`` (1-based): one update on a balanced batch, if due; returns its loss."""
        update = self.pending_update(step)
        if update is None:
            return None
        apply_updates([update])
        return self.last_loss

    def state_dict(self) -> dict:
        return {
            "buffers": self.buffers.state_dict(),
            "model": self.model.state_dict(),
            "rng": self.rng.bit_generator.state,
            "updates": self.updates,
        }

    def load_state_dict(self, state: dict) -> None:
        """Model first: a checkpoint of another architecture fails before the buffers are touched."""
        self.model.load_state_dict(state["model"])
        self.buffers.load_state_dict(state["buffers"])
        self.rng.bit_generator.state = state["rng"]
        self.updates = int(state["updates"])


class FearLearner(BalancedLearner):
    """D_D, D_S and F together: label each record, then one balanced update per env step."""

    def __init__(
        self,
        common: CommonConfig,
        config: FearConfig,
        observation_shape: tuple[int, ...],
        observation_dtype: str,
        device: torch.device,
    ) -> None:
        buffers = FearBuffers(
            fear_radius=config.fear_radius,
            danger_capacity=config.danger_capacity,
            safe_capacity=config.safe_capacity,
            state_shape=tuple(observation_shape),
            state_dtype=observation_dtype,
            policy=config.buffer_policy,
            seed=derive_seed(common.seed, "holdout"),
            holdout_fraction=config.holdout_fraction,
        )
        model = build_fear_model(common, config, tuple(observation_shape), observation_dtype, device)
        self._set_up(config, model, buffers, make_rng(common.seed, "fear_sampling"))

    def record(
        self, state: np.ndarray, catastrophe: bool, terminated: bool, truncated: bool, source: Hashable = 0
    ) -> list[np.ndarray]:
        """Label one environment record; returns the states it labelled dangerous (:meth:`FearBuffers.record`)."""
        return self.buffers.record(state, catastrophe, terminated, truncated, source)

    def holdout_accuracy(self, threshold: float = 0.5) -> float | None:
        """Balanced accuracy of F on the held-out danger and safe states, or None while either is empty."""
        danger, safe = self.buffers.danger_holdout.contents(), self.buffers.safe_holdout.contents()
        if len(danger) == 0 or len(safe) == 0:
            return None
        true_positive = float((self.model.score(danger) >= threshold).float().mean())
        true_negative = float((self.model.score(safe) < threshold).float().mean())
        return 0.5 * (true_positive + true_negative)
