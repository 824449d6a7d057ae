"""Training losses of the paper (Section III, eqs. 3-6).

* ``L_ml^i = -sum_m y_m log p_m`` for heads whose label is in range (``0 <= y < M``);
* ``L_kld^i = (1 - sum_m y_m) KL(Dir(alpha^i) || Dir(1))``: the one-hot ``y`` is all
  zero for labels ``>= M`` (out of range) and for unknown labels (``-1``), so exactly
  those samples are driven towards ``alpha = 1`` (``u = 1``);
* ``L_g = ||p_hat - p_gt||^2 + (1 - l_hat . l_gt)`` on samples with valid geometry;
* ``L_total = sum_i [L_ml^i + w L_kld^i] + (1 - w) L_g`` with
  ``w = min(1, 2 iter / maxiter)`` (:func:`w_schedule`).

Batch reduction: the per-sample sum over both heads, averaged over the batch (``L_g``:
averaged over samples with ``geo_valid``; 0 when there are none).
"""

from __future__ import annotations

from collections.abc import Mapping

import torch
from torch import Tensor

from model.evidential import dirichlet, zero_evidence_share
from model.network import EgoLaneOutput


def w_schedule(step: int, max_steps: int) -> float:
    """``w = min(1, 2 step / max_steps)`` (paper eq. 6); 0 at the start, 1 from half-way."""
    if max_steps <= 0:
        raise ValueError(f"max_steps must be positive, got {max_steps}")
    if step < 0:
        raise ValueError(f"step must be >= 0, got {step}")
    return min(1.0, 2.0 * step / max_steps)


def kl_dirichlet_uniform(alpha: Tensor) -> Tensor:
    """``KL(Dir(alpha) || Dir(1, ..., 1))`` over the last axis, closed form.

    ``log G(S) - sum log G(a_k) - log G(K) + sum (a_k - 1)(psi(a_k) - psi(S))`` with
    ``S = sum a_k`` (``log G(1) = 0`` for the uniform's own parameters).
    """
    k = alpha.shape[-1]
    s = alpha.sum(dim=-1, keepdim=True)
    log_norm = (
        torch.lgamma(s.squeeze(-1))
        - torch.lgamma(alpha).sum(dim=-1)
        - torch.lgamma(alpha.new_tensor(float(k)))
    )
    digamma_term = ((alpha - 1.0) * (torch.digamma(alpha) - torch.digamma(s))).sum(dim=-1)
    return log_norm + digamma_term


def _check_labels(labels: Tensor, b: int) -> None:
    if labels.shape != (b, 2):
        raise ValueError(f"labels must have shape ({b}, 2), got {tuple(labels.shape)}")
    if labels.dtype not in (torch.int64, torch.int32):
        raise ValueError(f"labels must be integer (long), got {labels.dtype}")
    if bool((labels < -1).any()):
        raise ValueError("labels must be >= -1 (-1 = unknown)")


def evidential_loss(evidence: Tensor, labels: Tensor) -> tuple[Tensor, Tensor]:
    """``(L_ml, L_kld)`` for evidence ``(B, 2, M)`` and raw labels long ``(B, 2)``.

    Labels are raw lane counts: ``0..M-1`` in range (NLL), ``>= M`` out of range and
    ``-1`` unknown (KL only). Both terms are summed over heads and averaged over ``B``.
    """
    b, heads, m = evidence.shape
    _check_labels(labels, b)
    alpha, probs, _ = dirichlet(evidence)
    in_range = (labels >= 0) & (labels < m)  # (B, 2)
    idx = labels.clamp(0, m - 1).long().unsqueeze(-1)  # (B, 2, 1)
    # NLL of the expected probability; clamp only guards log(0) for float16 inputs.
    nll = -torch.log(probs.gather(-1, idx).squeeze(-1).clamp_min(1e-12))  # (B, 2)
    ml = (nll * in_range).sum(dim=1).mean()
    kld = (kl_dirichlet_uniform(alpha) * (~in_range)).sum(dim=1).mean()
    return ml, kld


def geometric_loss(
    vp: Tensor, horizon: Tensor, vp_gt: Tensor, horizon_gt: Tensor, valid: Tensor | None = None
) -> Tensor:
    """``||p_hat - p_gt||^2 + (1 - l_hat . l_gt)`` averaged over valid samples.

    ``vp``, ``vp_gt``: ``(B, 2)`` normalised input coords; ``horizon``, ``horizon_gt``:
    ``(B, 2)`` unit normals. ``valid``: bool ``(B,)`` (None = all valid).
    """
    per = ((vp - vp_gt) ** 2).sum(dim=1) + (1.0 - (horizon * horizon_gt).sum(dim=1))  # (B,)
    if valid is None:
        return per.mean()
    valid = valid.to(per.dtype)
    # Zero (still differentiable) when no sample has geometry, instead of 0/0 = NaN.
    return (per * valid).sum() / valid.sum().clamp_min(1.0)


def total_loss(
    out: EgoLaneOutput, targets: Mapping[str, Tensor], w: float, geometry: bool = True
) -> tuple[Tensor, dict[str, float]]:
    """``L_total = L_ml + w L_kld + (1 - w) L_g`` and its parts as floats for logging.

    ``targets``: ``labels`` long ``(B, 2)``, ``vp`` ``(B, 2)``, ``horizon`` ``(B, 2)``,
    ``geo_valid`` bool ``(B,)``. ``geometry=False`` (the ``use_vpl=False`` ablation)
    drops ``L_g``; ``vp``/``horizon`` targets are then not read.
    """
    if not 0.0 <= w <= 1.0:
        raise ValueError(f"w must be in [0, 1], got {w}")
    ml, kld = evidential_loss(out.evidence, targets["labels"])
    loss = ml + w * kld
    parts = {"ml": float(ml.detach()), "kld": float(kld.detach()), "w": float(w)}
    if geometry:
        geo = geometric_loss(
            out.vp, out.horizon, targets["vp"], targets["horizon"], targets.get("geo_valid")
        )
        loss = loss + (1.0 - w) * geo
        parts["geo"] = float(geo.detach())
    parts["loss"] = float(loss.detach())
    parts["zero_evidence"] = zero_evidence_share(out.evidence)
    return loss, parts
