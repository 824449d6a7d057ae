"""Training samples from folders of labelled frames (real drives, or ``lanenav synth`` output).

A folder holds image files and ``labels.jsonl``, one JSON object a line, in the format
``lanenav synth`` writes: ``file`` (relative to the folder), ``left``, ``right`` (lane
counts to the boundaries, ``-1`` unknown), optional ``lane_count``, and optionally ``vp``
(``[x, y]`` pixels of that image) and ``horizon`` (``[a, b, c]`` in the same pixels, road
side positive). Where ``vp``/``horizon`` are absent the sample's geometric loss is skipped
(``geo_valid = False``).

Frames go through the same decode and 3:2 crop + resize as inference
(:func:`model.geometry.crop_resize`), so a user fine-tuning on their own drives trains on
exactly what the service will see.
"""

from __future__ import annotations

import json
import logging
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import torch
from torch.utils.data import IterableDataset, get_worker_info

from model.errors import ModelError
from model.geometry import crop_resize, to_normalized, transform_line, transform_point

log = logging.getLogger(__name__)


class LabelsError(ModelError):
    """A ``labels.jsonl`` folder that cannot be used for training."""


@dataclass(frozen=True, slots=True)
class LabelledFrame:
    path: Path
    left: int
    right: int
    lane_count: int
    vp_px: tuple[float, float] | None
    horizon: tuple[float, float, float] | None


def read_labels(folder: str | Path) -> list[LabelledFrame]:
    """Parse ``folder/labels.jsonl``; every bad line is reported at once."""
    folder = Path(folder)
    path = folder / "labels.jsonl"
    if not path.is_file():
        raise LabelsError(f"{folder}: no labels.jsonl")
    frames, problems = [], []
    for n, line in enumerate(path.read_text(encoding="utf-8").splitlines(), start=1):
        if not line.strip():
            continue
        try:
            row = json.loads(line)
            left, right = int(row["left"]), int(row["right"])
            lane_count = int(row.get("lane_count", left + right + 1 if left >= 0 else -1))
            vp = tuple(map(float, row["vp"])) if row.get("vp") is not None else None
            hz = tuple(map(float, row["horizon"])) if row.get("horizon") is not None else None
            if vp is not None and len(vp) != 2 or hz is not None and len(hz) != 3:
                raise ValueError("vp needs 2 numbers and horizon 3")
            file = folder / str(row["file"])
            if not file.is_file():
                raise ValueError(f"image {file} not found")
        except (KeyError, ValueError, TypeError, json.JSONDecodeError) as e:
            problems.append(f"line {n}: {e}")
            continue
        frames.append(LabelledFrame(file, left, right, lane_count, vp, hz))  # type: ignore[arg-type]
    if problems:
        raise LabelsError(f"{path}: {len(problems)} bad line(s): " + "; ".join(problems[:10]))
    if not frames:
        raise LabelsError(f"{path}: no frames")
    return frames


def load_sample(frame: LabelledFrame, input_size: tuple[int, int]) -> dict[str, Any]:
    """One frame as a training sample dict (same keys and types as ``SynthStream``)."""
    img = cv2.imread(str(frame.path), cv2.IMREAD_COLOR)
    if img is None:
        raise LabelsError(f"cannot decode {frame.path}")
    w, h = input_size
    small, H = crop_resize(img, w, h)
    geo_valid = frame.vp_px is not None and frame.horizon is not None
    vp_n = np.zeros(2, np.float32)
    normal = np.array([0.0, 1.0], np.float32)
    if geo_valid:
        vp_in = transform_point(H, np.array(frame.vp_px))
        vp_n = to_normalized(vp_in, w, h).astype(np.float32)
        normal = transform_line(H, np.array(frame.horizon))[:2].astype(np.float32)
    rgb = np.ascontiguousarray(small[:, :, ::-1].transpose(2, 0, 1))
    return {
        "image": torch.from_numpy(rgb),
        "labels": torch.tensor([frame.left, frame.right], dtype=torch.long),
        "vp": torch.from_numpy(vp_n),
        "horizon": torch.from_numpy(normal),
        "geo_valid": torch.tensor(geo_valid),
        "lane_count": torch.tensor(frame.lane_count, dtype=torch.long),
        "occlusion": torch.tensor(0.0),
    }


class LabelledFolderStream(IterableDataset):
    """Endless shuffled stream over one or more labelled folders (seeded per worker)."""

    def __init__(
        self,
        folders: list[str],
        input_size: tuple[int, int],
        augment: bool,
        seed: int,
        augment_config: Any | None = None,
    ):
        self.frames = [f for folder in folders for f in read_labels(folder)]
        self.input_size = input_size
        self.augment = augment
        self.seed = seed
        self.augment_config = augment_config

    def __iter__(self) -> Iterator[dict[str, Any]]:
        info = get_worker_info()
        rng = np.random.default_rng([self.seed, info.id if info else 0])
        while True:
            for i in rng.permutation(len(self.frames)):
                sample = load_sample(self.frames[i], self.input_size)
                if self.augment:
                    sample = augment_sample(sample, rng, self.augment_config)
                yield sample


class MixedStream(IterableDataset):
    """Draw each sample from ``real`` with probability ``real_ratio``, else from ``synth``."""

    def __init__(self, synth: IterableDataset, real: IterableDataset, real_ratio: float, seed: int):
        self.synth, self.real, self.real_ratio, self.seed = synth, real, real_ratio, seed

    def __iter__(self) -> Iterator[dict[str, Any]]:
        info = get_worker_info()
        rng = np.random.default_rng([self.seed, 7, info.id if info else 0])
        synth, real = iter(self.synth), iter(self.real)
        while True:
            yield next(real) if rng.random() < self.real_ratio else next(synth)


def augment_sample(
    sample: dict[str, Any], rng: np.random.Generator, cfg: Any | None = None
) -> dict[str, Any]:
    """The renderer's training augmentations (colour jitter, homography, mirror, masks)
    applied to a loaded sample, with the labels moved along (``vp' = H vp``,
    ``horizon' = H^-T horizon``, mirror swaps left and right)."""
    from model.synth import augment as aug

    cfg = cfg or aug.AugmentConfig()
    img = np.ascontiguousarray(sample["image"].numpy().transpose(1, 2, 0)[:, :, ::-1])  # BGR
    h, w = img.shape[:2]
    img = aug.color_jitter(img, rng, cfg.jitter * rng.random())
    H = np.eye(3)
    if rng.random() < cfg.homography_prob:
        H = aug.random_homography(rng, w, h, cfg)
    mirrored = rng.random() < cfg.mirror_prob
    if mirrored:
        H = aug.mirror_homography(w) @ H
    out = dict(sample)
    if not np.allclose(H, np.eye(3)):
        img = aug.warp(img, H, w, h)
        if bool(sample["geo_valid"]):
            vp_px = np.array(
                [(float(sample["vp"][0]) + 1) / 2 * w, (float(sample["vp"][1]) + 1) / 2 * h]
            )
            a, b = (float(v) for v in sample["horizon"])
            line = np.array([a, b, -(a * vp_px[0] + b * vp_px[1])])
            vp_new = transform_point(H, vp_px)
            out["vp"] = torch.from_numpy(to_normalized(vp_new, w, h).astype(np.float32))
            out["horizon"] = torch.from_numpy(transform_line(H, line)[:2].astype(np.float32))
        if mirrored:
            out["labels"] = sample["labels"].flip(0)
    occ = 0.0
    if rng.random() < cfg.rect_prob:
        img, occ = aug.apply_mask(
            img, aug.random_rectangles(rng, (w, h), cfg.rect_max, cfg.rect_max_frac)
        )
    out["image"] = torch.from_numpy(np.ascontiguousarray(img[:, :, ::-1].transpose(2, 0, 1)))
    out["occlusion"] = torch.tensor(float(occ))
    return out
