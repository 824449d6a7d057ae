"""Inference: image in, :class:`LanePrediction` out (torch or ONNX Runtime backend).

The predictor owns preprocessing (3:2 crop + resize via ``model.geometry``), the
backend call, the Dirichlet conversion and the decision, and maps the vanishing point and
horizon back to the *original* image: the network works in input pixels ``p_in = H p``,
so points go back by ``H^-1`` and lines by ``H^T`` (``transform_line(H^-1, l)``).
"""

from __future__ import annotations

import logging
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import numpy as np
import torch

from model import geometry
from model.checkpoint import load_checkpoint
from model.config import ModelConfig
from model.domain import DomainCheck
from model.errors import WeightsNotFoundError
from model.evidential import DEFAULT_THRESHOLD, HEAD_NAMES, decide, dirichlet_np
from model.network import EgoLaneNet
from model.preprocess import decode_image_scaled, prepare, to_input_array

log = logging.getLogger(__name__)

DEFAULT_WEIGHTS = Path(__file__).resolve().parent / "weights" / "default.pt"
Backend = Literal["torch", "onnx"]


@dataclass(frozen=True, slots=True)
class LanePrediction:
    """The network's answer for one image.

    ``head``/``index``: the paper's decision (``index`` lanes between the ego lane and
    the chosen head's boundary). ``probs``/``uncertainty``: per head. ``accepted``:
    ``uncertainty[head] <= threshold`` and the frame not out of domain.
    ``domain_score``/``in_domain``: the domain check (:mod:`model.domain`; about 1 on
    frames like the training frames), None when the weights have no fitted check; an
    out-of-domain frame (``in_domain`` False) is never accepted. ``vanishing_point_px``: ``(x, y)`` in original
    image pixels. ``horizon``: ``(a, b, c)`` with ``a x + b y + c = 0`` in original
    pixels, ``(a, b)`` a unit vector from the sky side to the road side.
    """

    head: str
    index: int
    probs: dict[str, tuple[float, ...]]
    uncertainty: dict[str, float]
    accepted: bool
    vanishing_point_px: tuple[float, float]
    horizon: tuple[float, float, float]
    domain_score: float | None = None
    in_domain: bool | None = None

    def to_dict(self) -> dict[str, Any]:
        return {
            "head": self.head,
            "index": self.index,
            "probs": {k: list(v) for k, v in self.probs.items()},
            "uncertainty": dict(self.uncertainty),
            "accepted": self.accepted,
            "vanishing_point_px": list(self.vanishing_point_px),
            "horizon": list(self.horizon),
            "domain_score": self.domain_score,
            "in_domain": self.in_domain,
        }


def _upscale_homography(shape: tuple[int, ...], size_wh: tuple[int, int]) -> np.ndarray:
    """Homography from full-size pixels to the pixels of a reduced decode of ``shape``.

    Pixel centres as in ``model.geometry``: ``x_small = (x + 0.5) * s - 0.5``.
    """
    sx, sy = shape[1] / size_wh[0], shape[0] / size_wh[1]
    return np.array([[sx, 0.0, 0.5 * sx - 0.5], [0.0, sy, 0.5 * sy - 0.5], [0.0, 0.0, 1.0]])


def attach_sidecars(meta: dict[str, Any], weights: Path) -> dict[str, Any]:
    """``meta`` with the calibration and domain-check sidecars fitted for ``weights``
    (a sidecar beside the file wins over what an exported file carries)."""
    from model import calibration, domain

    return domain.attach(calibration.attach(meta, weights), weights)


class _TorchBackend:
    def __init__(self, net: EgoLaneNet) -> None:
        self.net = net.eval()

    def run(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        with torch.inference_mode():
            out = self.net(torch.from_numpy(x))
        return out.evidence.numpy(), out.vp.numpy(), out.horizon.numpy(), out.features.numpy()


class EgoLanePredictor:
    """Runs EgoLaneNet on BGR images; build it with :meth:`from_pretrained`.

    Attributes: ``name``, ``version`` (from the checkpoint meta), ``threshold``,
    ``config`` (:class:`ModelConfig`), ``backend`` ("torch" | "onnx"), ``meta``,
    ``domain`` (the :class:`~model.domain.DomainCheck` in ``meta["domain"]``, or None).
    """

    def __init__(
        self,
        backend: Any,
        config: ModelConfig,
        meta: dict[str, Any],
        backend_name: Backend,
        threshold: float | None = None,
    ) -> None:
        self._backend = backend
        self.config = config
        self.meta = meta
        self.backend = backend_name
        self.name = str(meta.get("name", "egolanenet"))
        self.version = str(meta.get("version", "unversioned"))
        # None: the checkpoint's own decision threshold (chosen at training), else the default
        t = (
            float(meta.get("threshold", DEFAULT_THRESHOLD))
            if threshold is None
            else float(threshold)
        )
        if not 0.0 <= t <= 1.0:
            raise ValueError(f"threshold must be in [0, 1], got {t}")
        self.threshold = t
        self.domain = DomainCheck.from_meta(meta)
        if self.domain is not None and self.domain.feature_dim != config.feature_channels:
            log.warning(
                "domain check ignored: fitted on %d features, the network has %d",
                self.domain.feature_dim,
                config.feature_channels,
            )
            self.domain = None

    @classmethod
    def from_pretrained(
        cls,
        path: str | os.PathLike | None = None,
        backend: Backend = "torch",
        threshold: float | None = None,
        intra_op_threads: int | None = None,
        onnx_spinning: bool = True,
    ) -> EgoLanePredictor:
        """Load weights: a ``.pt`` checkpoint (either backend) or an ``.onnx`` file (onnx).

        ``path=None`` means the shipped ``model/weights/default.pt``; a missing file raises
        :class:`WeightsNotFoundError` (the predictor never serves random weights). With
        ``backend="onnx"`` and a ``.pt`` file the network is exported in memory.
        ``intra_op_threads`` sets ONNX Runtime's thread count; torch's threads belong to
        the calling thread (``torch.set_num_threads`` there; the service loads and runs
        the model on its one inference thread, ``service/inference.py``).
        ``onnx_spinning``: whether ONNX Runtime's pool threads busy-wait between runs
        (:class:`model.onnx_backend.OnnxBackend`; torch ignores it).
        """
        if backend not in ("torch", "onnx"):
            raise ValueError(f"backend must be 'torch' or 'onnx', got {backend!r}")
        if path is None:
            path = DEFAULT_WEIGHTS
            if not path.is_file():
                raise WeightsNotFoundError(
                    f"the default weights {path} are missing (a broken install?); "
                    "reinstall, or pass a checkpoint path"
                )
        path = Path(path)
        if not path.is_file():
            raise WeightsNotFoundError(f"no weights file at {path}")
        from model.onnx_backend import OnnxBackend, export_onnx_bytes

        # the lane-likelihood calibration and the domain check fitted for these weights
        # (sidecars), if any
        if path.suffix == ".onnx":
            if backend != "onnx":
                raise ValueError("an .onnx file needs backend='onnx'")
            ort = OnnxBackend(path, intra_op_threads, onnx_spinning)
            return cls(ort, ort.config, attach_sidecars(ort.meta, path), "onnx", threshold)
        net, cfg, meta = load_checkpoint(path)
        meta = attach_sidecars(meta, path)
        if backend == "onnx":
            ort = OnnxBackend(export_onnx_bytes(net, meta), intra_op_threads, onnx_spinning)
            return cls(ort, cfg, meta, "onnx", threshold)
        return cls(_TorchBackend(net), cfg, meta, "torch", threshold)

    @classmethod
    def from_network(
        cls,
        net: EgoLaneNet,
        meta: dict[str, Any] | None = None,
        backend: Backend = "torch",
        threshold: float | None = None,
        intra_op_threads: int | None = None,
        onnx_spinning: bool = True,
    ) -> EgoLanePredictor:
        """Wrap an in-memory network (evaluation, tests, benchmarks); the options as in
        :meth:`from_pretrained`."""
        meta = dict(meta or {})
        if backend == "onnx":
            from model.onnx_backend import OnnxBackend, export_onnx_bytes

            ort = OnnxBackend(export_onnx_bytes(net, meta), intra_op_threads, onnx_spinning)
            return cls(ort, net.cfg, meta, "onnx", threshold)
        if backend != "torch":
            raise ValueError(f"backend must be 'torch' or 'onnx', got {backend!r}")
        return cls(_TorchBackend(net), net.cfg, meta, "torch", threshold)

    def onnx_bytes(self) -> bytes:
        """The ONNX model this predictor runs (``backend == "onnx"`` only)."""
        if self.backend != "onnx":
            raise ValueError("onnx_bytes() needs backend='onnx'")
        return self._backend.model_bytes

    def run_raw(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Backend call on a prepared batch ``(B, 3, H, W)`` float32 RGB [0, 1]."""
        return self._backend.run(x)

    def predict(
        self, image_bgr: np.ndarray, original_size_wh: tuple[int, int] | None = None
    ) -> LanePrediction:
        """Predict for one upright ``HxWx3 uint8`` BGR image of any size.

        ``original_size_wh``: when ``image_bgr`` is a reduced-scale decode of a larger
        image (``decode_image_scaled``), the full size ``(W, H)``; the vanishing point and
        horizon are then reported in its pixels. None = the pixels of ``image_bgr``.
        """
        sizes = None if original_size_wh is None else [original_size_wh]
        return self.predict_batch([image_bgr], sizes)[0]

    def predict_bytes(self, data: bytes) -> LanePrediction:
        """Decode JPEG/PNG bytes (EXIF, reduced scale) and predict in full-size pixels."""
        cfg = self.config
        image, size_wh = decode_image_scaled(data, (cfg.input_width, cfg.input_height))
        return self.predict(image, size_wh)

    def predict_batch(
        self,
        images: list[np.ndarray],
        original_sizes_wh: list[tuple[int, int]] | None = None,
    ) -> list[LanePrediction]:
        """Predict for several images (any sizes) in one backend call."""
        if len(images) == 0:
            return []
        if original_sizes_wh is not None and len(original_sizes_wh) != len(images):
            raise ValueError("original_sizes_wh must have one entry per image")
        cfg = self.config
        prepared = [prepare(img, cfg) for img in images]
        x = to_input_array([p[0] for p in prepared])
        evidence, vp_n, normal, features = self._backend.run(x)
        _, probs, unc = dirichlet_np(evidence)
        dec = decide(probs, unc, self.threshold)
        if self.domain is not None:
            score = self.domain.score(features)
            inside = score <= self.domain.threshold
        else:
            score, inside = None, None
        results = []
        for i, (_, h_mat) in enumerate(prepared):
            if original_sizes_wh is not None:
                h_mat = h_mat @ _upscale_homography(images[i].shape, original_sizes_wh[i])
            h_inv = np.linalg.inv(h_mat)
            vp_in = geometry.from_normalized(vp_n[i], cfg.input_width, cfg.input_height)
            line_in = geometry.horizon_from_normal(normal[i], vp_in)
            vp_orig = geometry.transform_point(h_inv, vp_in)
            line_orig = geometry.transform_line(h_inv, line_in)  # = H^T l, renormalised
            head = int(dec.head[i])
            results.append(
                LanePrediction(
                    head=HEAD_NAMES[head],
                    index=int(dec.index[i]),
                    probs={
                        n: tuple(float(v) for v in probs[i, k]) for k, n in enumerate(HEAD_NAMES)
                    },
                    uncertainty={n: float(unc[i, k]) for k, n in enumerate(HEAD_NAMES)},
                    # an out-of-domain frame is rejected however sure its heads are
                    accepted=bool(dec.accepted[i]) and (inside is None or bool(inside[i])),
                    vanishing_point_px=(float(vp_orig[0]), float(vp_orig[1])),
                    horizon=(float(line_orig[0]), float(line_orig[1]), float(line_orig[2])),
                    domain_score=None if score is None else float(score[i]),
                    in_domain=None if inside is None else bool(inside[i]),
                )
            )
        return results
