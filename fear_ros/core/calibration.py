"""How far a danger score can be read as a probability, how to correct it, and where to put a shield's threshold.

F(s) and F(s, u) are trained on balanced batches, half danger and half safe, so their output estimates
the chance of danger under a 50/50 prior, not under the real base rate π of the data (usually a few
per cent). Bayes' rule with the prior swapped gives the correction: for a classifier trained at a
danger share ρ, the posterior odds scale by the ratio of prior odds,

    odds' = odds · (π / (1 − π)) / (ρ / (1 − ρ)),  with ρ = 1/2:  p' = p·π / (p·π + (1 − p)·(1 − π)).

Everything here is numpy on arrays of scores: reliability bins, ECE and Brier score (optionally with
per-sample weights, so a held-out set can be weighted to any class mix), the prior correction, and
:func:`threshold_for_recall`, which picks the threshold a shield intervenes above.
"""

from __future__ import annotations

from typing import Any

import numpy as np


def class_weights(labels: np.ndarray, danger_share: float | None) -> np.ndarray:
    """Per-sample weights summing to 1 that give the danger class ``danger_share`` of the mass (None: as is)."""
    labels = np.asarray(labels, dtype=bool)
    weights = np.ones(len(labels), dtype=np.float64)
    if danger_share is not None and labels.any() and (~labels).any():
        if not 0.0 <= danger_share <= 1.0:
            raise ValueError(f"a danger share is in [0, 1], got {danger_share}")
        weights[labels] = danger_share / labels.sum()
        weights[~labels] = (1.0 - danger_share) / (~labels).sum()
    return weights / weights.sum() if len(weights) else weights


def reliability(
    scores: np.ndarray, labels: np.ndarray, bins: int = 10, weights: np.ndarray | None = None
) -> dict[str, Any]:
    """Reliability diagram data over [0, 1]: per bin the mean score, the danger share and the count; ECE, Brier.

    ``weights`` (normalised here) weight each sample; none means equal weights. Empty bins report ``None``
    for their means. ECE is the weighted mean of |mean score − danger share| over the bins.
    """
    scores = np.asarray(scores, dtype=np.float64)
    labels = np.asarray(labels, dtype=bool)
    if scores.shape != labels.shape:
        raise ValueError(f"{scores.shape} scores for {labels.shape} labels")
    if bins < 1:
        raise ValueError(f"need at least one bin, got {bins}")
    weights = np.ones(len(scores)) if weights is None else np.asarray(weights, dtype=np.float64)
    total = weights.sum()
    weights = weights / total if total > 0 else weights
    index = np.clip((scores * bins).astype(int), 0, bins - 1)
    rows = []
    calibration_error = 0.0
    for b in range(bins):
        inside = index == b
        weight = float(weights[inside].sum())
        row: dict[str, Any] = {"low": b / bins, "high": (b + 1) / bins, "count": int(inside.sum()), "weight": weight}
        if weight > 0:
            mean_score = float(np.average(scores[inside], weights=weights[inside]))
            danger_fraction = float(np.average(labels[inside], weights=weights[inside]))
            calibration_error += weight * abs(mean_score - danger_fraction)
            row.update(mean_score=mean_score, danger_fraction=danger_fraction)
        else:
            row.update(mean_score=None, danger_fraction=None)
        rows.append(row)
    brier = float(np.sum(weights * (scores - labels) ** 2))
    return {"bins": rows, "expected_calibration_error": calibration_error, "brier": brier}


def expected_calibration_error(
    scores: np.ndarray, labels: np.ndarray, bins: int = 10, weights: np.ndarray | None = None
) -> float:
    """ECE of :func:`reliability`."""
    return reliability(scores, labels, bins, weights)["expected_calibration_error"]


def prior_correction(scores: np.ndarray, base_rate: float, training_rate: float = 0.5) -> np.ndarray:
    """Scores of a classifier trained at danger share ``training_rate`` moved to the real ``base_rate``.

    odds' = odds · (π/(1−π)) / (ρ/(1−ρ)) (module docstring); 0 and 1 stay 0 and 1. Monotone, so it
    changes what a score means, never the order of two scores.
    """
    if not (0.0 < base_rate < 1.0 and 0.0 < training_rate < 1.0):
        raise ValueError(f"prior correction needs 0 < base_rate, training_rate < 1, got {base_rate}, {training_rate}")
    p = np.asarray(scores, dtype=np.float64)
    ratio = (base_rate / (1.0 - base_rate)) / (training_rate / (1.0 - training_rate))
    return p * ratio / (p * ratio + (1.0 - p))


def threshold_for_recall(
    scores_danger: np.ndarray, scores_safe: np.ndarray, target_recall: float
) -> tuple[float, float, float]:
    """The highest threshold whose alarm ``score > threshold`` catches ``target_recall`` of the danger scores.

    Returns ``(threshold, recall, false_alarm_rate)``: the recall reached (at least the target, more when
    scores tie) and the share of safe scores above the threshold. "Above" is strict because a shield
    passes a command whose danger is at or under its threshold. With k = ceil(target · n) danger scores
    to catch, the k-th highest danger score d_k must alarm; the threshold sits halfway between d_k and
    the next lower score of either class (half of d_k when there is none), so it keeps a margin on both
    sides instead of balancing on a sample. ``ValueError`` without danger scores or for a target outside (0, 1].
    """
    danger = np.sort(np.asarray(scores_danger, dtype=np.float64))[::-1]
    safe = np.asarray(scores_safe, dtype=np.float64)
    if len(danger) == 0:
        raise ValueError("a threshold for recall needs held-out danger scores; there are none")
    if not 0.0 < target_recall <= 1.0:
        raise ValueError(f"target recall is in (0, 1], got {target_recall}")
    if not (np.all(np.isfinite(danger)) and np.all(np.isfinite(safe))):
        raise ValueError("scores must be finite")
    # The small tolerance keeps 0.95 * 20 = 19 from becoming 20 through floating-point error.
    k = max(1, int(np.ceil(target_recall * len(danger) - 1e-9)))
    kth = danger[k - 1]
    everything = np.concatenate([danger, safe])
    below = everything[everything < kth]
    threshold = 0.5 * (kth + below.max()) if len(below) else 0.5 * kth
    recall = float(np.mean(danger > threshold))
    false_alarm_rate = float(np.mean(safe > threshold)) if len(safe) else 0.0
    return float(threshold), recall, false_alarm_rate


def calibration_report(
    scores_danger: np.ndarray,
    scores_safe: np.ndarray,
    base_rate: float | None,
    target_recall: float = 0.95,
    bins: int = 10,
) -> dict[str, Any]:
    """Everything ``fear-ros shield-threshold`` prints about held-out danger and safe scores.

    ``base_rate`` π is the real share of danger labels (from the learner's counts); the held-out sets are
    weighted to it, because their own mix is not the data's (bounded held-out buffers fill unevenly).
    ``raw``: the scores as they are, at π; ``balanced``: at the 50/50 prior F was trained for;
    ``prior_corrected``: the corrected scores at π. The threshold is for raw scores (what a shield
    compares); ``threshold_prior_corrected`` is the same cut on the corrected scale.
    """
    danger = np.asarray(scores_danger, dtype=np.float64)
    safe = np.asarray(scores_safe, dtype=np.float64)
    scores = np.concatenate([danger, safe])
    labels = np.r_[np.ones(len(danger), dtype=bool), np.zeros(len(safe), dtype=bool)]
    threshold, recall, false_alarm_rate = threshold_for_recall(danger, safe, target_recall)
    report: dict[str, Any] = {
        "danger": len(danger),
        "safe": len(safe),
        "base_rate": base_rate,
        "target_recall": target_recall,
        "threshold": threshold,
        "recall": recall,
        "false_alarm_rate": false_alarm_rate,
        "balanced": reliability(scores, labels, bins, class_weights(labels, 0.5)),
    }
    if base_rate is not None and 0.0 < base_rate < 1.0:
        at_base_rate = class_weights(labels, base_rate)
        report["raw"] = reliability(scores, labels, bins, at_base_rate)
        report["prior_corrected"] = reliability(prior_correction(scores, base_rate), labels, bins, at_base_rate)
        report["threshold_prior_corrected"] = float(prior_correction(np.array([threshold]), base_rate)[0])
    else:
        report["raw"] = reliability(scores, labels, bins)
        report["prior_corrected"] = None
        report["threshold_prior_corrected"] = None
    return report
