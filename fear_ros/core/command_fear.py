"""F(s, u): the command-conditioned danger model, "probability of a catastrophe within k_r ticks if u is executed now".

F(s) says how dangerous a state is; a run-time shield needs more: at the *same* state, driving on toward
a wall is dangerous and turning away is not. ``CommandFearModel`` is an MLP on ``concat(s, encode(u))``
with one logit, trained exactly like F(s): balanced batches from a danger buffer and a safe buffer with
the same k_r labelling (``FearBuffers`` on the concatenated vectors), so the pairs labelled dangerous are
the last k_r (state, executed command) pairs before a catastrophe. It lives *next to* F(s): its own
seed streams, its own buffers, so turning it on changes neither F(s), nor Q, nor a run's metrics.

Commands are encoded by :class:`CommandEncoding`: a discrete action index as a one-hot vector, or a
planar twist ``[linear_x, angular_z]`` divided by configured limits and clipped to [-1, 1].

Scoring (the shield's hot path) runs the MLP in numpy (``FearModel.score_inputs``, through
:class:`~fear_ros.core.networks.NumpyMLP`), on arrays that share memory with the torch parameters; on the CPU
its updates are computed in numpy too (:mod:`fear_ros.core.numpy_gradients`), and torch makes the Adam step.
"""

from __future__ import annotations

import hashlib
import json
import math
from collections.abc import Hashable, Sequence
from typing import Any

import numpy as np
import torch

from fear_ros.config import CommonConfig, ConfigError, FearConfig
from fear_ros.core.buffers import FearBuffers
from fear_ros.core.fear import BalancedLearner, FearModel
from fear_ros.core.networks import architecture_fingerprint
from fear_ros.core.seeding import derive_seed, make_rng
from fear_ros.core.spaces import is_image_observation

#: Encoding kinds (``FearConfig.command_encoding``).
DISCRETE = "discrete"
TWIST = "twist"


class CommandEncoding:
    """How a command becomes the network's input: one-hot over ``num_actions``, or a twist over its limits.

    Use :meth:`discrete` or :meth:`twist`. ``encode`` takes a batch: shape ``(n,)`` integers for discrete
    actions, ``(n, 2)`` floats ``[linear_x, angular_z]`` for twists (a single command is also accepted).
    An action out of range or a non-finite twist is a ``ValueError``: a command the model cannot judge
    must never be scored as if it were another.
    """

    def __init__(self, kind: str, num_actions: int = 0, max_linear_x: float = 0.0, max_angular_z: float = 0.0) -> None:
        if kind == DISCRETE:
            if int(num_actions) < 1:
                raise ValueError(f"a discrete command encoding needs at least one action, got {num_actions}")
            self.size = int(num_actions)
        elif kind == TWIST:
            for name, limit in (("max_linear_x", max_linear_x), ("max_angular_z", max_angular_z)):
                if not (math.isfinite(limit) and limit > 0):
                    raise ValueError(f"a twist command encoding needs {name} > 0, got {limit}")
            self.size = 2
        else:
            raise ValueError(f"unknown command encoding {kind!r}; use {DISCRETE!r} or {TWIST!r}")
        self.kind = kind
        self.num_actions = int(num_actions) if kind == DISCRETE else 0
        self.limits = np.array([max_linear_x, max_angular_z], np.float32) if kind == TWIST else None
        self._one_hot = np.eye(self.num_actions, dtype=np.float32) if kind == DISCRETE else None

    @classmethod
    def discrete(cls, num_actions: int) -> CommandEncoding:
        """One-hot over ``num_actions`` action indices (gym envs, an agent's twist table)."""
        return cls(DISCRETE, num_actions=num_actions)

    @classmethod
    def twist(cls, max_linear_x: float, max_angular_z: float) -> CommandEncoding:
        """``[linear_x / max_linear_x, angular_z / max_angular_z]`` clipped to [-1, 1] (a robot's cmd_vel)."""
        return cls(TWIST, max_linear_x=float(max_linear_x), max_angular_z=float(max_angular_z))

    def encode(self, commands: Any) -> np.ndarray:
        """``(n, size)`` float32 inputs for a batch of commands (see the class docstring for shapes)."""
        if self.kind == DISCRETE:
            actions = np.asarray(commands)
            if actions.ndim == 0:
                actions = actions.reshape(1)
            if actions.ndim != 1 or not (np.issubdtype(actions.dtype, np.integer) and actions.dtype != np.bool_):
                raise ValueError(
                    f"discrete commands are a 1-D array of action indices, got {actions.dtype} {actions.shape}"
                )
            if actions.size and (actions.min() < 0 or actions.max() >= self.num_actions):
                raise ValueError(f"action outside [0, {self.num_actions}): {actions.min()}..{actions.max()}")
            return self._one_hot[actions]
        twists = np.asarray(commands, dtype=np.float32)
        if twists.shape == (2,):
            twists = twists.reshape(1, 2)
        if twists.ndim != 2 or twists.shape[1] != 2:
            raise ValueError(f"twist commands have shape (n, 2) [linear_x, angular_z], got {twists.shape}")
        if not np.isfinite(twists).all():
            raise ValueError("a twist command is not finite (NaN or infinite)")
        # np.clip's values, through two ufunc calls (np.clip adds Python-level dispatch on the hot path).
        scaled = twists / self.limits
        return np.minimum(np.maximum(scaled, -1.0, out=scaled), 1.0, out=scaled)

    def to_dict(self) -> dict[str, Any]:
        """JSON-able description (checkpoints and the snapshot fingerprint carry it)."""
        if self.kind == DISCRETE:
            return {"kind": DISCRETE, "num_actions": self.num_actions}
        return {"kind": TWIST, "max_linear_x": float(self.limits[0]), "max_angular_z": float(self.limits[1])}

    @classmethod
    def from_dict(cls, values: dict[str, Any]) -> CommandEncoding:
        """The inverse of :meth:`to_dict`; ``ValueError`` for anything else."""
        kind = values.get("kind") if isinstance(values, dict) else None
        if kind == DISCRETE:
            return cls.discrete(int(values["num_actions"]))
        if kind == TWIST:
            return cls.twist(float(values["max_linear_x"]), float(values["max_angular_z"]))
        raise ValueError(f"not a command encoding: {values!r}")

    def __eq__(self, other: object) -> bool:
        return isinstance(other, CommandEncoding) and self.to_dict() == other.to_dict()

    def __hash__(self) -> int:
        return hash(json.dumps(self.to_dict(), sort_keys=True))

    def __repr__(self) -> str:
        return f"CommandEncoding({self.to_dict()})"


def command_encoding_from_config(config: FearConfig, num_actions: int) -> CommandEncoding:
    """The encoding ``config.command_encoding`` names: one-hot over ``num_actions``, or the configured twist limits."""
    if config.command_encoding == TWIST:
        return CommandEncoding.twist(config.command_max_linear_x, config.command_max_angular_z)
    return CommandEncoding.discrete(num_actions)


def command_state_size(observation_shape: Sequence[int], observation_dtype: str) -> int:
    """The state width F(s, u) sees; :class:`ConfigError` for image observations (it needs vector states)."""
    if is_image_observation(observation_shape, observation_dtype):
        raise ConfigError(
            f"command_fear: F(s, u) needs vector states, this run observes images {tuple(observation_shape)} "
            f"{observation_dtype}; set command_fear: false"
        )
    return int(np.prod(observation_shape, dtype=np.int64)) if len(observation_shape) else 1


class CommandFearModel(FearModel):
    """F(s, u): an MLP on ``concat(state, encoding.encode(command))`` with one logit; BCE like F(s).

    A :class:`~fear_ros.core.fear.FearModel` on the concatenated rows (its update, snapshots and replica
    copy are F(s)'s); scoring takes states and commands apart, and the fingerprint covers the encoding.

    Args:
        state_size: Width of the (flattened) state vector.
        encoding: How commands are encoded.
        hidden_sizes: Hidden layer widths (the experiment's ``hidden_sizes``).
        learning_rate: Adam learning rate (``fear_learning_rate``).
        seed: The experiment seed; the weights come from its ``command_fear_network`` stream.
        device: Where the network lives.
    """

    def __init__(
        self,
        state_size: int,
        encoding: CommandEncoding,
        hidden_sizes: Sequence[int],
        learning_rate: float,
        seed: int,
        device: torch.device,
    ) -> None:
        self.state_size = int(state_size)
        self.encoding = encoding
        self.input_size = self.state_size + encoding.size
        super().__init__(
            (self.input_size,), "float32", list(hidden_sizes), learning_rate, seed, device, "command_fear_network"
        )
        # Architecture *and* encoding: a replica refuses a snapshot whose inputs mean something else
        # (other limits, another action count), even when the shapes happen to agree.
        description = json.dumps(
            {"network": architecture_fingerprint(self.network), "state": self.state_size, **encoding.to_dict()},
            sort_keys=True,
        )
        self.fingerprint = hashlib.sha1(description.encode()).hexdigest()[:12]

    def inputs(self, states: np.ndarray, commands: Any) -> np.ndarray:
        """``(n, state_size + encoding.size)`` float32 network inputs for paired states and commands."""
        encoded = self.encoding.encode(commands)
        states = np.asarray(states, dtype=np.float32).reshape(len(encoded), -1)
        if states.shape[1] != self.state_size:
            raise ValueError(f"states have width {states.shape[1]}, F(s, u) was built for {self.state_size}")
        return np.concatenate([states, encoded], axis=1)

    def score(self, states: np.ndarray, commands: Any) -> np.ndarray:
        """F(s_i, u_i) for paired rows: ``states`` (n, S), ``commands`` (n,) or (n, 2); returns (n,) in [0, 1]."""
        return self.score_inputs(self.inputs(states, commands))

    def score_candidates(self, state: np.ndarray, commands: Any) -> np.ndarray:
        """F(s, u_i) of one state and many commands in one forward pass (the shield's hot path)."""
        encoded = self.encoding.encode(commands)
        state = np.asarray(state, dtype=np.float32).reshape(-1)
        if state.shape[0] != self.state_size:
            raise ValueError(f"state has width {state.shape[0]}, F(s, u) was built for {self.state_size}")
        rows = np.empty((len(encoded), self.input_size), np.float32)
        rows[:, : self.state_size] = state
        rows[:, self.state_size :] = encoded
        return self.score_inputs(rows)

    def state_dict(self) -> dict:
        return {
            "network": self.network.state_dict(),
            "optimizer": self.optimizer.state_dict(),
            "encoding": json.dumps(self.encoding.to_dict(), sort_keys=True),
            "state_size": self.state_size,
        }

    def load_state_dict(self, state: dict) -> None:
        """Restore weights and optimiser; ``ValueError`` when the checkpoint encodes commands differently."""
        saved = CommandEncoding.from_dict(json.loads(state["encoding"]))
        if saved != self.encoding or int(state["state_size"]) != self.state_size:
            raise ValueError(
                f"F(s, u) checkpoint is for states of width {state['state_size']} and {saved}, "
                f"this model is for {self.state_size} and {self.encoding}"
            )
        self.network.load_state_dict(state["network"])
        self.optimizer.load_state_dict(state["optimizer"])


def build_command_fear_model(
    common: CommonConfig, fear: FearConfig, state_size: int, encoding: CommandEncoding, device: torch.device
) -> CommandFearModel:
    """The F(s, u) every component builds from the same config (identical initial weights, same fingerprint)."""
    return CommandFearModel(state_size, encoding, common.hidden_sizes, fear.fear_learning_rate, common.seed, device)


class CommandFearLearner(BalancedLearner):
    """D_D and D_S of (state, executed command) pairs and F(s, u): the same k_r labelling and updates as F(s).

    Feed it with :meth:`observe` once per executed command. Its seed streams are its own
    (``command_fear_network``, ``command_fear_sampling``, ``command_fear_holdout``), so a run with it
    draws exactly the same F(s), Q and exploration numbers as a run without.
    """

    def __init__(
        self,
        common: CommonConfig,
        fear_config: FearConfig,
        state_size: int,
        encoding: CommandEncoding,
        device: torch.device,
    ) -> None:
        self.encoding = encoding
        self.state_size = int(state_size)
        self.safe_under_shield = fear_config.command_fear_safe_under_shield
        model = build_command_fear_model(common, fear_config, state_size, encoding, device)
        buffers = FearBuffers(
            fear_radius=fear_config.fear_radius,
            danger_capacity=fear_config.danger_capacity,
            safe_capacity=fear_config.safe_capacity,
            state_shape=(model.input_size,),
            state_dtype="float32",
            policy=fear_config.buffer_policy,
            seed=derive_seed(common.seed, "command_fear_holdout"),
            holdout_fraction=fear_config.holdout_fraction,
        )
        self._set_up(fear_config, model, buffers, make_rng(common.seed, "command_fear_sampling"))

    def observe(
        self,
        state: np.ndarray,
        command: Any,
        next_catastrophe: bool,
        next_terminated: bool,
        next_truncated: bool,
        source: Hashable = 0,
        replaced: bool = False,
    ) -> list[np.ndarray]:
        """Command ``command`` was executed at ``state``, and the record that followed has these flags.

        The pair joins ``source``'s open window; a catastrophe sends the window (the last k_r pairs) to
        D_D, a goal termination to D_S, a truncation leaves it unlabelled; a catastrophe that does not end
        the episode (a lost life) closes the segment too, and the next pair starts a new one. ``replaced``
        (a shield sent ``command`` instead of the controller's) withholds the pairs before it from D_S
        (:meth:`FearBuffers.withhold_safe`) unless ``command_fear_safe_under_shield``. Returns the pairs this
        call labelled dangerous (input rows, oldest first).
        """
        if replaced and not self.safe_under_shield:
            self.buffers.withhold_safe(source)
        row = self.model.inputs(np.asarray(state, np.float32).reshape(1, -1), _one(command, self.encoding))[0]
        return label_pair(self.buffers, row, next_catastrophe, next_terminated, next_truncated, source)

    def holdout(self) -> tuple[np.ndarray, np.ndarray]:
        """The held-out danger and safe input rows (never trained on), for calibration."""
        return self.buffers.danger_holdout.contents(), self.buffers.safe_holdout.contents()

    def holdout_scores(self) -> tuple[np.ndarray, np.ndarray]:
        """F(s, u) of the held-out danger and safe pairs."""
        danger, safe = self.holdout()
        return _scores(self.model, danger), _scores(self.model, safe)

    def base_rate(self) -> float | None:
        """The share of labelled pairs that were dangerous (the real prior π), None before any label."""
        counts = self.buffers.counts
        total = counts.danger + counts.safe
        return counts.danger / total if total else None


def label_pair(
    buffers: FearBuffers,
    row: np.ndarray,
    next_catastrophe: bool,
    next_terminated: bool,
    next_truncated: bool,
    source: Hashable = 0,
) -> list[np.ndarray]:
    """Add one (state, command) input row to ``source``'s window, then close it if the next record ends it.

    The rule of :meth:`CommandFearLearner.observe`, for any :class:`FearBuffers` of input rows (offline
    learning labels held-out bags into its own). Returns the rows labelled dangerous.
    """
    buffers.record(row, False, False, False, source)
    if not (next_catastrophe or next_terminated or next_truncated):
        return []
    # FearBuffers.record closes the segment on these flags and, because "terminated or truncated" is set,
    # stores nothing of the placeholder row it is given.
    return buffers.record(
        np.zeros_like(row),
        bool(next_catastrophe),
        bool(next_catastrophe or next_terminated),
        bool(next_truncated and not next_catastrophe),
        source,
    )


def split_inputs(inputs: np.ndarray, state_size: int) -> tuple[np.ndarray, np.ndarray]:
    """Input rows back into (states, encoded commands)."""
    return inputs[:, :state_size], inputs[:, state_size:]


def _one(command: Any, encoding: CommandEncoding) -> np.ndarray:
    """A single command as a batch of one."""
    if encoding.kind == DISCRETE:
        return np.asarray(command).reshape(1)
    return np.asarray(command, dtype=np.float32).reshape(1, 2)


def _scores(model: CommandFearModel, inputs: np.ndarray, chunk: int = 4096) -> np.ndarray:
    if len(inputs) == 0:
        return np.zeros(0, np.float32)
    return np.concatenate([model.score_inputs(inputs[i : i + chunk]) for i in range(0, len(inputs), chunk)])
