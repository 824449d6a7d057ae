"""The F1 metric of DESIGN.md on hand-made predictions with known answers."""

import math

import numpy as np
import pytest

from model.metrics import (
    confusion_matrix,
    decisions,
    f1_score,
    lane_from_left,
    uncertainty_precision_curve,
)


def test_f1_score__hand_made_case():
    # 5 samples: 3 accepted of which 2 correct; 2 rejected (one would have been right).
    labels = np.array([[0, 2], [1, 1], [2, 0], [0, 3], [-1, -1]])
    head = np.array([0, 1, 0, 1, 0])
    index = np.array([0, 1, 1, 0, 0])
    accepted = np.array([True, True, True, False, False])
    s = f1_score(head, index, accepted, labels)
    assert s.correct == 2 and s.accepted == 3 and s.total == 5
    assert s.precision == pytest.approx(2 / 3)
    assert s.recall == pytest.approx(2 / 5)
    assert s.f1 == pytest.approx(2 * (2 / 3) * (2 / 5) / (2 / 3 + 2 / 5))


def test_f1_score__no_rejection_equals_accuracy():
    rng = np.random.default_rng(0)
    labels = rng.integers(0, 3, size=(200, 2))
    head = rng.integers(0, 2, size=200)
    index = rng.integers(0, 3, size=200)
    s = f1_score(head, index, np.ones(200, bool), labels)
    accuracy = np.mean(labels[np.arange(200), head] == index)
    assert s.f1 == pytest.approx(accuracy)


def test_f1_score__unknown_and_out_of_range_labels_are_never_correct():
    labels = np.array([[-1, -1], [3, 0], [4, 1]])
    head = np.array([0, 0, 0])
    index = np.array([0, 2, 2])
    s = f1_score(head, index, np.ones(3, bool), labels)
    assert s.correct == 0 and s.f1 == 0.0


def test_decisions__picks_least_uncertain_head_and_rejects_above_threshold():
    probs = np.array(
        [
            [[0.7, 0.2, 0.1], [0.1, 0.1, 0.8]],
            [[0.7, 0.2, 0.1], [0.1, 0.1, 0.8]],
            [[0.3, 0.4, 0.3], [0.3, 0.4, 0.3]],
        ]
    )
    u = np.array([[0.2, 0.4], [0.5, 0.3], [0.9, 0.9]])
    head, index, accepted = decisions(probs, u, threshold=0.5)
    assert head.tolist() == [0, 1, 0]  # tie goes left
    assert index.tolist() == [0, 2, 1]
    assert accepted.tolist() == [True, True, False]


def test_uncertainty_precision_curve__monotone_for_calibrated_toy():
    # Low uncertainty samples are right, high ones wrong: precision falls with threshold.
    labels = np.array([[0, 0]] * 4)
    head = np.zeros(4, int)
    index = np.array([0, 0, 1, 1])
    u = np.array([0.1, 0.2, 0.6, 0.8])
    c = uncertainty_precision_curve(head, index, u, labels, thresholds=np.array([0.05, 0.3, 1.0]))
    assert math.isnan(c["precision"][0])
    assert c["precision"][1:] == [1.0, 0.5]
    assert c["accepted_share"] == [0.0, 0.5, 1.0]


def test_lane_from_left__right_head_counts_from_the_right():
    assert lane_from_left(
        np.array([0, 1, 1]), np.array([2, 0, 2]), np.array([4, 4, 3])
    ).tolist() == [2, 3, 0]


def test_confusion_matrix__bins_out_of_range_and_unknown():
    m = confusion_matrix(np.array([0, 1, 5, -1, 3]), np.array([0, 2, 1, 1, 0]), 3)
    assert m.shape == (5, 3)
    assert m[0, 0] == 1 and m[1, 2] == 1 and m[3, 1] == 1 and m[3, 0] == 1 and m[4, 1] == 1
    assert m.sum() == 5
