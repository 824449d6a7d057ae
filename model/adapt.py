"""Test-time adaptation: re-estimate the backbone's batch-norm statistics on unlabelled
frames of a new camera, keeping every weight (AdaBN, Li et al., "Revisiting Batch
Normalization For Practical Domain Adaptation", 2016).

A network trained on rendered frames normalises every backbone layer with the mean and
variance it met in training. A team's own camera (sensor, mount, light) shifts those
statistics, and much of the domain gap is that shift: replacing them by the statistics
of the team's frames is the cheapest adaptation there is (no label, no gradient, one
pass over the frames). Only the ``running_mean``, ``running_var`` and
``num_batches_tracked`` buffers of the backbone's ``BatchNorm2d`` layers change; the
convolutions, the affine BN parameters, the attention and the heads do not, so the
geometry and the decision rule the network learnt stay as they were.

The new statistics are the average over the frames (``momentum = None``: each batch
weighs alike, so batches should be of one size), computed in eval mode for everything
but batch norm (dropout off). Works for every backbone of :class:`model.ModelConfig`
(ResNet18 and EfficientNet-Lite0): it walks the modules, not the names.
"""

from __future__ import annotations

import logging
import os
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch
from torch import Tensor, nn

from model.checkpoint import load_checkpoint, read_checkpoint, save_checkpoint
from model.errors import ModelError
from model.network import EgoLaneNet

log = logging.getLogger(__name__)

IMAGE_SUFFIXES = (".jpg", ".jpeg", ".png")


class AdaptError(ModelError):
    """Adaptation that cannot run (no readable frame)."""


@dataclass(frozen=True, slots=True)
class AdaptResult:
    """``frames`` used, ``skipped`` (unreadable) with the first ``problems``, and the
    number of batch-norm layers re-estimated."""

    frames: int
    skipped: int
    layers: int
    problems: tuple[str, ...] = ()


def batchnorm_layers(net: EgoLaneNet) -> list[nn.modules.batchnorm._BatchNorm]:
    """The backbone's batch-norm layers (every ``_BatchNorm`` under ``net.backbone``)."""
    return [m for m in net.backbone.modules() if isinstance(m, nn.modules.batchnorm._BatchNorm)]


def adapt_batchnorm(net: EgoLaneNet, batches: Iterable[Tensor]) -> int:
    """Replace the running statistics of the backbone's batch norm by those of
    ``batches`` (float32 ``(B, 3, H, W)`` RGB in [0, 1], as :meth:`EgoLaneNet.forward`
    takes). Returns the number of frames seen; leaves ``net`` in eval mode.

    Raises :class:`AdaptError` when ``batches`` is empty (the statistics would be reset
    to zero mean and unit variance, which is no adaptation at all).
    """
    layers = batchnorm_layers(net)
    momenta = [bn.momentum for bn in layers]
    seen = 0
    net.eval()
    try:
        for bn in layers:
            bn.reset_running_stats()
            bn.momentum = None  # cumulative average over the batches
            bn.train()
        with torch.no_grad():
            for x in batches:
                net(x)
                seen += int(x.shape[0])
    finally:
        for bn, m in zip(layers, momenta, strict=True):
            bn.momentum = m
        net.eval()
    if seen == 0:
        raise AdaptError("no frame to adapt on")
    return seen


def find_frames(folder: str | os.PathLike) -> list[Path]:
    """Image files under ``folder`` (recursively), sorted."""
    root = Path(folder)
    if not root.is_dir():
        raise AdaptError(f"{root}: no such folder")
    return sorted(p for p in root.rglob("*") if p.is_file() and p.suffix.lower() in IMAGE_SUFFIXES)


def _frame_batches(
    paths: list[Path], net: EgoLaneNet, batch_size: int, problems: list[str]
) -> Iterator[Tensor]:
    """Batches of the frames through the service's own decode, crop and resize; a frame
    that does not decode is skipped and named in ``problems``."""
    from model.preprocess import decode_image, prepare, to_input_tensor

    pending: list[Any] = []
    size_wh = (net.cfg.input_width, net.cfg.input_height)
    for p in paths:
        try:
            # decoded as the service decodes a request (reduced-scale JPEG where it can)
            img = decode_image(p.read_bytes(), size_wh)
        except (OSError, ModelError) as e:
            problems.append(f"{p}: {e}")
            continue
        pending.append(prepare(img, net.cfg)[0])
        if len(pending) == batch_size:
            yield to_input_tensor(pending)
            pending = []
    if pending:
        yield to_input_tensor(pending)


def adapt_checkpoint(
    weights: str | os.PathLike,
    frames_dir: str | os.PathLike,
    out: str | os.PathLike,
    *,
    batch_size: int = 16,
) -> AdaptResult:
    """Adapt the checkpoint ``weights`` on the frames under ``frames_dir`` and write
    ``out``: the same config, storage dtype and metadata, plus ``meta["adapted_on"]``
    (the folder, the frame count, the source weights). The calibration sidecar of
    ``weights`` is not carried over: it was fitted for the other statistics."""
    if batch_size < 1:
        raise ValueError(f"batch_size must be >= 1, got {batch_size}")
    payload = read_checkpoint(weights)
    net, cfg, meta = load_checkpoint(weights)
    paths = find_frames(frames_dir)
    if not paths:
        raise AdaptError(f"{frames_dir}: no JPEG or PNG frames")
    problems: list[str] = []
    try:
        frames = adapt_batchnorm(net, _frame_batches(paths, net, batch_size, problems))
    except AdaptError:
        raise AdaptError(
            f"{frames_dir}: none of the {len(paths)} frames could be read; first: {problems[0]}"
        ) from None
    from model.sidecar import file_sha256

    meta = dict(meta)
    meta.pop("calibration", None)
    meta["adapted_on"] = {
        "what": "batch-norm running statistics of the backbone re-estimated on these "
        "unlabelled frames (AdaBN); every other tensor as in from_weights",
        "frames_dir": str(frames_dir),
        "frames": frames,
        "skipped": len(problems),
        "batch_size": batch_size,
        "from_weights": str(weights),
        "from_sha256": file_sha256(weights),
    }
    save_checkpoint(out, net, cfg, meta, half=payload.get("dtype") == "float16")
    for line in problems[:5]:
        log.warning("skipped %s", line)
    return AdaptResult(
        frames=frames,
        skipped=len(problems),
        layers=len(batchnorm_layers(net)),
        problems=tuple(problems[:10]),
    )


__all__ = [
    "AdaptError",
    "AdaptResult",
    "adapt_batchnorm",
    "adapt_checkpoint",
    "batchnorm_layers",
    "find_frames",
]
