"""ROC AUC, accuracy and calibration, with numbers worked by hand."""

import numpy as np
import pytest

from fear_ros.bag.metrics import accuracy, evaluate, reliability, roc_auc


def test_roc_auc_counts_ordered_pairs_with_ties_as_half():
    # danger 0.9, 0.4; safe 0.1, 0.4, 0.8. Pairs (d > s): 0.9 beats all 3; 0.4 beats 0.1, ties 0.4 (1/2),
    # loses to 0.8: (3 + 1.5) / 6 = 0.75
    scores = np.array([0.9, 0.4, 0.1, 0.4, 0.8])
    labels = np.array([1, 1, 0, 0, 0], bool)
    assert roc_auc(scores, labels) == pytest.approx(0.75)
    assert roc_auc(np.array([0.2, 0.9]), np.array([0, 1], bool)) == 1.0
    assert roc_auc(np.array([0.5, 0.5]), np.array([0, 1], bool)) == 0.5
    with pytest.raises(ValueError, match="both classes"):
        roc_auc(np.array([0.5]), np.array([1], bool))


def test_accuracy_plain_and_balanced():
    scores = np.array([0.9, 0.2, 0.1, 0.1, 0.1, 0.6])
    labels = np.array([1, 1, 0, 0, 0, 0], bool)
    result = accuracy(scores, labels)
    assert result["accuracy"] == pytest.approx(4 / 6)
    assert result["true_positive_rate"] == 0.5 and result["true_negative_rate"] == 0.75
    assert result["balanced_accuracy"] == pytest.approx(0.625)


def test_reliability_bins_ece_and_brier():
    # Two bins in use: [0.0, 0.5) holds scores 0.2, 0.2 (labels 0, 1); [0.5, 1.0] holds 0.8, 0.8 (1, 1).
    scores = np.array([0.2, 0.2, 0.8, 0.8])
    labels = np.array([0, 1, 1, 1], bool)
    result = reliability(scores, labels, bins=2)
    low, high = result["bins"]
    assert low["count"] == 2 and low["mean_score"] == pytest.approx(0.2) and low["danger_fraction"] == 0.5
    assert high["mean_score"] == pytest.approx(0.8) and high["danger_fraction"] == 1.0
    assert result["expected_calibration_error"] == pytest.approx(0.5 * 0.3 + 0.5 * 0.2)
    assert result["brier"] == pytest.approx((0.04 + 0.64 + 0.04 + 0.04) / 4)
    # balanced: the one safe state weighs 1/2, the three danger states 1/6 each
    balanced = reliability(scores, labels, bins=2, balanced=True)
    assert balanced["bins"][0]["weight"] == pytest.approx(0.5 + 1 / 6)
    assert balanced["bins"][0]["danger_fraction"] == pytest.approx((1 / 6) / (0.5 + 1 / 6))


def test_evaluate_reports_none_auc_for_one_class():
    result = evaluate(np.array([0.3, 0.4]), np.array([0, 0], bool))
    assert result["roc_auc"] is None and result["safe_states"] == 2 and result["danger_states"] == 0
