"""The evaluation metric used everywhere a table says F1 (``../shared/DESIGN.md``).

For each labelled sample the decision is *correct* when it is accepted and the label of
the chosen head equals the chosen index. ``precision = correct / accepted``,
``recall = correct / all samples``, ``F1 = 2PR / (P + R)``. With no rejection
(threshold 1) F1 equals accuracy.

Samples whose lane cannot be told (label ``-1``, e.g. an intersection without markings)
stay in "all samples": an accepted decision on them is never correct, a rejected one
costs recall only. A chosen head whose label is out of range (``>= M``) can never match
an index in ``0..M-1``, so accepting it is an error too.

Everything here is numpy on plain arrays so that it can be checked on hand-made
predictions without a network.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from model.evidential import decide


@dataclass(frozen=True, slots=True)
class F1Score:
    """Precision, recall and F1 of ego-lane decisions (all as fractions in [0, 1])."""

    precision: float
    recall: float
    f1: float
    accepted_share: float
    correct: int
    accepted: int
    total: int

    def to_dict(self) -> dict[str, float | int]:
        return asdict(self)


def decisions(
    probs: np.ndarray, uncertainty: np.ndarray, threshold: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The paper's decision (:func:`model.evidential.decide`) as plain numpy arrays.

    Args:
        probs: ``(N, 2, M)`` expected probabilities, head 0 = left, head 1 = right.
        uncertainty: ``(N, 2)`` evidential uncertainty ``u = M / sum(alpha)`` per head.
        threshold: accept when the chosen head's ``u <= threshold``.

    Returns:
        ``head (N,)`` (0 left, 1 right; ties go left), ``index (N,)``, ``accepted (N,)``.
    """
    d = decide(
        np.asarray(probs, dtype=np.float64), np.asarray(uncertainty, dtype=np.float64), threshold
    )
    return d.head, d.index, d.accepted


def f1_score(
    head: np.ndarray, index: np.ndarray, accepted: np.ndarray, labels: np.ndarray
) -> F1Score:
    """F1 as defined in DESIGN.md.

    Args:
        head: ``(N,)`` chosen head (0 left, 1 right).
        index: ``(N,)`` chosen class of that head.
        accepted: ``(N,)`` bool.
        labels: ``(N, 2)`` raw lane counts to the left and right boundary (``-1`` unknown).
    """
    head = np.asarray(head, dtype=np.int64)
    index = np.asarray(index, dtype=np.int64)
    accepted = np.asarray(accepted, dtype=bool)
    labels = np.asarray(labels, dtype=np.int64)
    total = len(head)
    if total == 0:
        raise ValueError("f1_score needs at least one sample")
    chosen_label = labels[np.arange(total), head]
    correct_mask = accepted & (chosen_label == index) & (chosen_label >= 0)
    correct = int(correct_mask.sum())
    n_accepted = int(accepted.sum())
    precision = correct / n_accepted if n_accepted else 0.0
    recall = correct / total
    f1 = 2 * precision * recall / (precision + recall) if precision + recall > 0 else 0.0
    return F1Score(
        precision=precision,
        recall=recall,
        f1=f1,
        accepted_share=n_accepted / total,
        correct=correct,
        accepted=n_accepted,
        total=total,
    )


def uncertainty_precision_curve(
    head: np.ndarray,
    index: np.ndarray,
    chosen_uncertainty: np.ndarray,
    labels: np.ndarray,
    thresholds: np.ndarray | None = None,
) -> dict[str, list[float]]:
    """Precision and acceptance share as the uncertainty threshold varies (paper Fig. 6).

    Precision at a threshold with nothing accepted is reported as NaN (undefined), not 0.
    """
    if thresholds is None:
        thresholds = np.round(np.linspace(0.05, 1.0, 20), 4)
    chosen_uncertainty = np.asarray(chosen_uncertainty, dtype=np.float64)
    precision, share, f1 = [], [], []
    for t in thresholds:
        s = f1_score(head, index, chosen_uncertainty <= t, labels)
        precision.append(s.precision if s.accepted else float("nan"))
        share.append(s.accepted_share)
        f1.append(s.f1)
    return {
        "threshold": [float(t) for t in thresholds],
        "precision": precision,
        "accepted_share": share,
        "f1": f1,
    }


def lane_from_left(head: np.ndarray, index: np.ndarray, lane_count: np.ndarray) -> np.ndarray:
    """The absolute lane (0 = leftmost) from the paper's decision and a known lane count."""
    head = np.asarray(head)
    index = np.asarray(index)
    lane_count = np.asarray(lane_count)
    return np.where(head == 0, index, lane_count - 1 - index)


def confusion_matrix(labels: np.ndarray, predicted: np.ndarray, num_classes: int) -> np.ndarray:
    """Rows = true class (``0..M-1``, then ``>= M``, then unknown), columns = predicted.

    Returns an integer matrix of shape ``(M + 2, M)``.
    """
    labels = np.asarray(labels, dtype=np.int64)
    predicted = np.asarray(predicted, dtype=np.int64)
    rows = np.where(labels < 0, num_classes + 1, np.minimum(labels, num_classes))
    out = np.zeros((num_classes + 2, num_classes), dtype=np.int64)
    np.add.at(out, (rows, predicted), 1)
    return out
