"""Domain check: how far a frame's pooled backbone features lie from the training frames'.

The evidential uncertainty is learned on rendered frames; on a frame unlike anything the
network saw (a real photo, a covered lens) it can be as low as on a familiar one, so the
decision looks equally sure when it should not be. The domain check measures the frame
itself instead of the heads: the pooled backbone features ``f = mean_hw(T)`` (``(C,)``,
:attr:`model.network.EgoLaneOutput.features`) against a Gaussian fitted on validation
frames of the training looks, in the form of probabilistic PCA (Tipping & Bishop 1999),
which keeps a full covariance out of the sidecar. The features are post-ReLU means
(``>= 0``, variance growing with the mean), so the model works on ``g = sqrt(f)``::

    z = W^T (g - mu)                 k leading principal directions W (C, k), variances lambda
    r = (g - mu) - W z               the residual, isotropic variance sigma^2
    D^2 = sum_j z_j^2 / lambda_j + |r|^2 / sigma^2     (Mahalanobis distance under PPCA)
    score = sqrt(D^2 / C)

``score`` is about 1 on frames like the fitting frames and grows with the distance.
A frame is *out of domain* when ``score > threshold``; the threshold is chosen on
rendered frames only (:func:`choose_threshold`: in-domain rendered frames, the held-out
look among them, against heavy corruptions of them, :func:`corrupt`), never on real photos,
which are what it is then measured on.

Storage: a sidecar JSON ``<weights file name>.domain.json`` beside the weights, with the
weights' SHA-256 (as the calibration sidecar, :mod:`model.calibration`). :func:`attach`
puts it into the predictor's ``meta["domain"]`` at load (so an ONNX export carries it);
without a sidecar (or with one fitted for other weights) the predictor reports
``in_domain = None``. ``lanenav fit-domain`` fits it.
"""

from __future__ import annotations

import logging
import os
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from model import sidecar

log = logging.getLogger(__name__)

SIDECAR_SUFFIX = ".domain.json"
FORMAT = "lanenav.domain"
FORMAT_VERSION = 1
#: Principal directions kept by default (the rest share one residual variance). Chosen on
#: rendered frames (``lanenav fit-domain --components``: the separation of the held-out
#: reference from its corruptions was flat from 16 to 64 and lower at 4 and 8).
DEFAULT_COMPONENTS = 16
#: Least share of in-domain rendered frames the chosen threshold must pass.
MIN_IN_DOMAIN_PASS = 0.95


@dataclass(frozen=True, slots=True)
class DomainCheck:
    """A fitted PPCA model of the pooled features and its threshold (module docstring).

    ``mean``: ``(C,)``; ``components``: ``(k, C)`` orthonormal rows; ``variances``:
    ``(k,)``; ``residual_variance``: sigma^2; ``threshold``: on :meth:`score`; ``info``: how
    it was fitted (frames, splits, seed, score quantiles, the choice of the threshold).
    """

    mean: np.ndarray
    components: np.ndarray
    variances: np.ndarray
    residual_variance: float
    threshold: float
    info: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        c = self.mean.shape[0]
        k = self.components.shape[0]
        if self.mean.ndim != 1 or self.components.shape != (k, c) or self.variances.shape != (k,):
            raise ValueError(
                f"domain check shapes disagree: mean {self.mean.shape}, components "
                f"{self.components.shape}, variances {self.variances.shape}"
            )
        if not (np.all(self.variances > 0) and self.residual_variance > 0):
            raise ValueError("domain check variances must be positive")
        if not np.isfinite(self.threshold) or self.threshold <= 0:
            raise ValueError(f"domain threshold must be positive, got {self.threshold}")

    @property
    def feature_dim(self) -> int:
        return int(self.mean.shape[0])

    def score(self, features: np.ndarray) -> np.ndarray:
        """``score`` ``(B,)`` of pooled features ``(B, C)`` (about 1 in domain; see the
        module)."""
        f = np.asarray(features, dtype=np.float64)
        if f.ndim != 2 or f.shape[1] != self.feature_dim:
            raise ValueError(f"features must be (B, {self.feature_dim}), got {f.shape}")
        x = _transform(f) - self.mean
        z = x @ self.components.T  # (B, k)
        r = x - z @ self.components  # (B, C)
        d2 = (z**2 / self.variances).sum(axis=1) + (r**2).sum(axis=1) / self.residual_variance
        return np.sqrt(d2 / self.feature_dim)

    def in_domain(self, features: np.ndarray) -> np.ndarray:
        """``(B,)`` bool: ``score <= threshold``."""
        return self.score(features) <= self.threshold

    def with_threshold(self, threshold: float, info: dict[str, Any] | None = None) -> DomainCheck:
        return DomainCheck(
            self.mean,
            self.components,
            self.variances,
            self.residual_variance,
            float(threshold),
            {**self.info, **(info or {})},
        )

    def to_dict(self) -> dict[str, Any]:
        return {
            "format": FORMAT,
            "format_version": FORMAT_VERSION,
            "mean": [float(v) for v in self.mean],
            "components": [[float(v) for v in row] for row in self.components],
            "variances": [float(v) for v in self.variances],
            "residual_variance": float(self.residual_variance),
            "threshold": float(self.threshold),
            "info": self.info,
        }

    @classmethod
    def from_dict(cls, d: Any) -> DomainCheck:
        if not isinstance(d, dict) or d.get("format") != FORMAT:
            raise ValueError(f"not a {FORMAT} document")
        if d.get("format_version") != FORMAT_VERSION:
            raise ValueError(f"unsupported {FORMAT} version {d.get('format_version')!r}")
        return cls(
            mean=np.asarray(d["mean"], dtype=np.float64),
            components=np.asarray(d["components"], dtype=np.float64),
            variances=np.asarray(d["variances"], dtype=np.float64),
            residual_variance=float(d["residual_variance"]),
            threshold=float(d["threshold"]),
            info=dict(d.get("info") or {}),
        )

    @classmethod
    def from_meta(cls, meta: dict[str, Any] | None) -> DomainCheck | None:
        """The check in a predictor's ``meta["domain"]`` (see :func:`attach`), or None."""
        d = (meta or {}).get("domain")
        if d is None:
            return None
        try:
            return cls.from_dict(d)
        except (KeyError, TypeError, ValueError) as e:
            log.warning("domain check in the model's metadata ignored (%s)", e)
            return None


# ------------------------------------------------------------------ fitting


def _transform(features: np.ndarray) -> np.ndarray:
    return np.sqrt(np.maximum(features, 0.0))


def fit(features: np.ndarray, components: int = DEFAULT_COMPONENTS) -> DomainCheck:
    """Maximum-likelihood PPCA of pooled ``features`` ``(N, C)``; the threshold is a
    placeholder (1.0) until :func:`choose_threshold` sets it."""
    f = _transform(np.asarray(features, dtype=np.float64))
    n, c = f.shape
    k = int(components)
    if not 1 <= k < c:
        raise ValueError(f"components must be in [1, {c - 1}], got {k}")
    if n <= k + 1:
        raise ValueError(f"need more than {k + 1} frames to fit {k} components, got {n}")
    mu = f.mean(axis=0)
    _, s, vt = np.linalg.svd(f - mu, full_matrices=False)
    eig = s**2 / (n - 1)  # covariance eigenvalues, descending
    # PPCA: the discarded directions share their mean variance; a floor keeps a
    # rank-deficient fit (few frames, dead channels) finite.
    floor = 1e-6 * max(float(eig[0]), 1e-12)
    rest = eig[k:]
    sigma2 = max(float(rest.sum() / (c - k)), floor)
    return DomainCheck(
        mean=mu,
        components=vt[:k],
        variances=np.maximum(eig[:k], floor),
        residual_variance=sigma2,
        threshold=1.0,
        info={"fit_frames": int(n), "components": k, "feature_dim": int(c)},
    )


def choose_threshold(
    in_domain_scores: np.ndarray,
    out_scores: np.ndarray,
    min_pass: float = MIN_IN_DOMAIN_PASS,
) -> tuple[float, dict[str, Any]]:
    """The threshold on rendered frames: the most balanced separation of in-domain
    frames from corrupted ones (largest ``pass_in - pass_out``, Youden's J) among the
    thresholds that pass at least ``min_pass`` of the in-domain frames.

    Returns the threshold and what it does on the two sets."""
    a = np.sort(np.asarray(in_domain_scores, dtype=np.float64))
    b = np.asarray(out_scores, dtype=np.float64)
    if len(a) == 0 or len(b) == 0:
        raise ValueError("choose_threshold needs in-domain and corrupted scores")
    lowest = float(np.quantile(a, min_pass, method="higher"))
    cands = np.unique(np.concatenate([a[a >= lowest], b[b >= lowest], [lowest]]))
    best_t, best_j = lowest, -np.inf
    for t in cands:
        j = float(np.mean(a <= t) - np.mean(b <= t))
        if j > best_j + 1e-12:
            best_t, best_j = float(t), j
    return best_t, {
        "min_in_domain_pass": float(min_pass),
        "in_domain_pass": float(np.mean(a <= best_t)),
        "corrupted_flagged": float(np.mean(b > best_t)),
        "in_domain_frames": int(len(a)),
        "corrupted_frames": int(len(b)),
    }


def quantiles(scores: np.ndarray) -> dict[str, float]:
    """Median, 5 % and 95 % of a score distribution, and its count (for reports)."""
    s = np.asarray(scores, dtype=np.float64)
    return {
        "n": int(len(s)),
        "p05": float(np.quantile(s, 0.05)),
        "median": float(np.median(s)),
        "p95": float(np.quantile(s, 0.95)),
    }


# ------------------------------------------------------------------ heavy corruptions

CORRUPTIONS: tuple[str, ...] = (
    "noise",
    "blur",
    "pixelate",
    "fog",
    "dark",
    "channel_swap",
    "invert",
    "shuffle",
    "upside_down",
    "jpeg",
)


def corrupt(image_rgb: np.ndarray, kind: str, rng: np.random.Generator) -> np.ndarray:
    """One heavy corruption of a uint8 ``(3, H, W)`` RGB frame: what the network must not
    take for a road frame of its training distribution (stand-ins for "another domain"
    that need no real photo)."""
    import cv2

    img = np.ascontiguousarray(np.transpose(image_rgb, (1, 2, 0)))  # (H, W, 3)
    h, w = img.shape[:2]
    f = img.astype(np.float32)
    if kind == "noise":
        out = f + rng.normal(0.0, 60.0, f.shape)
    elif kind == "blur":
        out = cv2.GaussianBlur(f, (0, 0), sigmaX=float(rng.uniform(5.0, 9.0)))
    elif kind == "pixelate":
        s = int(rng.integers(10, 17))
        small = cv2.resize(img, (max(1, w // s), max(1, h // s)), interpolation=cv2.INTER_AREA)
        out = cv2.resize(small, (w, h), interpolation=cv2.INTER_NEAREST).astype(np.float32)
    elif kind == "fog":
        a = float(rng.uniform(0.65, 0.85))
        out = (1 - a) * f + a * float(rng.uniform(170, 230))
    elif kind == "dark":
        out = 255.0 * (f / 255.0) ** 3.0 * 0.4 + rng.normal(0.0, 8.0, f.shape)
    elif kind == "channel_swap":
        # a false-colour frame: no identity permutation, so every channel moves
        out = f[:, :, [1, 2, 0] if rng.random() < 0.5 else [2, 0, 1]]
    elif kind == "invert":
        out = 255.0 - f
    elif kind == "shuffle":
        gy, gx = 4, 6
        bh, bw = h // gy, w // gx
        tiles = [
            f[y * bh : (y + 1) * bh, x * bw : (x + 1) * bw] for y in range(gy) for x in range(gx)
        ]
        order = rng.permutation(len(tiles))
        out = f.copy()
        for i, j in enumerate(order):
            y, x = divmod(i, gx)
            out[y * bh : (y + 1) * bh, x * bw : (x + 1) * bw] = tiles[j]
    elif kind == "upside_down":
        out = f[::-1]
    elif kind == "jpeg":
        ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, 2])
        out = cv2.imdecode(buf, cv2.IMREAD_UNCHANGED).astype(np.float32)
    else:
        raise ValueError(f"unknown corruption {kind!r}; expected one of {', '.join(CORRUPTIONS)}")
    out = np.clip(out, 0, 255).astype(np.uint8)
    return np.ascontiguousarray(np.transpose(out, (2, 0, 1)))


def corrupt_set(images_rgb: np.ndarray, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Every frame of ``(N, 3, H, W)`` under one corruption, cycling through
    :data:`CORRUPTIONS`; returns the frames and the corruption names."""
    rng = np.random.default_rng(seed)
    kinds = np.array([CORRUPTIONS[i % len(CORRUPTIONS)] for i in range(len(images_rgb))])
    out = np.stack([corrupt(im, k, rng) for im, k in zip(images_rgb, kinds, strict=True)])
    return out, kinds


def network_features(net: Any, images_rgb: np.ndarray, batch_size: int = 64) -> np.ndarray:
    """Pooled features ``(N, C)`` float64 of uint8 RGB frames ``(N, 3, H, W)`` at the
    network's input size."""
    import torch

    net.eval()
    out = []
    with torch.inference_mode():
        for i in range(0, len(images_rgb), batch_size):
            x = torch.from_numpy(np.ascontiguousarray(images_rgb[i : i + batch_size])).float()
            out.append(net(x / 255.0).features.numpy())
    return np.concatenate(out).astype(np.float64)


# ------------------------------------------------------------------ storage with weights


def sidecar_path(weights: str | os.PathLike) -> Path:
    return sidecar.sidecar_path(weights, SIDECAR_SUFFIX)


def save(check: DomainCheck, weights: str | os.PathLike) -> Path:
    """Write the sidecar of ``weights`` (with the weights' SHA-256)."""
    return sidecar.write_sidecar(weights, SIDECAR_SUFFIX, check.to_dict())


def load_sidecar(weights: str | os.PathLike) -> DomainCheck | None:
    """The sidecar's check, or None when there is none or it does not fit the weights."""
    return sidecar.read_sidecar(
        weights,
        SIDECAR_SUFFIX,
        DomainCheck.from_dict,
        without="no domain check",
        refit="lanenav fit-domain",
    )


def attach(meta: dict[str, Any], weights: str | os.PathLike) -> dict[str, Any]:
    """``meta`` with the sidecar's check (if any) as ``meta["domain"]``."""
    check = load_sidecar(weights)
    if check is None:
        return meta
    return {**meta, "domain": check.to_dict()}


def describe(scores: dict[str, Sequence[float]]) -> dict[str, dict[str, float]]:
    """:func:`quantiles` of each named score set."""
    return {k: quantiles(np.asarray(v)) for k, v in scores.items() if len(v)}


# ------------------------------------------------------------------ the fitting recipe


@dataclass(frozen=True, slots=True)
class RenderedFit:
    """A check fitted and thresholded on rendered frames, and the scores it was judged on
    (``scores``: set name -> ``(N,)``; ``fit``: the fitting frames, ``train_looks``:
    fresh validation frames of the training looks, ``held_out_look``, ``corrupted``)."""

    check: DomainCheck
    scores: dict[str, np.ndarray]


def fit_rendered(
    net: Any,
    splits: Sequence[str],
    count: int,
    seed: int,
    components: int = DEFAULT_COMPONENTS,
    min_pass: float = MIN_IN_DOMAIN_PASS,
    stretches: Sequence[Any] | None = None,
    map_share: float = 0.0,
) -> RenderedFit:
    """The reproducible recipe behind ``lanenav fit-domain``, rendered frames only.

    1. fit PPCA on ``count`` validation frames per split in the training looks (stream
       ``seed``);
    2. render the reference: ``count // 2`` fresh validation frames per split in the
       training looks and as many in the held-out look (stream ``seed + 1``);
    3. corrupt each reference frame once (:func:`corrupt_set`);
    4. :func:`choose_threshold` between the reference and its corruptions.

    ``map_share`` of every set's frames lie on ``stretches`` (real HD-map geometry of the
    *training* maps), as the training frames did (``train.map_share``): a check fitted on
    procedural roads only flags frames on real road geometry as another domain.
    """
    from model.synth import HELD_OUT_LOOK, render_mixed
    from model.synth.stream import split_stretches

    cfg = net.cfg
    size = (cfg.input_width, cfg.input_height)
    half = max(1, count // 2)
    if not 0.0 <= map_share <= 1.0:
        raise ValueError(f"map_share must be in [0, 1], got {map_share}")
    if map_share > 0 and not stretches:
        raise ValueError("map_share > 0 needs map stretches")
    stretches = list(stretches or [])

    def frames(look: str | None, s: int, n: int) -> np.ndarray:
        return np.concatenate(
            [
                render_mixed(
                    sp,
                    "val",
                    s,
                    n,
                    size,
                    look=look,
                    stretches=split_stretches(stretches, k, len(splits)),
                    map_share=map_share,
                )["image"]
                for k, sp in enumerate(splits)
            ]
        )

    fit_frames = frames(None, seed, count)
    check = fit(network_features(net, fit_frames), components)
    train_ref = frames(None, seed + 1, half)
    held_ref = frames(HELD_OUT_LOOK, seed + 1, half)
    reference = np.concatenate([train_ref, held_ref])
    corrupted, kinds = corrupt_set(reference, seed)
    scores = {
        "fit": check.score(network_features(net, fit_frames)),
        "train_looks": check.score(network_features(net, train_ref)),
        "held_out_look": check.score(network_features(net, held_ref)),
        "corrupted": check.score(network_features(net, corrupted)),
    }
    ref_scores = np.concatenate([scores["train_looks"], scores["held_out_look"]])
    threshold, choice = choose_threshold(ref_scores, scores["corrupted"], min_pass)
    choice["flagged_by_set"] = {
        "train_looks": float(np.mean(scores["train_looks"] > threshold)),
        "held_out_look": float(np.mean(scores["held_out_look"] > threshold)),
    }
    # which corruptions the check sees at all: flagged share per kind
    choice["corrupted_flagged_by_kind"] = {
        k: float(np.mean(scores["corrupted"][kinds == k] > threshold)) for k in CORRUPTIONS
    }
    info = {
        "splits": list(splits),
        "count_per_split": int(count),
        "seed": int(seed),
        "part": "val",
        "held_out_look": HELD_OUT_LOOK,
        "map_share": float(map_share if stretches else 0.0),
        "threshold_choice": choice,
        "scores": describe(scores),
    }
    return RenderedFit(check.with_threshold(threshold, info), scores)
