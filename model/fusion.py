"""Fuse both heads into one distribution over the map's lanes (pure NumPy).

Each head carries one unit of mass:

* ``(1 - u) * p_m`` goes to the lane class ``m`` names: lane ``m`` counted from the left
  for the left head, lane ``lane_count - 1 - m`` for the right head;
* the rest, ``u`` plus ``(1 - u) * p_m`` of classes that name no lane of this road
  (``m >= lane_count``: the head contradicts the map's lane count), is *leftover* mass,
  spread uniformly over all lanes (subjective logic's uncertainty mass with a uniform
  base rate). A head is uncertain when the ego lane lies beyond its range (the KL term
  trains that) but also when its side is occluded or out of view, so its leftover says
  nothing about which lane; the other head decides.

The two heads' distributions are averaged with weights equal to their confidence
``1 - u`` (plus a small floor so two fully uncertain heads still average evenly): the
soft form of the paper's decision (trust the head with the lower uncertainty). Example
with ``lane_count = 5``: a left head with ``u = 1`` is uniform (0.2 each); a right head
with ``u = 0.2`` sure of class 0 puts 0.8 + 0.04 on lane 4 and 0.04 on the others;
fused (weights 0.01 : 0.81) lane 4 = 0.832.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

# Keeps the weights finite and equal when both heads are fully uncertain (u = 1).
CONFIDENCE_FLOOR = 0.01


def lane_from_left(head: str, index: int, lane_count: int) -> int:
    """Lane counted from the left (0 = leftmost) for a head's class ``index`` (DESIGN.md)."""
    if head == "left":
        return index
    if head == "right":
        return lane_count - 1 - index
    raise ValueError(f"head must be 'left' or 'right', got {head!r}")


def _check_probs(name: str, probs: Sequence[float]) -> np.ndarray:
    p = np.asarray(probs, dtype=np.float64).reshape(-1)
    if p.size < 1 or not np.all(np.isfinite(p)) or np.any(p < 0):
        raise ValueError(f"{name} must be finite non-negative probabilities, got {p.tolist()}")
    total = p.sum()
    if abs(total - 1.0) > 1e-3:
        raise ValueError(f"{name} must sum to 1, got {total:.6f}")
    return p / total


def _check_u(name: str, u: float) -> float:
    u = float(u)
    if not np.isfinite(u) or not 0.0 <= u <= 1.0:
        raise ValueError(f"{name} must be in [0, 1], got {u}")
    return u


def _head_distribution(p: np.ndarray, u: float, lane_count: int, from_right: bool) -> np.ndarray:
    m = p.size
    dist = np.zeros(lane_count)
    reach = min(m, lane_count)
    dist[:reach] = (1.0 - u) * p[:reach]
    dist += (1.0 - dist.sum()) / lane_count
    return dist[::-1] if from_right else dist


def fuse_heads(
    probs_left: Sequence[float],
    probs_right: Sequence[float],
    u_left: float,
    u_right: float,
    lane_count: int,
) -> np.ndarray:
    """Distribution ``(lane_count,)`` over lanes counted from the left; sums to 1.

    Args:
        probs_left, probs_right: each head's expected probabilities ``(M,)``.
        u_left, u_right: each head's uncertainty in ``[0, 1]``.
        lane_count: lanes of the carriageway from the map (>= 1).
    """
    if isinstance(lane_count, bool) or int(lane_count) != lane_count or lane_count < 1:
        raise ValueError(f"lane_count must be an int >= 1, got {lane_count!r}")
    lane_count = int(lane_count)
    pl = _check_probs("probs_left", probs_left)
    pr = _check_probs("probs_right", probs_right)
    if pl.size != pr.size:
        raise ValueError(f"heads disagree on M: {pl.size} vs {pr.size}")
    left = _head_distribution(pl, _check_u("u_left", u_left), lane_count, from_right=False)
    right = _head_distribution(pr, _check_u("u_right", u_right), lane_count, from_right=True)
    c_left = 1.0 - _check_u("u_left", u_left) + CONFIDENCE_FLOOR
    c_right = 1.0 - _check_u("u_right", u_right) + CONFIDENCE_FLOOR
    fused = (c_left * left + c_right * right) / (c_left + c_right)
    return fused / fused.sum()


def fuse_heads_batch(probs: np.ndarray, uncertainty: np.ndarray, lane_count: int) -> np.ndarray:
    """:func:`fuse_heads` for many frames of one lane count (no input checks; for
    calibration fitting): ``probs (N, 2, M)``, ``uncertainty (N, 2)`` -> ``(N, lane_count)``."""
    p = np.asarray(probs, dtype=np.float64)
    u = np.asarray(uncertainty, dtype=np.float64)
    n = int(lane_count)
    reach = min(p.shape[-1], n)
    dist = np.zeros((p.shape[0], 2, n))
    dist[:, :, :reach] = (1.0 - u)[..., None] * p[:, :, :reach]
    dist += (1.0 - dist.sum(axis=-1, keepdims=True)) / n
    dist[:, 1] = dist[:, 1, ::-1]  # the right head counts from the right
    c = 1.0 - u + CONFIDENCE_FLOOR  # (N, 2)
    fused = (c[:, :1] * dist[:, 0] + c[:, 1:] * dist[:, 1]) / c.sum(axis=1, keepdims=True)
    return fused / fused.sum(axis=1, keepdims=True)
