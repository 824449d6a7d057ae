"""Calibration of the camera's lane likelihood, fitted on validation frames, stored with
the weights.

The lane model (``mapmatch.lanemodel``) multiplies the camera's distribution over the
map's lanes with the GNSS term and the track, so that distribution must mean what it
says: of the frames where it gives a lane 0.8, about 80 % must be in that lane. The raw
two-head fusion (:func:`model.fusion.fuse_heads`) is not: evidential heads trained with
the KL term are typically under- or over-confident by a large factor.

Two parameters, fitted by negative log-likelihood of the true lane (lane from the left,
the lane count being known) on frames of the validation partition:

* ``evidence_scale`` ``s``: a temperature on the Dirichlet strength. Each head's evidence
  ``e = alpha - 1`` (recovered from its probabilities and uncertainty: ``S = M / u``,
  ``alpha = p S``) becomes ``s e``: ``s < 1`` widens the probabilities *and* raises the
  uncertainty, so it also moves mass into the fusion's uniform leftover;
* ``temperature`` ``T`` on the fused distribution: ``q ∝ fuse(...)^(1 / T)``.

Identity is ``s = T = 1``. A rejected decision is not special: its calibrated
distribution is simply flat-ish.

Storage: a sidecar JSON ``<weights file name>.calibration.json`` next to the weights
(``default.pt`` -> ``default.pt.calibration.json``), carrying the SHA-256 of the weights
it was fitted for. :func:`attach` puts it into the predictor's ``meta["calibration"]``
at load (so ONNX exports carry it); a missing sidecar means identity, a sidecar fitted for
other weights is ignored with a warning.
"""

from __future__ import annotations

import logging
import math
import os
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from model import sidecar
from model.fusion import fuse_heads_batch

log = logging.getLogger(__name__)

SIDECAR_SUFFIX = ".calibration.json"
FORMAT = "lanenav.calibration"
FORMAT_VERSION = 1
_LOG_RANGE = (-4.0, 3.0)  # search range of log s and log T


@dataclass(frozen=True, slots=True)
class Calibration:
    """``evidence_scale`` and ``temperature`` (see the module docstring); ``info``: how
    it was fitted (frames, seed, NLL and ECE before/after)."""

    evidence_scale: float = 1.0
    temperature: float = 1.0
    info: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        for name in ("evidence_scale", "temperature"):
            v = getattr(self, name)
            if not (isinstance(v, int | float) and math.isfinite(v) and v > 0):
                raise ValueError(f"calibration {name} must be a finite number > 0, got {v!r}")

    @property
    def is_identity(self) -> bool:
        return self.evidence_scale == 1.0 and self.temperature == 1.0

    def lane_likelihood(
        self,
        probs: dict[str, Sequence[float]],
        uncertainty: dict[str, float],
        lane_count: int,
    ) -> np.ndarray:
        """Calibrated distribution ``(lane_count,)`` over lanes from the left (sums to 1)
        from one prediction's per-head ``probs`` and ``uncertainty`` (``LanePrediction``)."""
        p = np.array([probs["left"], probs["right"]], dtype=np.float64)
        u = np.array([uncertainty["left"], uncertainty["right"]], dtype=np.float64)
        return self._apply(p[None], u[None], np.array([lane_count]))[0]

    def _groups(self, p: np.ndarray, u: np.ndarray, lane_count: np.ndarray):
        """``(rows, distributions (len(rows), n))`` per lane count ``n`` of a batch."""
        p2, u2 = scale_evidence(p, u, self.evidence_scale)
        lane_count = np.asarray(lane_count, dtype=np.int64)
        for n in np.unique(lane_count):
            rows = np.flatnonzero(lane_count == n)
            f = fuse_heads_batch(p2[rows], u2[rows], int(n))
            if self.temperature != 1.0:
                logf = np.log(np.maximum(f, 1e-300)) / self.temperature
                f = np.exp(logf - logf.max(axis=1, keepdims=True))
                f /= f.sum(axis=1, keepdims=True)
            yield rows, f

    def _apply(self, p: np.ndarray, u: np.ndarray, lane_count: np.ndarray) -> list[np.ndarray]:
        """Batch form: ``p (N, 2, M)``, ``u (N, 2)``, ``lane_count (N,)``."""
        out: list[np.ndarray] = [np.empty(0)] * len(lane_count)
        for rows, f in self._groups(p, u, lane_count):
            for r, row in zip(rows, f, strict=True):
                out[r] = row
        return out

    def _nll(self, p: np.ndarray, u: np.ndarray, lane_count: np.ndarray, t: np.ndarray) -> float:
        """Mean NLL of true lanes ``t`` (vectorised :func:`nll` of :meth:`_apply`)."""
        total = 0.0
        for rows, f in self._groups(p, u, lane_count):
            total -= float(np.log(np.maximum(f[np.arange(len(rows)), t[rows]], 1e-12)).sum())
        return total / len(t)

    # -- storage ---------------------------------------------------------------------------
    def to_dict(self) -> dict[str, Any]:
        return {"format": FORMAT, "format_version": FORMAT_VERSION, **asdict(self)}

    @classmethod
    def from_dict(cls, d: Any) -> Calibration:
        if not isinstance(d, dict) or d.get("format") != FORMAT:
            raise ValueError("not a lanenav calibration")
        if d.get("format_version") != FORMAT_VERSION:
            raise ValueError(f"calibration format version {d.get('format_version')!r}")
        info = d.get("info", {})
        return cls(
            float(d["evidence_scale"]),
            float(d["temperature"]),
            dict(info) if isinstance(info, dict) else {},
        )

    @classmethod
    def from_meta(cls, meta: dict[str, Any] | None) -> Calibration:
        """The calibration in a predictor's ``meta`` (identity when there is none)."""
        d = (meta or {}).get("calibration")
        if d is None:
            return cls()
        try:
            return cls.from_dict(d)
        except (ValueError, KeyError, TypeError) as e:
            log.warning("calibration in the model's meta ignored (%s): using identity", e)
            return cls()


def scale_evidence(p: np.ndarray, u: np.ndarray, s: float) -> tuple[np.ndarray, np.ndarray]:
    """Probabilities and uncertainty after multiplying each head's evidence by ``s``.

    ``p (..., M)``, ``u (...)``; evidence is recovered as ``alpha - 1`` with
    ``alpha = p M / u`` (paper eq. 2), clipped at 0 against rounding.
    """
    p = np.asarray(p, dtype=np.float64)
    u = np.clip(np.asarray(u, dtype=np.float64), 1e-9, 1.0)
    m = p.shape[-1]
    evidence = np.maximum(p * (m / u)[..., None] - 1.0, 0.0)
    alpha = s * evidence + 1.0
    strength = alpha.sum(axis=-1)
    return alpha / strength[..., None], m / strength


# ------------------------------------------------------------------ metrics and fitting


def nll(dists: Sequence[np.ndarray], true_lane: np.ndarray) -> float:
    """Mean negative log-likelihood of the true lanes."""
    return float(
        -np.mean([math.log(max(float(d[t]), 1e-12)) for d, t in zip(dists, true_lane, strict=True)])
    )


def reliability(
    dists: Sequence[np.ndarray], true_lane: np.ndarray, bins: int = 10
) -> dict[str, Any]:
    """Reliability of the top lane: per confidence bin (equal width on [0, 1]) the mean
    confidence, the accuracy and the count, and the expected calibration error
    ``ECE = sum_b n_b / N |acc_b - conf_b|``."""
    conf = np.array([float(np.max(d)) for d in dists])
    hit = np.array([int(np.argmax(d)) == int(t) for d, t in zip(dists, true_lane, strict=True)])
    return reliability_of(conf, hit, bins)


def reliability_of(conf: np.ndarray, hit: np.ndarray, bins: int = 10) -> dict[str, Any]:
    """:func:`reliability` from the answers' confidences ``(N,)`` in [0, 1] and whether
    each was right ``(N,)`` (e.g. a lane model's posterior of its answer)."""
    conf = np.asarray(conf, dtype=np.float64)
    hit = np.asarray(hit, dtype=bool)
    edges = np.linspace(0.0, 1.0, bins + 1)
    idx = np.clip(np.digitize(conf, edges[1:-1]), 0, bins - 1)
    mean_conf, acc, count = [], [], []
    ece = 0.0
    for b in range(bins):
        sel = idx == b
        n = int(sel.sum())
        count.append(n)
        mean_conf.append(float(conf[sel].mean()) if n else float("nan"))
        acc.append(float(hit[sel].mean()) if n else float("nan"))
        if n:
            ece += n / len(conf) * abs(acc[-1] - mean_conf[-1])
    return {
        "edges": edges.tolist(),
        "confidence": mean_conf,
        "accuracy": acc,
        "count": count,
        "ece": float(ece),
        "top_lane_accuracy": float(hit.mean()) if len(hit) else float("nan"),
    }


def _golden(f, lo: float, hi: float, iters: int = 40) -> float:
    g = (math.sqrt(5) - 1) / 2
    a, b = lo, hi
    c, d = b - g * (b - a), a + g * (b - a)
    fc, fd = f(c), f(d)
    for _ in range(iters):
        if fc < fd:
            b, d, fd = d, c, fc
            c = b - g * (b - a)
            fc = f(c)
        else:
            a, c, fc = c, d, fd
            d = a + g * (b - a)
            fd = f(d)
    return (a + b) / 2


def fit(
    probs: np.ndarray, uncertainty: np.ndarray, lane_count: np.ndarray, true_lane: np.ndarray
) -> Calibration:
    """NLL fit of ``(evidence_scale, temperature)`` by coordinate descent (golden-section
    search on their logarithms until the NLL settles; each is 1-D unimodal in practice).

    ``probs (N, 2, M)``, ``uncertainty (N, 2)``, ``lane_count (N,)``, ``true_lane (N,)``
    (lane from the left, ``0 <= true_lane < lane_count``).
    """
    ok = (lane_count >= 1) & (true_lane >= 0) & (true_lane < lane_count)
    if ok.sum() < 10:
        raise ValueError(f"need at least 10 frames with a known lane, got {int(ok.sum())}")
    p, u, n, t = probs[ok], uncertainty[ok], lane_count[ok], true_lane[ok]

    def loss(ls: float, lt: float) -> float:
        return Calibration(math.exp(ls), math.exp(lt))._nll(p, u, n, t)

    ls, lt, best = 0.0, 0.0, loss(0.0, 0.0)
    for _round in range(8):  # the two trade off along a ridge: a few rounds to settle
        ls = _golden(lambda x, lt=lt: loss(x, lt), *_LOG_RANGE)
        lt = _golden(lambda x, ls=ls: loss(ls, x), *_LOG_RANGE)
        cur = loss(ls, lt)
        if best - cur < 1e-6:
            break
        best = cur
    return Calibration(math.exp(ls), math.exp(lt))


# ------------------------------------------------------------------ storage with weights


def sidecar_path(weights: str | os.PathLike) -> Path:
    return sidecar.sidecar_path(weights, SIDECAR_SUFFIX)


def save(calibration: Calibration, weights: str | os.PathLike) -> Path:
    """Write the sidecar of ``weights`` (with the weights' SHA-256)."""
    return sidecar.write_sidecar(weights, SIDECAR_SUFFIX, calibration.to_dict(), indent=2)


def load_sidecar(weights: str | os.PathLike) -> Calibration | None:
    """The sidecar's calibration, or None when there is none or it does not fit."""
    return sidecar.read_sidecar(
        weights,
        SIDECAR_SUFFIX,
        Calibration.from_dict,
        without="lane likelihood uncalibrated",
        refit="lanenav calibrate",
    )


def attach(meta: dict[str, Any], weights: str | os.PathLike) -> dict[str, Any]:
    """``meta`` with the sidecar's calibration (if any) as ``meta["calibration"]``."""
    cal = load_sidecar(weights)
    if cal is None:
        return meta
    return {**meta, "calibration": cal.to_dict()}


# ------------------------------------------------------------------ validation frames


@dataclass(frozen=True, slots=True)
class ValidationOutputs:
    """Network outputs and truth on validation frames."""

    probs: np.ndarray  # (N, 2, M)
    uncertainty: np.ndarray  # (N, 2)
    lane_count: np.ndarray  # (N,)
    true_lane: np.ndarray  # (N,) lane from the left
    split: np.ndarray  # (N,) split names


def validation_outputs(
    net: Any,
    splits: Sequence[str],
    count: int,
    seed: int,
    input_size: tuple[int, int],
    *,
    stretches: Sequence[Any] | None = None,
    map_share: float = 0.0,
) -> ValidationOutputs:
    """Render ``count`` frames per split of the **validation** partition (``seed``) with
    :func:`model.synth.render_set` (as ``lanenav eval --part val`` does) and run ``net``.

    ``map_share`` of each split's frames lie on ``stretches`` (real road geometry of the
    training maps), as the checkpoint's training frames did (``train.map_share``): a
    calibration fitted on generated roads only is fitted to another mix of roads than the
    one the network learnt on, and than the drives it is fused on."""
    from model.evaluate import run_network
    from model.synth import render_mixed
    from model.synth.stream import split_stretches

    probs, unc, counts, truth, names = [], [], [], [], []
    for k, split in enumerate(splits):
        own = split_stretches(stretches, k, len(splits))
        frames = render_mixed(
            split, "val", seed, count, input_size, stretches=own, map_share=map_share
        )
        out = run_network(net, frames["image"])
        probs.append(out.probs)
        unc.append(out.uncertainty)
        counts.append(frames["lane_count"].astype(np.int64))
        truth.append(frames["labels"][:, 0].astype(np.int64))
        names += [split] * count
    return ValidationOutputs(
        np.concatenate(probs),
        np.concatenate(unc),
        np.concatenate(counts),
        np.concatenate(truth),
        np.array(names),
    )


def calibrate(vo: ValidationOutputs) -> tuple[Calibration, dict[str, Any]]:
    """Fit on the even-indexed frames, report NLL / ECE before and after on the odd
    (held-out) half. Returns the calibration (its ``info`` holds the report) and the
    reliability tables for the diagram."""
    idx = np.arange(len(vo.true_lane))
    fit_sel, test_sel = idx % 2 == 0, idx % 2 == 1
    cal = fit(
        vo.probs[fit_sel], vo.uncertainty[fit_sel], vo.lane_count[fit_sel], vo.true_lane[fit_sel]
    )
    ok = test_sel & (vo.lane_count >= 1) & (vo.true_lane >= 0) & (vo.true_lane < vo.lane_count)
    p, u, n, t = vo.probs[ok], vo.uncertainty[ok], vo.lane_count[ok], vo.true_lane[ok]
    before = Calibration()._apply(p, u, n)
    after = cal._apply(p, u, n)
    rel_before, rel_after = reliability(before, t), reliability(after, t)
    info = {
        "fit_frames": int(fit_sel.sum()),
        "report_frames": int(ok.sum()),
        "nll_before": nll(before, t),
        "nll_after": nll(after, t),
        "ece_before": rel_before["ece"],
        "ece_after": rel_after["ece"],
        "top_lane_accuracy": rel_after["top_lane_accuracy"],
    }
    return Calibration(cal.evidence_scale, cal.temperature, info), {
        "before": rel_before,
        "after": rel_after,
    }


def plot_reliability(
    tables: dict[str, Any],
    path: str | os.PathLike,
    title: str = "",
    xlabel: str = "confidence of the top lane",
    panel_title: str = "{key} calibration",
) -> None:
    """Reliability diagram (accuracy against confidence), one panel per table in
    ``tables`` (``before`` / ``after`` for the calibration; ``panel_title`` formats
    ``key``)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    keys = list(tables)
    fig, axes = plt.subplots(1, len(keys), figsize=(4.5 * len(keys), 4.2), sharey=True)
    axes = np.atleast_1d(axes)
    for ax, key in zip(axes, keys, strict=True):
        r = tables[key]
        edges = np.asarray(r["edges"])
        centres = (edges[:-1] + edges[1:]) / 2
        acc = np.nan_to_num(np.asarray(r["accuracy"], float), nan=0.0)
        ax.bar(centres, acc, width=edges[1] - edges[0], edgecolor="k", alpha=0.7, label="accuracy")
        conf = np.asarray(r["confidence"], float)
        ax.plot(conf, np.asarray(r["accuracy"], float), "o", color="C3", label="bin mean")
        ax.plot([0, 1], [0, 1], "k--", lw=1)
        for c, a, k in zip(centres, acc, r["count"], strict=True):
            if k:
                ax.text(c, a + 0.02, str(k), ha="center", fontsize=7)
        ax.set_xlim(0, 1)
        ax.set_ylim(0, 1.08)
        ax.set_xlabel(xlabel)
        ax.set_title(f"{panel_title.format(key=key)}: ECE {r['ece']:.3f}", fontsize=9)
    axes[0].set_ylabel("accuracy")
    axes[0].legend(loc="upper left", fontsize=8)
    if title:
        fig.suptitle(title, fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
