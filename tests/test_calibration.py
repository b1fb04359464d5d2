"""Calibration of balanced-batch danger scores: reliability bins, ECE, the prior correction, the recall threshold.

The numbers are worked by hand in the comments."""

import numpy as np
import pytest

from fear_ros.core.calibration import (
    calibration_report,
    class_weights,
    expected_calibration_error,
    prior_correction,
    reliability,
    threshold_for_recall,
)


def test_reliability_bins_ece_and_brier_by_hand():
    scores = np.array([0.05, 0.15, 0.95, 0.95])
    labels = np.array([False, True, True, False])
    result = reliability(scores, labels, bins=10)
    filled = [row for row in result["bins"] if row["count"]]
    assert [(row["low"], row["count"]) for row in filled] == [(0.0, 1), (0.1, 1), (0.9, 2)]
    assert [row["danger_fraction"] for row in filled] == [0.0, 1.0, 0.5]
    assert result["bins"][5]["mean_score"] is None
    # ECE = 1/4·|0.05 − 0| + 1/4·|0.15 − 1| + 1/2·|0.95 − 0.5| = 0.0125 + 0.2125 + 0.225
    assert result["expected_calibration_error"] == pytest.approx(0.45)
    # Brier = (0.05² + 0.85² + 0.05² + 0.95²) / 4
    assert result["brier"] == pytest.approx(1.63 / 4)
    assert expected_calibration_error(scores, labels) == pytest.approx(0.45)
    assert reliability(np.array([1.0]), np.array([True]))["bins"][-1]["count"] == 1  # a score of 1 is in the top bin


def test_class_weights_give_each_class_its_share():
    labels = np.array([True, False, False, False])
    assert class_weights(labels, 0.5).tolist() == pytest.approx([0.5, 1 / 6, 1 / 6, 1 / 6])
    assert class_weights(labels, None).tolist() == [0.25] * 4
    # Weighted to 50/50, the bins above become: danger 0.15 and 0.95 at 1/4 each, safe 0.05 and 0.95 at 1/4 each.
    scores = np.array([0.15, 0.05, 0.95, 0.95])
    weighted = reliability(scores, np.array([True, False, True, False]), 10, class_weights(labels, 0.5))
    assert weighted["bins"][0]["weight"] == pytest.approx(1 / 6)


def test_prior_correction_by_hand():
    # p = 0.5 at a 50/50 training mix means "no evidence": the real base rate comes back.
    assert prior_correction(np.array([0.5]), 0.1)[0] == pytest.approx(0.1)
    # p = 0.9, π = 0.1: odds 9 · (1/9) = 1, so 0.5.
    assert prior_correction(np.array([0.9]), 0.1)[0] == pytest.approx(0.5)
    assert prior_correction(np.array([0.0, 1.0]), 0.02).tolist() == [0.0, 1.0]
    # Trained at the base rate already: nothing changes.
    assert prior_correction(np.array([0.3, 0.7]), 0.2, training_rate=0.2) == pytest.approx([0.3, 0.7])
    scores = np.linspace(0, 1, 11)
    assert np.all(np.diff(prior_correction(scores, 0.05)) >= 0)  # the order of scores is kept
    with pytest.raises(ValueError):
        prior_correction(scores, 0.0)


def test_threshold_for_recall_by_hand():
    danger = np.array([0.9, 0.8, 0.6, 0.3])
    safe = np.array([0.1, 0.5, 0.7, 0.2])
    # 75 %: catch 3 of 4, so 0.6 must alarm; the next lower score is 0.5 -> threshold 0.55.
    assert threshold_for_recall(danger, safe, 0.75) == pytest.approx((0.55, 0.75, 0.25))
    # 100 %: 0.3 must alarm; next lower 0.2 -> 0.25; safe 0.5 and 0.7 are false alarms.
    assert threshold_for_recall(danger, safe, 1.0) == pytest.approx((0.25, 1.0, 0.5))
    # 50 %: 0.8 must alarm; next lower 0.7 (a safe score) -> 0.75; no false alarm.
    assert threshold_for_recall(danger, safe, 0.5) == pytest.approx((0.75, 0.5, 0.0))
    # A target between samples rounds up: 0.6 of 4 is 2.4 -> 3 caught.
    assert threshold_for_recall(danger, safe, 0.6)[1] == 0.75


def test_threshold_for_recall_edges():
    twenty = np.linspace(0.05, 1.0, 20)
    # 0.95 · 20 = 19 exactly: the 19th highest is 0.10, the next lower 0.05 -> 0.075.
    assert threshold_for_recall(twenty, np.array([]), 0.95) == pytest.approx((0.075, 0.95, 0.0))
    # Ties: every score is 0.6 and nothing is lower: half of 0.6, everything alarms.
    assert threshold_for_recall(np.full(3, 0.6), np.array([0.6]), 0.34) == pytest.approx((0.3, 1.0, 1.0))
    with pytest.raises(ValueError, match="danger"):
        threshold_for_recall(np.array([]), np.array([0.1]), 0.9)
    with pytest.raises(ValueError, match="recall"):
        threshold_for_recall(np.array([0.5]), np.array([0.1]), 0.0)
    with pytest.raises(ValueError, match="finite"):
        threshold_for_recall(np.array([np.nan]), np.array([0.1]), 0.9)


def balanced_classifier(base_rate: float, n: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Scores that are calibrated at a 50/50 prior (P(danger | s) = s when the classes are equally likely),
    drawn at ``base_rate``: danger scores have density 2s, safe ones 2(1 − s)."""
    rng = np.random.default_rng(seed)
    danger = np.sqrt(rng.uniform(size=int(base_rate * n)))
    safe = 1.0 - np.sqrt(rng.uniform(size=n - int(base_rate * n)))
    return danger, safe


def test_the_prior_correction_calibrates_a_balanced_classifier():
    danger, safe = balanced_classifier(0.05, 40_000, seed=0)
    report = calibration_report(danger, safe, base_rate=0.05, target_recall=0.9)
    # At the real base rate the raw scores overstate danger badly; corrected, they are calibrated.
    assert report["raw"]["expected_calibration_error"] > 0.25
    assert report["prior_corrected"]["expected_calibration_error"] < 0.02
    assert report["balanced"]["expected_calibration_error"] < 0.02  # what F was trained for
    # Danger scores have CDF s², so 90 % recall needs s > sqrt(0.1) = 0.316; safe ones exceed it with
    # probability (1 − 0.316)² = 0.468.
    assert report["threshold"] == pytest.approx(np.sqrt(0.1), abs=0.02)
    assert report["recall"] >= 0.9
    assert report["false_alarm_rate"] == pytest.approx((1 - np.sqrt(0.1)) ** 2, abs=0.02)
    assert report["threshold_prior_corrected"] == pytest.approx(prior_correction(report["threshold"], 0.05))


def test_report_without_a_base_rate_skips_the_correction():
    report = calibration_report(np.array([0.9, 0.8]), np.array([0.1, 0.2, 0.3]), base_rate=None, target_recall=1.0)
    assert report["prior_corrected"] is None and report["threshold_prior_corrected"] is None
    assert report["threshold"] == pytest.approx(0.55) and report["false_alarm_rate"] == 0.0
    assert (report["danger"], report["safe"]) == (2, 3)
