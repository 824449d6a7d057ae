"""How visible a rendered frame's lane paint is: the statistic that keeps looks honest.

A look family can be varied enough to be useless: a frame whose paint cannot be told
from the road in the final 8-bit image (night without headlights, a tunnel, heavy
underexposure, grain louder than the paint) teaches the network to guess. This module
measures that on the dense lane map drawn in the same render pass (``FrameLabels.lane_map``),
so it needs no second projection: the paint contrast is the 90th percentile of the
luma of the marking pixels minus the median luma of the road pixels, in 8-bit levels.

``lanenav synth --dense`` writes each frame's ``paint_contrast`` and ``road_luma`` and prints
the shares; a test bounds the share of frames
with invisible paint in every training family.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from model.synth.labels import LANE_EGO, LANE_MARK, LANE_MAX_OFFSET

INVISIBLE_CONTRAST = 12.0
"""Paint contrast (8-bit luma levels) below which the lines are taken as not visible:
about the step a person can still make out on a phone screen in a 192x128 thumbnail."""

DARK_ROAD_LUMA = 25.0
"""Median road luma below which the frame counts as dark."""


@dataclass(frozen=True)
class Visibility:
    """Per-frame statistics (NaN where the frame shows no road or no paint)."""

    road_luma: float
    paint_contrast: float
    road_noise: float  # robust spread of the road luma (MAD x 1.4826)

    @property
    def paint_visible(self) -> bool:
        return bool(self.paint_contrast >= INVISIBLE_CONTRAST)

    @property
    def dark(self) -> bool:
        return bool(self.road_luma < DARK_ROAD_LUMA)


def luma(img_bgr: np.ndarray) -> np.ndarray:
    """Rec. 601 luma of a BGR uint8 image, float32."""
    f = img_bgr.astype(np.float32)
    return 0.114 * f[..., 0] + 0.587 * f[..., 1] + 0.299 * f[..., 2]


def frame_visibility(img_bgr: np.ndarray, lane_map: np.ndarray) -> Visibility:
    """Visibility of one frame from its image and its dense lane map (same size)."""
    if img_bgr.shape[:2] != lane_map.shape:
        raise ValueError(f"image {img_bgr.shape[:2]} and lane map {lane_map.shape} differ")
    y = luma(img_bgr)
    road = (lane_map >= LANE_EGO - LANE_MAX_OFFSET) & (lane_map <= LANE_EGO + LANE_MAX_OFFSET)
    mark = lane_map == LANE_MARK
    if road.sum() < 20:
        return Visibility(float("nan"), float("nan"), float("nan"))
    r = y[road]
    med = float(np.median(r))
    noise = float(1.4826 * np.median(np.abs(r - med)))
    if mark.sum() < 5:
        return Visibility(med, float("nan"), noise)
    contrast = float(np.percentile(y[mark], 90) - med)
    return Visibility(med, contrast, noise)


def summarise(rows: list[Visibility]) -> dict[str, float]:
    """Shares over frames: ``invisible`` (paint shown but below
    :data:`INVISIBLE_CONTRAST`), ``dark``, and medians of the three statistics (NaN when
    no frame shows road or paint)."""
    paint = [v for v in rows if np.isfinite(v.paint_contrast)]
    road = [v for v in rows if np.isfinite(v.road_luma)]

    def stat(f, vs) -> float:
        return float(f(vs)) if vs else float("nan")

    return {
        "frames": len(rows),
        "invisible": stat(np.mean, [not v.paint_visible for v in paint]),
        "dark": stat(np.mean, [v.dark for v in road]),
        "median_contrast": stat(np.median, [v.paint_contrast for v in paint]),
        "median_road_luma": stat(np.median, [v.road_luma for v in road]),
        "median_road_noise": stat(np.median, [v.road_noise for v in road]),
    }
