"""How well danger scores separate danger (label 1) from safe (label 0) states: numpy only.

The fear model is trained on balanced batches (half danger, half safe), so F(s) estimates the
chance of danger under a 50/50 prior, not under the base rate of the data. The reliability bins
are therefore given twice: on the states as they are, and with each class weighted to half the
total (``balanced``), which is the prior F was trained for.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from fear_ros.core import calibration


def roc_auc(scores: np.ndarray, labels: np.ndarray) -> float:
    """Area under the ROC curve: P(score of a random danger state > score of a random safe one), ties 1/2.

    Computed from average ranks (Mann-Whitney U). Raises ``ValueError`` when a class is missing.
    """
    scores = np.asarray(scores, dtype=np.float64)
    labels = np.asarray(labels, dtype=bool)
    positives, negatives = int(labels.sum()), int((~labels).sum())
    if positives == 0 or negatives == 0:
        raise ValueError(f"ROC AUC needs both classes, got {positives} danger and {negatives} safe states")
    order = np.argsort(scores, kind="mergesort")
    sorted_scores = scores[order]
    ranks = np.empty(len(scores), dtype=np.float64)
    # Average rank (1-based) within each group of tied scores.
    starts = np.flatnonzero(np.r_[True, sorted_scores[1:] != sorted_scores[:-1]])
    ends = np.r_[starts[1:], len(scores)]
    for start, end in zip(starts, ends, strict=True):
        ranks[order[start:end]] = 0.5 * (start + 1 + end)
    u = ranks[labels].sum() - positives * (positives + 1) / 2
    return float(u / (positives * negatives))


def accuracy(scores: np.ndarray, labels: np.ndarray, threshold: float = 0.5) -> dict[str, float]:
    """Plain and balanced accuracy of ``score >= threshold`` (balanced: mean of the two class recalls)."""
    predicted = np.asarray(scores) >= threshold
    labels = np.asarray(labels, dtype=bool)
    true_positive = float(predicted[labels].mean()) if labels.any() else float("nan")
    true_negative = float((~predicted[~labels]).mean()) if (~labels).any() else float("nan")
    return {
        "accuracy": float((predicted == labels).mean()),
        "balanced_accuracy": 0.5 * (true_positive + true_negative),
        "true_positive_rate": true_positive,
        "true_negative_rate": true_negative,
    }


def reliability(scores: np.ndarray, labels: np.ndarray, bins: int = 10, balanced: bool = False) -> dict[str, Any]:
    """Reliability bins over [0, 1]: mean score vs. fraction of danger states per bin, the ECE and Brier score.

    ``balanced`` weights each class to half the total (see the module docstring). Empty bins
    report ``None`` for their means. (:func:`fear_ros.core.calibration.reliability` with class weights.)
    """
    weights = calibration.class_weights(labels, 0.5) if balanced else None
    return calibration.reliability(scores, labels, bins, weights)


def evaluate(scores: np.ndarray, labels: np.ndarray, bins: int = 10) -> dict[str, Any]:
    """Every number ``report.json`` gives for one set of labelled states."""
    labels = np.asarray(labels, dtype=bool)
    result: dict[str, Any] = {"danger_states": int(labels.sum()), "safe_states": int((~labels).sum())}
    result["roc_auc"] = roc_auc(scores, labels) if labels.any() and (~labels).any() else None
    result.update(accuracy(scores, labels))
    result["calibration"] = reliability(scores, labels, bins)
    result["calibration_balanced"] = reliability(scores, labels, bins, balanced=True)
    return result
