"""Teach the fear model from recorded catastrophes, before (or without) any online RL.

Steps of :func:`train_fear_from_bags`:

1. Read the bags into records (``fear_ros.bag.records``) and group them into episodes.
2. Split whole episodes into training and held-out sets (seeded; by default 20 % held out), so no
   held-out state has a neighbour from the same trajectory in training.
3. Label each set with :class:`fear_ros.core.buffers.FearBuffers`, record by record, exactly as
   fear_node does online (a lost record interrupts the open window; the end of a bag mid-episode
   leaves its tail unlabelled): the training episodes fill the learner's D_D / D_S, the held-out
   episodes a separate pair used only for evaluation.
4. Train with :meth:`FearLearner.train_step` (balanced batches, the config's batch size and
   learning rate) for ``updates`` steps; warm-up and train frequency do not apply offline.
5. Score every labelled held-out state and report accuracy, ROC AUC and calibration
   (``fear_ros.bag.metrics``); write ``fear.pt`` in fear_node's checkpoint format (so
   ``initial_fear_checkpoint`` starts from it, buffers included), ``report.json`` and
   ``reliability.png``. Up to 2,000 held-out states per class also go into the checkpoint's
   held-out buffers, so fear_node's ``holdout_accuracy`` diagnostic is meaningful from the start.
6. When the bag has the command topic (``bag_input.command_topic``: a ``cmd_vel`` Twist or TwistStamped,
   or an Int32 action), the same episodes also teach F(s, u): the command executed at record i's state
   is the one record i+1 carries (a fear_ros recording), else the last command logged before record
   i+1; each (state, command) pair is labelled with the same k_r rule, trained and evaluated like F(s),
   and stored in ``fear.pt`` under ``command_fear`` (a shield starts from it). A transition whose command
   is unknown (none logged yet) interrupts the pair window, as a lost record does.
"""

from __future__ import annotations

import dataclasses
import json
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
import yaml

from fear_ros.bag import metrics
from fear_ros.bag.bag_commands import (
    command_encoding_for,
    executed_commands,
    label_pairs,
    read_commands,
)
from fear_ros.bag.records import BagRecording, read_bags
from fear_ros.bag.storage import BagError
from fear_ros.config import (
    BAG_INPUT_SECTION,
    BagInput,
    ConfigError,
    ExperimentConfig,
    experiment_from_dict,
    experiment_to_dict,
)
from fear_ros.core.buffers import FearBuffers
from fear_ros.core.checkpoint import FEAR_FORMAT, CheckpointError, load_checkpoint, save_fear_checkpoint
from fear_ros.core.command_fear import CommandEncoding, CommandFearLearner, command_state_size
from fear_ros.core.device import configure_torch, select_device
from fear_ros.core.fear import FearLearner, FearModel, build_fear_model
from fear_ros.core.seeding import derive_seed
from fear_ros.records import StepEvent, StepRecord

_SCORE_CHUNK = 4096
#: Second seed word of the episode split (the core's named streams are its own).
_SPLIT_STREAM = 0x6261_6701


def load_config(path: str | Path) -> ExperimentConfig:
    """An experiment parameter file, allowing the ``bag_input`` section (which ``fear-ros launch`` rejects)."""
    path = Path(path)
    try:
        document = yaml.safe_load(path.read_text()) or {}
    except (OSError, yaml.YAMLError) as err:
        raise ConfigError(f"{path}: cannot read the parameter file: {err}") from None
    if not isinstance(document, dict):
        raise ConfigError(f"{path}: expected a mapping of node sections")
    document.pop(BAG_INPUT_SECTION, None)
    try:
        return experiment_from_dict(document)
    except ConfigError as err:
        raise ConfigError(f"{path}: {err}") from None


def label_episode(buffers: FearBuffers, episode: Sequence[StepRecord]) -> None:
    """Feed one episode's records to ``buffers`` the way fear_node does, closing an unfinished tail."""
    for record in episode:
        if record.gap_before:
            buffers.interrupt()
        buffers.record(
            record.observation,
            record.catastrophe,
            record.event == StepEvent.TERMINATED,
            record.event == StepEvent.TRUNCATED,
        )
    if episode and not episode[-1].event.ends_episode:
        buffers.interrupt()  # the bag ended mid-episode: nobody knows what followed


def split_episodes(count: int, holdout_fraction: float, rng: np.random.Generator) -> np.ndarray:
    """A boolean mask of held-out episodes: ``round(fraction * count)``, at least one of each set when possible."""
    held = int(round(holdout_fraction * count))
    if holdout_fraction > 0 and count >= 2:
        held = min(max(held, 1), count - 1)
    mask = np.zeros(count, dtype=bool)
    mask[rng.permutation(count)[:held]] = True
    return mask


def evaluation_buffers(
    config: ExperimentConfig,
    episodes: Sequence[Sequence[StepRecord]],
    held_out: np.ndarray,
    shape: tuple[int, ...],
    dtype: str,
    seed_stream: str,
) -> FearBuffers:
    """Buffers big enough for every held-out record, labelled with the run's k_r (evaluation only)."""
    held_records = sum(len(e) for e, held in zip(episodes, held_out, strict=True) if held)
    capacity = held_records + 1
    return FearBuffers(
        config.fear.fear_radius, capacity, capacity, shape, dtype, "fifo", derive_seed(config.common.seed, seed_stream)
    )


def score_states(model: FearModel, states: np.ndarray) -> np.ndarray:
    """F(s) for many states, in chunks (frame stacks would not fit one batch)."""
    if len(states) == 0:
        return np.zeros(0, dtype=np.float32)
    return np.concatenate(
        [model.score(states[i : i + _SCORE_CHUNK]).cpu().numpy() for i in range(0, len(states), _SCORE_CHUNK)]
    )


def labelled_states(buffers: FearBuffers) -> tuple[np.ndarray, np.ndarray]:
    """The states of D_D and D_S with labels 1 and 0."""
    danger, safe = buffers.danger.contents(), buffers.safe.contents()
    labels = np.r_[np.ones(len(danger), dtype=bool), np.zeros(len(safe), dtype=bool)]
    return np.concatenate([danger, safe]), labels


def load_fear_model(
    path: str | Path, observation_shape: tuple[int, ...], observation_dtype: str, device: torch.device | None = None
) -> FearModel:
    """The fear model of a ``fear.pt`` (fear_node's or this module's), built from the config it carries."""
    payload = load_checkpoint(path)
    if payload.get("format") != FEAR_FORMAT:
        raise CheckpointError(f"{path} is not a fear checkpoint ({FEAR_FORMAT}), format {payload.get('format')!r}")
    config = experiment_from_dict(payload["config"])
    device = device or select_device(config.common.device)
    model = build_fear_model(config.common, config.fear, observation_shape, observation_dtype, device)
    try:
        model.load_state_dict(payload["fear"]["model"])
    except (RuntimeError, KeyError) as err:
        raise CheckpointError(
            f"{path} holds a fear model for other observations than {observation_shape} {observation_dtype}: {err}"
        ) from None
    return model


def _recording_summary(recording: BagRecording) -> dict[str, Any]:
    stats = recording.stats
    return {
        "path": str(recording.path),
        "pairing": recording.pairing,
        "records": len(recording.records),
        "episodes": len(recording.episodes()),
        "catastrophes": recording.catastrophes,
        "lost_records": stats.lost_records,
        "duplicates": stats.duplicates,
        "rejected": dict(stats.rejected),
        "skipped_observations": stats.skipped_observations,
        "messages": stats.messages,
    }


@dataclass
class LabelledBags:
    """Every labelled window of some bags: states for F(s), (state, command) pairs for F(s, u) when known."""

    states: FearBuffers
    pairs: FearBuffers | None
    command_topic: str


def label_bags(
    bags: Sequence[str | Path],
    config: ExperimentConfig,
    bag_input: BagInput | None,
    encoding: CommandEncoding | None,
) -> LabelledBags:
    """Label every episode of ``bags`` (no split): for calibrating a model trained elsewhere."""
    bag_input = bag_input or BagInput()
    recordings = read_bags(bags, bag_input)
    with_data = [r for r in recordings if r.records]
    if not with_data:
        raise BagError(f"no records in {list(map(str, bags))}")
    shape, dtype = with_data[0].observation_shape, with_data[0].observation_dtype
    total = sum(len(r.records) for r in with_data) + 1
    seed = derive_seed(config.common.seed, "holdout")
    states = FearBuffers(config.fear.fear_radius, total, total, shape, dtype, "fifo", seed)
    pairs = None
    for recording in with_data:
        for episode in recording.episodes():
            label_episode(states, episode)
        if encoding is None:
            continue
        commands = read_commands(recording, bag_input.command_topic, encoding.num_actions)
        if commands is None:
            continue
        if pairs is None:
            width = command_state_size(shape, dtype) + encoding.size
            pairs = FearBuffers(config.fear.fear_radius, total, total, (width,), "float32", "fifo", seed)
        for episode in recording.episodes():
            label_pairs(pairs, encoding, episode, executed_commands(episode, commands, encoding.kind))
    return LabelledBags(states, pairs, bag_input.command_topic)


def train_fear_from_bags(
    bags: Sequence[str | Path],
    config: ExperimentConfig,
    output_dir: str | Path,
    bag_input: BagInput | None = None,
    updates: int = 5000,
    holdout_fraction: float = 0.2,
) -> dict[str, Any]:
    """Run steps 1-5 of the module docstring; returns the report (also written to ``report.json``)."""
    if updates < 1 or not 0.0 <= holdout_fraction < 1.0:
        raise ValueError("need updates >= 1 and 0 <= holdout_fraction < 1")
    output_dir = Path(output_dir)
    recordings = read_bags(bags, bag_input)
    recordings_with_data = [r for r in recordings if r.records]
    if not recordings_with_data:
        raise BagError(f"no records in {list(map(str, bags))}")
    shape, dtype = recordings_with_data[0].observation_shape, recordings_with_data[0].observation_dtype
    episodes = [episode for recording in recordings for episode in recording.episodes()]
    held_out = split_episodes(
        len(episodes), holdout_fraction, np.random.default_rng([config.common.seed, _SPLIT_STREAM])
    )

    configure_torch(config.common.torch_threads)
    device = select_device(config.common.device)
    offline_fear = dataclasses.replace(config.fear, holdout_fraction=0.0, fear_warmup_steps=0, fear_train_frequency=1)
    learner = FearLearner(config.common, offline_fear, shape, dtype, device)
    evaluation = evaluation_buffers(config, episodes, held_out, shape, dtype, "holdout")
    for episode, held in zip(episodes, held_out, strict=True):
        label_episode(evaluation if held else learner.buffers, episode)
    if not learner.buffers.ready():
        raise BagError(
            f"the training episodes gave {len(learner.buffers.danger)} danger and {len(learner.buffers.safe)} safe "
            "states; both are needed (are there catastrophes, and is catastrophe_topic right?)"
        )

    loss_curve: list[list[float]] = []
    window: list[float] = []
    for step in range(1, updates + 1):
        window.append(learner.train_step(step))
        if step % max(updates // 50, 1) == 0 or step == updates:
            loss_curve.append([step, float(np.mean(window))])
            window = []

    held_states, held_labels = labelled_states(evaluation)
    held_scores = score_states(learner.model, held_states)
    train_states, train_labels = labelled_states(learner.buffers)
    train_scores = score_states(learner.model, train_states)
    for state, label in zip(held_states, held_labels, strict=True):
        (learner.buffers.danger_holdout if label else learner.buffers.safe_holdout).add(state)

    trained_steps = sum(
        r.event != StepEvent.RESET for e, held in zip(episodes, held_out, strict=True) if not held for r in e
    )
    command_learner, command_report = _train_command_fear(
        recordings, episodes, held_out, config, offline_fear, bag_input or BagInput(), updates, device
    )
    saved_fear = dataclasses.replace(config.fear, command_fear=command_learner is not None or config.fear.command_fear)
    checkpoint = save_fear_checkpoint(
        output_dir,
        trained_steps,
        learner.state_dict(),
        experiment_to_dict(ExperimentConfig(common=config.common, fear=saved_fear)),
        command_fear_state=None if command_learner is None else command_learner.state_dict(),
    )
    report: dict[str, Any] = {
        "bags": [_recording_summary(r) for r in recordings],
        "observation_shape": list(shape),
        "observation_dtype": dtype,
        "fear_radius": config.fear.fear_radius,
        "episodes": {"train": int((~held_out).sum()), "held_out": int(held_out.sum())},
        "labels": {
            "train": dataclasses.asdict(learner.buffers.counts),
            "held_out": dataclasses.asdict(evaluation.counts),
        },
        "buffers": {"danger": len(learner.buffers.danger), "safe": len(learner.buffers.safe)},
        "updates": learner.updates,
        "loss_curve": loss_curve,
        "held_out": metrics.evaluate(held_scores, held_labels) if len(held_labels) else None,
        "train": metrics.evaluate(train_scores, train_labels),
        "checkpoint": str(checkpoint),
        "command_fear": command_report,
    }
    (output_dir / "report.json").write_text(json.dumps(report, indent=2))
    if report["held_out"] is not None:
        from fear_ros.bag.plots import plot_reliability

        plot_reliability(report["held_out"], output_dir / "reliability.png")
    return report


def _train_command_fear(
    recordings: Sequence[BagRecording],
    episodes: list[list[StepRecord]],
    held_out: np.ndarray,
    config: ExperimentConfig,
    offline_fear: Any,
    bag_input: BagInput,
    updates: int,
    device: torch.device,
) -> tuple[CommandFearLearner | None, dict[str, Any] | None]:
    """Step 6 of the module docstring on the same episode split as F(s); (None, None) without a command topic."""
    with_data = [r for r in recordings if r.records]
    env_info = next((r.env_info for r in with_data if r.env_info is not None), None)
    num_actions = env_info.num_actions if env_info else 0
    found = [(r, read_commands(r, bag_input.command_topic, num_actions)) for r in recordings]
    found = [(r, c) for r, c in found if c is not None]
    if not found:
        return None, None
    msgtypes = {c.msgtype for _, c in found}
    if len(msgtypes) > 1:
        raise BagError(f"the bags' command topic {bag_input.command_topic!r} holds several types: {sorted(msgtypes)}")
    shape, dtype = with_data[0].observation_shape, with_data[0].observation_dtype
    try:
        state_size = command_state_size(shape, dtype)
    except ConfigError as err:
        return None, {"skipped": str(err)}
    encoding = command_encoding_for(msgtypes.pop(), config, num_actions)
    learner = CommandFearLearner(config.common, offline_fear, state_size, encoding, device)
    evaluation = evaluation_buffers(
        config, episodes, held_out, (learner.model.input_size,), "float32", "command_fear_holdout"
    )
    commands_of = {id(r): c for r, c in found}
    # ``episodes`` lists each recording's episodes in order; walk them the same way to know their bag.
    position = 0
    rejected = 0
    for recording in recordings:
        commands = commands_of.get(id(recording))
        rejected += commands.rejected if commands else 0
        for episode in recording.episodes():
            buffers = evaluation if held_out[position] else learner.buffers
            position += 1
            if commands is None:
                continue
            label_pairs(buffers, encoding, episode, executed_commands(episode, commands, encoding.kind))
    if not learner.buffers.ready():
        return None, {
            "skipped": f"{len(learner.buffers.danger)} danger and {len(learner.buffers.safe)} safe (state, command) "
            "pairs in the training episodes; both are needed"
        }
    for step in range(1, updates + 1):
        learner.train_step(step)
    held_danger, held_safe = evaluation.danger.contents(), evaluation.safe.contents()
    for row in held_danger:
        learner.buffers.danger_holdout.add(row)
    for row in held_safe:
        learner.buffers.safe_holdout.add(row)
    held_scores = np.concatenate([learner.model.score_inputs(held_danger), learner.model.score_inputs(held_safe)])
    held_labels = np.r_[np.ones(len(held_danger), dtype=bool), np.zeros(len(held_safe), dtype=bool)]
    return learner, {
        "encoding": encoding.to_dict(),
        "command_messages": sum(len(c.items) for _, c in found),
        "rejected_commands": rejected,
        "labels": {
            "train": dataclasses.asdict(learner.buffers.counts),
            "held_out": dataclasses.asdict(evaluation.counts),
        },
        "buffers": {"danger": len(learner.buffers.danger), "safe": len(learner.buffers.safe)},
        "updates": learner.updates,
        "held_out": metrics.evaluate(held_scores, held_labels) if len(held_labels) else None,
    }
