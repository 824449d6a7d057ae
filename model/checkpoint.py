"""Checkpoints: weights plus the model's arguments and metadata.

A checkpoint is a ``torch.save`` dict (loaded back with ``weights_only=True``, so a file
cannot run code)::

    {"format": "lanenav.egolanenet", "format_version": 1,
     "config": ModelConfig.to_dict(), "meta": {...}, "dtype": "float32" | "float16",
     "state_dict": {...}, "extra": {...} | None}

``meta`` is JSON-serialisable: ``name``, ``version``, ``data`` (training data
description), ``metrics``, anything else. ``extra`` is for the trainer (optimizer state,
step) and is ignored by :func:`load_checkpoint`.
"""

from __future__ import annotations

import json
import logging
import os
import tempfile
from pathlib import Path
from typing import Any

import torch

from model.config import ModelConfig
from model.errors import CheckpointError, WeightsNotFoundError
from model.network import EgoLaneNet

log = logging.getLogger(__name__)

FORMAT = "lanenav.egolanenet"
FORMAT_VERSION = 1


def save_checkpoint(
    path: str | os.PathLike,
    model: EgoLaneNet,
    cfg: ModelConfig,
    meta: dict[str, Any],
    extra: dict[str, Any] | None = None,
    half: bool = False,
) -> Path:
    """Write a checkpoint atomically (temp file + rename); returns the path.

    ``half=True`` stores floating tensors as float16 (half the size; loads back as
    float32, differences ~1e-3 relative). ``meta`` must be JSON-serialisable.
    """
    if model.cfg != cfg:
        raise ValueError("cfg does not match the model's own config")
    try:
        meta = json.loads(json.dumps(meta))
    except (TypeError, ValueError) as e:
        raise ValueError(f"checkpoint meta must be JSON-serialisable: {e}") from e
    state = {}
    for k, v in model.state_dict().items():
        v = v.detach().cpu()
        state[k] = v.half() if half and v.is_floating_point() else v.clone()
    payload = {
        "format": FORMAT,
        "format_version": FORMAT_VERSION,
        "config": cfg.to_dict(),
        "meta": meta,
        "dtype": "float16" if half else "float32",
        "state_dict": state,
        "extra": extra,
    }
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=path.name + ".", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            torch.save(payload, f)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


def read_checkpoint(path: str | os.PathLike) -> dict[str, Any]:
    """The raw checkpoint dict, validated for format (for resuming training: ``extra``)."""
    path = Path(path)
    if not path.is_file():
        raise WeightsNotFoundError(f"no checkpoint at {path}")
    try:
        payload = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as e:  # torch raises pickle/zip/runtime errors for corrupt files
        raise CheckpointError(f"{path}: not a readable checkpoint ({type(e).__name__})") from e
    if not isinstance(payload, dict) or payload.get("format") != FORMAT:
        raise CheckpointError(f"{path}: not a lanenav EgoLaneNet checkpoint")
    if payload.get("format_version") != FORMAT_VERSION:
        raise CheckpointError(
            f"{path}: checkpoint format version {payload.get('format_version')!r}, "
            f"this code reads {FORMAT_VERSION}"
        )
    for key in ("config", "state_dict", "meta"):
        if not isinstance(payload.get(key), dict):
            raise CheckpointError(f"{path}: checkpoint has no {key!r} dict")
    return payload


def load_checkpoint(
    path: str | os.PathLike, expected_config: ModelConfig | None = None
) -> tuple[EgoLaneNet, ModelConfig, dict[str, Any]]:
    """Rebuild the exact network (float32, eval mode) from a checkpoint.

    Raises:
        WeightsNotFoundError: no file at ``path``.
        CheckpointError: corrupt file, unknown format, a config this code cannot build,
            a config other than ``expected_config``, or weights that do not match.
    """
    payload = read_checkpoint(path)
    try:
        cfg = ModelConfig.from_dict(payload["config"])
    except (TypeError, ValueError) as e:
        raise CheckpointError(f"{path}: incompatible model config: {e}") from e
    if expected_config is not None and cfg != expected_config:
        diff = {
            k: (v, expected_config.to_dict()[k])
            for k, v in cfg.to_dict().items()
            if expected_config.to_dict()[k] != v
        }
        raise CheckpointError(f"{path}: checkpoint config differs from expected: {diff}")
    net = EgoLaneNet(cfg)
    state = {
        k: v.float() if torch.is_tensor(v) and v.is_floating_point() else v
        for k, v in payload["state_dict"].items()
    }
    try:
        net.load_state_dict(state, strict=True)
    except RuntimeError as e:
        first = str(e).strip().splitlines()
        raise CheckpointError(
            f"{path}: weights do not match the config: {' '.join(first[:3])[:300]}"
        ) from e
    net.eval()
    return net, cfg, dict(payload["meta"])
