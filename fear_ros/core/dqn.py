"""DQN with the intrinsic-fear target (Algorithm 1 of Lipton et al.).

The fear penalty lives in exactly one place, :func:`intrinsic_fear_target`. With fear_factor = 0
it is the plain DQN target, so the baseline and the IF agent share every other line.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Protocol, TypeVar

import numpy as np
import torch
from torch import nn

from fear_ros.config import AgentConfig, CommonConfig
from fear_ros.core.buffers import ReplayBuffer, TransitionBatch
from fear_ros.core.device import fused_if_supported
from fear_ros.core.fear import FearModel
from fear_ros.core.gradient_step import PendingUpdate, apply_updates
from fear_ros.core.networks import NumpyMLP, build_network
from fear_ros.core.numpy_gradients import MLPGradients, loss_tensor, smooth_l1_loss_of_taken
from fear_ros.core.schedules import is_due, linear_schedule, phased_fear_factor
from fear_ros.core.seeding import derive_seed, make_rng
from fear_ros.records import Transition


class FearScorer(Protocol):
    """Computes F(s') for the Q targets somewhere else (:class:`~fear_ros.core.update_thread.UpdateThread`)."""

    def score(self, model: FearModel, states: torch.Tensor) -> Callable[[], torch.Tensor]:
        """Start ``model.score(states)``; the returned call waits for its result."""


Array = TypeVar("Array", torch.Tensor, np.ndarray)


def intrinsic_fear_target(
    rewards: Array,
    no_bootstrap: Array,
    catastrophes: Array,
    next_values: Array,
    next_fear: Array,
    gamma: float,
    fear_factor: float,
) -> Array:
    """The Q-learning target y with the fear penalty (docs/algorithm.md, The Q target).

    - terminal with catastrophe:    y = r - lambda_t
    - terminal without catastrophe: y = r
    - otherwise (truncation too):   y = r + gamma * max_a' Q_target(s', a') - lambda_t * F(s')

    The paper's non-terminal branch writes lambda, not lambda_t; we read that as a typo and use
    the phased-in lambda_t in both branches. Tensors or numpy arrays (the numpy MLP update), float32 alike.
    """
    where = torch.where if isinstance(rewards, torch.Tensor) else np.where
    terminal = where(catastrophes, rewards - fear_factor, rewards)
    bootstrapped = rewards + gamma * next_values - fear_factor * next_fear
    return where(no_bootstrap, terminal, bootstrapped)


#: The largest replay a checkpoint carries. Saving holds it twice in memory (checkpoint.py writes a whole
#: body), so a full Atari replay peaks at 5.4 GiB, after fear.pt's save, never beside it.
REPLAY_CHECKPOINT_LIMIT_BYTES = 4 * 2**30


class DQNAgent:
    """Q-network, target network, replay and epsilon-greedy acting; trains with the IF target."""

    def __init__(
        self,
        common: CommonConfig,
        config: AgentConfig,
        observation_shape: tuple[int, ...],
        observation_dtype: str,
        num_actions: int,
        device: torch.device,
    ) -> None:
        self.config = config
        self.num_actions = num_actions
        self.device = device
        seed = derive_seed(common.seed, "q_network")
        self.q_network = build_network(observation_shape, observation_dtype, common.hidden_sizes, num_actions, seed)
        self.target_network = build_network(
            observation_shape, observation_dtype, common.hidden_sizes, num_actions, seed
        )
        self.q_network.to(device)
        self.target_network.to(device)
        self.target_network.load_state_dict(self.q_network.state_dict())
        if config.optimizer == "adam":
            self.optimizer = torch.optim.Adam(
                self.q_network.parameters(), lr=config.learning_rate, **fused_if_supported(device)
            )
        else:
            # Atari settings of the authors' code: RMSProp 2.5e-4 (DeepMind-style epsilon).
            self.optimizer = torch.optim.RMSprop(
                self.q_network.parameters(), lr=config.learning_rate, alpha=0.95, eps=0.01
            )
        self.replay = ReplayBuffer(
            config.replay_capacity, tuple(observation_shape), observation_dtype, derive_seed(common.seed, "replay")
        )
        self.exploration_rng = make_rng(common.seed, "exploration")
        #: The Q-network in numpy: its forward acts, its backward makes the update (None: torch does both, for a
        #: CNN or a GPU). The target network's numpy forward goes with it.
        self._q_gradients = MLPGradients.of(self.q_network)
        self._numpy_target = NumpyMLP.of(self.target_network)
        self.updates = 0

    def epsilon(self, step: int) -> float:
        """Exploration rate after ``step`` env steps."""
        c = self.config
        return linear_schedule(step, c.epsilon_start, c.epsilon_end, c.epsilon_decay_steps)

    def fear_factor(self, step: int) -> float:
        """lambda_t after ``step`` env steps."""
        return phased_fear_factor(step, self.config.fear_factor, self.config.phase_in_steps)

    def act(self, observation: np.ndarray, step: int) -> int:
        """Epsilon-greedy action for one observation."""
        # Draw both numbers every step so the random stream does not depend on the network's output.
        explore = self.exploration_rng.random() < self.epsilon(step)
        random_action = int(self.exploration_rng.integers(self.num_actions))
        if explore:
            return random_action
        return self.greedy_action(observation)

    def greedy_action(self, observation: np.ndarray) -> int:
        """argmax_a Q(s, a) for one observation: numpy on the parameters' memory for a CPU MLP (a sixth of
        torch's time for one row), torch otherwise (a CNN, a GPU)."""
        gradients = self._q_gradients = MLPGradients.refreshed(self._q_gradients, self.q_network)
        if gradients is not None:
            return int(gradients.forward.outputs(np.asarray(observation)[None]).argmax())
        with torch.no_grad():
            q_values = self.q_network(torch.from_numpy(np.array(observation)[None]).to(self.device))
        return int(q_values.argmax(dim=1).item())

    def observe(self, transition: Transition) -> None:
        """Store a transition in the replay buffer."""
        self.replay.add(transition)

    def wants_update(self, step: int) -> bool:
        """Whether :meth:`train_step` will update at ``step`` (lets callers skip fetching F otherwise)."""
        c = self.config
        return step >= c.learning_starts and step % c.train_frequency == 0 and len(self.replay) > 0

    def compute_targets(
        self,
        batch: TransitionBatch,
        fear_model: FearModel | None,
        fear_factor: float,
        fear_scorer: FearScorer | None = None,
    ) -> torch.Tensor:
        """y for a batch, with F(s') from ``fear_model`` evaluated now (never a stale stored score).

        ``fear_scorer``: computes F(s') elsewhere while the target network runs here (the in-process
        update thread); the same values.
        """
        fear_on = fear_model is not None and fear_factor > 0
        scoring = fear_scorer.score(fear_model, batch.next_observations) if fear_on and fear_scorer else None
        with torch.no_grad():
            if self.config.double_dqn:
                best = self.q_network(batch.next_observations).argmax(dim=1, keepdim=True)
                next_values = self.target_network(batch.next_observations).gather(1, best).squeeze(1)
            else:
                next_values = self.target_network(batch.next_observations).max(dim=1).values
            if scoring is not None:
                next_fear = scoring()
            elif fear_on:
                next_fear = fear_model.fear_of(batch.next_observations)
            else:
                next_fear = torch.zeros_like(next_values)
        return self._targets(batch, next_values, next_fear, fear_factor)

    def pending_update(
        self, step: int, fear_model: FearModel | None, fear_scorer: FearScorer | None = None
    ) -> PendingUpdate | None:
        """Env step ``step``'s (1-based) Q update, if due, for :func:`apply_updates` to make (alone or with F's).

        The update is counted here; the caller makes it, then calls :meth:`sync_target`. ``fear_scorer``:
        see :meth:`compute_targets` (unused for a CPU MLP, whose update is computed in numpy).
        """
        if not self.wants_update(step):
            return None
        numpy_update = self._numpy_pending_update(step, fear_model)
        if numpy_update is not None:
            return numpy_update
        batch = self.replay.sample(self.config.batch_size, self.device)
        targets = self.compute_targets(batch, fear_model, self.fear_factor(step), fear_scorer)
        q_taken = self.q_network(batch.observations).gather(1, batch.actions[:, None]).squeeze(1)
        self.updates += 1
        return PendingUpdate(nn.functional.smooth_l1_loss(q_taken, targets), self.optimizer, self.config.max_grad_norm)

    def _numpy_pending_update(self, step: int, fear_model: FearModel | None) -> PendingUpdate | None:
        """:meth:`pending_update` for a CPU MLP, its forward and backward in numpy; None where torch must do it.

        The same batch, targets and loss as the torch path, to float32 rounding (:mod:`fear_ros.core.numpy_gradients`).
        F(s') is scored here, not by a ``fear_scorer``: on an MLP that is a few µs.
        """
        fear_factor = self.fear_factor(step)
        fear_on = fear_model is not None and fear_factor > 0
        gradients = self._q_gradients = MLPGradients.refreshed(self._q_gradients, self.q_network)
        target = self._numpy_target = NumpyMLP.refreshed(self._numpy_target, self.target_network)
        if gradients is None or target is None:
            return None
        batch = self.replay.sample_arrays(self.config.batch_size)
        if self.config.double_dqn:
            best = gradients.forward.outputs(batch.next_observations).argmax(axis=1)
            next_values = target.outputs(batch.next_observations)[np.arange(len(best)), best]
        else:
            next_values = target.outputs(batch.next_observations).max(axis=1)
        next_fear = fear_model.score_inputs(batch.next_observations) if fear_on else np.zeros_like(next_values)
        targets = self._targets(batch, next_values, next_fear, fear_factor)
        activations = gradients.activations(batch.observations)
        loss, output_gradient = smooth_l1_loss_of_taken(activations[-1], batch.actions, targets)
        gradients.backward_from(activations, output_gradient)
        self.updates += 1
        return PendingUpdate(loss_tensor(loss), self.optimizer, self.config.max_grad_norm, gradients_ready=True)

    def _targets(self, batch: TransitionBatch, next_values: Array, next_fear: Array, fear_factor: float) -> Array:
        """:func:`intrinsic_fear_target` of ``batch`` (tensors or arrays) from its s' values and F(s').

        No bootstrap at termination, nor at a catastrophe where it ends the episode.
        """
        no_bootstrap = batch.terminated
        if self.config.catastrophe_is_terminal:
            no_bootstrap = no_bootstrap | batch.catastrophes
        return intrinsic_fear_target(
            batch.rewards, no_bootstrap, batch.catastrophes, next_values, next_fear, self.config.gamma, fear_factor
        )

    def sync_target(self, step: int) -> None:
        """Copy the Q-network into the target network if env step ``step`` is a sync step (after its update)."""
        if is_due(step, self.config.target_update_interval):
            self.target_network.load_state_dict(self.q_network.state_dict())

    def train_step(self, step: int, fear_model: FearModel | None) -> float | None:
        """After env step ``step`` (1-based): a Q update if due, then a target sync if due; returns the loss."""
        update = self.pending_update(step, fear_model)
        if update is not None:
            apply_updates([update])
        self.sync_target(step)
        return None if update is None else float(update.loss.detach())

    def state_dict(self, include_replay: bool | None = None) -> dict:
        """Everything needed to continue training; the replay only when it is small enough to save quickly.

        ``include_replay=None`` saves it up to :data:`REPLAY_CHECKPOINT_LIMIT_BYTES`: every replay of the
        shipped configs, a full Atari one (400k transitions, each frame once: 2.7 GiB) included. A larger
        one is left out, so a resumed run refills it.
        """
        if include_replay is None:
            include_replay = self.replay.filled_bytes() <= REPLAY_CHECKPOINT_LIMIT_BYTES
        state = {
            "q_network": self.q_network.state_dict(),
            "target_network": self.target_network.state_dict(),
            "optimizer": self.optimizer.state_dict(),
            "exploration_rng": self.exploration_rng.bit_generator.state,
            "updates": self.updates,
        }
        if include_replay:
            state["replay"] = self.replay.state_dict()
        return state

    def load_state_dict(self, state: dict) -> None:
        self.q_network.load_state_dict(state["q_network"])
        self.target_network.load_state_dict(state["target_network"])
        self.optimizer.load_state_dict(state["optimizer"])
        self.exploration_rng.bit_generator.state = state["exploration_rng"]
        self.updates = int(state["updates"])
        if "replay" in state:
            self.replay.load_state_dict(state["replay"])
