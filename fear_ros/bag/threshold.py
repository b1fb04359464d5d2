"""``fear-ros shield-threshold``: calibrate a trained danger model on held-out windows and pick a shield threshold.

The held-out windows come from a ``fear.pt`` (the held-out buffers fear_node, the trainer and
``fear-from-bag`` keep, never trained on) or from bags labelled with the same k_r rule. F(s, u) is
calibrated when the checkpoint holds it (``command_fear``), F(s) otherwise or on request. The numbers
are :func:`fear_ros.core.calibration.calibration_report`'s.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch

from fear_ros.config import BagInput, ConfigError, ExperimentConfig, experiment_from_dict
from fear_ros.core.buffers import stored_states
from fear_ros.core.calibration import calibration_report
from fear_ros.core.checkpoint import COMMAND_FEAR_KEY, FEAR_FORMAT, CheckpointError, load_checkpoint, restoring_from
from fear_ros.core.command_fear import CommandEncoding, CommandFearLearner
from fear_ros.core.fear import FearLearner

#: Which model to calibrate: F(s, u) when the checkpoint has it (auto), or the one named.
MODELS = ("auto", "command", "state")
_CPU = torch.device("cpu")


def load_learners(path: str | Path) -> tuple[ExperimentConfig, FearLearner, CommandFearLearner | None]:
    """The F(s) learner of a ``fear.pt`` and its F(s, u) learner when it holds one, rebuilt on the CPU."""
    payload = load_checkpoint(path, FEAR_FORMAT)
    config = experiment_from_dict(payload["config"])
    with restoring_from(path):
        holdout = stored_states(payload["fear"]["buffers"]["danger_holdout"])
        shape, dtype = tuple(holdout.shape[1:]), str(holdout.dtype)
        fear = FearLearner(config.common, config.fear, shape, dtype, _CPU)
        fear.load_state_dict(payload["fear"])
        command = None
        if COMMAND_FEAR_KEY in payload:
            model_state = payload[COMMAND_FEAR_KEY]["model"]
            encoding = CommandEncoding.from_dict(json.loads(model_state["encoding"]))
            command = CommandFearLearner(config.common, config.fear, int(model_state["state_size"]), encoding, _CPU)
            command.load_state_dict(payload[COMMAND_FEAR_KEY])
    return config, fear, command


def _state_scores(learner: FearLearner, states: np.ndarray) -> np.ndarray:
    from fear_ros.bag.offline import score_states

    return score_states(learner.model, states)


def _base_rate(counts: Any) -> float | None:
    total = counts.danger + counts.safe
    return counts.danger / total if total else None


def threshold_from_checkpoint(
    path: str | Path, target_recall: float, model: str = "auto", bins: int = 10
) -> dict[str, Any]:
    """Calibrate the model of ``path`` on its held-out buffers; the report names the model and the source."""
    _, fear, command = load_learners(path)
    if model == "command" and command is None:
        raise ConfigError(f"{path} holds no F(s, u) (the run had command_fear off); use --model state")
    if command is not None and model != "state":
        danger, safe = command.holdout_scores()
        base_rate, name = command.base_rate(), "F(s, u)"
        encoding = command.encoding.to_dict()
    else:
        danger = _state_scores(fear, fear.buffers.danger_holdout.contents())
        safe = _state_scores(fear, fear.buffers.safe_holdout.contents())
        base_rate, name, encoding = _base_rate(fear.buffers.counts), "F(s)", None
    if len(danger) == 0:
        raise CheckpointError(
            f"{path} holds no held-out danger windows for {name} (holdout_fraction 0, or no catastrophe held out "
            "yet); calibrate on a bag instead (--bag)"
        )
    report = calibration_report(danger, safe, base_rate, target_recall, bins)
    report.update(model=name, source=str(path), encoding=encoding)
    return report


def threshold_from_bags(
    bags: Sequence[str | Path],
    fear_path: str | Path,
    target_recall: float,
    bag_input: BagInput | None = None,
    model: str = "auto",
    bins: int = 10,
) -> dict[str, Any]:
    """Calibrate the model of ``fear_path`` on every labelled window of ``bags`` (held out from it by construction)."""
    from fear_ros.bag.offline import label_bags

    config, fear, command = load_learners(fear_path)
    if model == "command" and command is None:
        raise ConfigError(f"{fear_path} holds no F(s, u) (the run had command_fear off); use --model state")
    use_command = command is not None and model != "state"
    labelled = label_bags(bags, config, bag_input, command.encoding if use_command else None)
    if use_command:
        if labelled.pairs is None:
            raise ConfigError(
                f"the bags have no command topic {labelled.command_topic!r} to score F(s, u) with; "
                "set bag_input.command_topic, or --model state"
            )
        danger = command.model.score_inputs(labelled.pairs.danger.contents())
        safe = command.model.score_inputs(labelled.pairs.safe.contents())
        counts, name = labelled.pairs.counts, "F(s, u)"
    else:
        danger = _state_scores(fear, labelled.states.danger.contents())
        safe = _state_scores(fear, labelled.states.safe.contents())
        counts, name = labelled.states.counts, "F(s)"
    if len(danger) == 0:
        raise ConfigError(f"the bags {list(map(str, bags))} hold no labelled danger windows (no catastrophes?)")
    report = calibration_report(danger, safe, _base_rate(counts), target_recall, bins)
    report.update(model=name, source=[str(b) for b in bags], fear=str(fear_path))
    return report
