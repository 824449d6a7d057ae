"""Evidential outputs and the two-head decision (paper Section III-B, Sensoy et al. 2018).

For a head with evidence ``e`` (M classes, ``e >= 0``): ``alpha = e + 1``,
``p = alpha / S`` and ``u = M / S`` with ``S = sum(alpha)`` (paper eq. 2). ``u`` lies in
``(0, 1]``; ``u = 1`` means no evidence at all.

Decision: head ``h = argmin_i u_i`` (ties go to the left head), index
``argmax_m p^h_m`` (ties go to the lower index), accepted when ``u_h <= threshold``.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
import torch
from torch import Tensor

# u = M / S; with M = 3, u <= 0.5 means S >= 6, i.e. at least 3 units of total evidence
# for the chosen head, half-way between "no evidence" (u = 1) and certainty (u -> 0).
# The evaluation's uncertainty-precision curve is the place to tune it per deployment.
DEFAULT_THRESHOLD = 0.5

HEAD_NAMES = ("left", "right")


def dirichlet(evidence: Tensor) -> tuple[Tensor, Tensor, Tensor]:
    """``evidence (..., M) -> (alpha (..., M), probs (..., M), uncertainty (...))``."""
    alpha = evidence + 1.0
    strength = alpha.sum(dim=-1, keepdim=True)
    probs = alpha / strength
    uncertainty = evidence.shape[-1] / strength.squeeze(-1)
    return alpha, probs, uncertainty


def dirichlet_np(evidence: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """NumPy twin of :func:`dirichlet` (used by the ONNX Runtime backend)."""
    evidence = np.asarray(evidence, dtype=np.float64)
    alpha = evidence + 1.0
    strength = alpha.sum(axis=-1, keepdims=True)
    return alpha, alpha / strength, evidence.shape[-1] / strength[..., 0]


class Decision(NamedTuple):
    """Batched decision: ``head`` (B,) 0 = left / 1 = right, ``index`` (B,), ``accepted`` (B,).

    Same array type as the inputs (torch tensors in, tensors out; else NumPy).
    """

    head: Tensor | np.ndarray
    index: Tensor | np.ndarray
    accepted: Tensor | np.ndarray


def decide(
    probs: Tensor | np.ndarray,
    uncertainty: Tensor | np.ndarray,
    threshold: float = DEFAULT_THRESHOLD,
) -> Decision:
    """The paper's decision for a batch.

    Args:
        probs: ``(B, 2, M)`` expected probabilities (head 0 left, head 1 right).
        uncertainty: ``(B, 2)``.
        threshold: accept when the chosen head's ``u <= threshold`` (1.0 accepts all).
    """
    if not 0.0 <= float(threshold) <= 1.0:
        raise ValueError(f"threshold must be in [0, 1], got {threshold}")
    if isinstance(probs, Tensor):
        u = torch.as_tensor(uncertainty)
        head = (u[:, 1] < u[:, 0]).long()  # strict: a tie keeps the left head
        rows = torch.arange(probs.shape[0], device=probs.device)
        chosen = probs[rows, head]  # (B, M)
        index = chosen.argmax(dim=-1)  # first maximum on ties
        accepted = u[rows, head] <= threshold
        return Decision(head, index, accepted)
    p = np.asarray(probs)
    u = np.asarray(uncertainty)
    head = (u[:, 1] < u[:, 0]).astype(np.int64)
    rows = np.arange(p.shape[0])
    index = p[rows, head].argmax(axis=-1).astype(np.int64)
    accepted = u[rows, head] <= threshold
    return Decision(head, index, accepted)


def zero_evidence_share(evidence: Tensor) -> float:
    """Share of head outputs (sample x head) whose total evidence is exactly zero.

    With ReLU evidence a head can "die" (all logits negative, u = 1, zero gradient from
    the NLL); this is the number to log to notice it.
    """
    total = evidence.detach().sum(dim=-1)  # (B, 2)
    return float((total == 0).float().mean()) if total.numel() else 0.0
