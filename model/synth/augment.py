"""Training-time augmentation that keeps the labels consistent.

All geometric changes are homographies ``H`` on the input image, with ``vp' = H vp`` and
``horizon' = H^-T horizon`` (``model.geometry``); a left-right mirror also swaps the
``left`` and ``right`` labels. Masking returns the occluded share of the image.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import cv2
import numpy as np

from model.synth.labels import LANE_OFF, FrameLabels


@dataclass(frozen=True, slots=True)
class AugmentConfig:
    """Probabilities and magnitudes. ``max_rot_deg`` in-plane rotation, ``max_scale``
    relative zoom, ``max_shift`` share of the image size, ``max_persp`` perspective
    strength (corner displacement as a share of the size)."""

    jitter: float = 0.3
    homography_prob: float = 0.6
    max_rot_deg: float = 10.0
    max_scale: float = 0.15
    max_shift: float = 0.08
    max_persp: float = 0.06
    mirror_prob: float = 0.5
    occlusion_prob: float = 0.15
    occlusion_ratio_range: tuple[float, float] = (0.1, 0.6)
    rect_prob: float = 0.25
    rect_max: int = 3
    rect_max_frac: float = 0.3


def color_jitter(img: np.ndarray, rng: np.random.Generator, strength: float = 0.3) -> np.ndarray:
    """Brightness, contrast, saturation and hue jitter of an HxWx3 uint8 BGR image."""
    if strength <= 0:
        return img
    hsv = cv2.cvtColor(img, cv2.COLOR_BGR2HSV).astype(np.float32)
    hsv[..., 0] = (hsv[..., 0] + rng.uniform(-8, 8) * strength) % 180
    hsv[..., 1] *= np.float32(1 + rng.uniform(-1, 1) * strength)
    out = cv2.cvtColor(np.clip(hsv, 0, 255).astype(np.uint8), cv2.COLOR_HSV2BGR).astype(np.float32)
    b = np.float32(1 + rng.uniform(-1, 1) * strength)
    c = np.float32(1 + rng.uniform(-1, 1) * strength)
    mean = out.mean()
    out = (out - mean) * c + mean * b
    return np.clip(out, 0, 255).astype(np.uint8)


def random_homography(
    rng: np.random.Generator, width: int, height: int, cfg: AugmentConfig
) -> np.ndarray:
    """Rotation about the centre, zoom, shift and a mild perspective tilt (3x3)."""
    cx, cy = (width - 1) / 2, (height - 1) / 2
    a = math.radians(rng.uniform(-cfg.max_rot_deg, cfg.max_rot_deg))
    s = 1 + rng.uniform(-cfg.max_scale, cfg.max_scale)
    tx, ty = rng.uniform(-cfg.max_shift, cfg.max_shift, 2) * (width, height)
    T0 = np.array([[1, 0, -cx], [0, 1, -cy], [0, 0, 1.0]])
    RS = np.array(
        [[s * math.cos(a), -s * math.sin(a), 0], [s * math.sin(a), s * math.cos(a), 0], [0, 0, 1.0]]
    )
    px, py = rng.uniform(-cfg.max_persp, cfg.max_persp, 2)
    P = np.array([[1, 0, 0], [0, 1, 0], [2 * px / width, 2 * py / height, 1.0]])
    T1 = np.array([[1, 0, cx + tx], [0, 1, cy + ty], [0, 0, 1.0]])
    return T1 @ P @ RS @ T0


def mirror_homography(width: int) -> np.ndarray:
    """Left-right mirror of a ``width``-pixel image (pixel centres at integers)."""
    return np.array([[-1.0, 0.0, width - 1.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]])


def warp(img: np.ndarray, H: np.ndarray, width: int, height: int) -> np.ndarray:
    """``cv2.warpPerspective`` with ``H`` mapping source to destination pixels."""
    return cv2.warpPerspective(
        img, H, (width, height), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT
    )


def occlusion_mask(size_wh: tuple[int, int], vp_px, ratio: float) -> np.ndarray:
    """The paper's occlusion mask (Fig. 8): True where occluded, (H, W) bool.

    The mask grows from the image edges towards the vanishing point: the visible part
    is the image rectangle shrunk about ``vp`` (clamped into the image) by ``1 - ratio``,
    so ``ratio`` 0 hides nothing and 1 hides everything (the occluded share is
    ``1 - (1 - ratio)^2``).
    """
    w, h = size_wh
    r = float(np.clip(ratio, 0.0, 1.0))
    vx = float(np.clip(vp_px[0], 0, w - 1)) if np.isfinite(vp_px[0]) else (w - 1) / 2
    vy = float(np.clip(vp_px[1], 0, h - 1)) if np.isfinite(vp_px[1]) else (h - 1) / 2
    k = 1.0 - r
    x0, x1 = vx + (-0.5 - vx) * k, vx + (w - 0.5 - vx) * k
    y0, y1 = vy + (-0.5 - vy) * k, vy + (h - 0.5 - vy) * k
    xs = np.arange(w)[None, :]
    ys = np.arange(h)[:, None]
    visible = (xs >= x0) & (xs < x1) & (ys >= y0) & (ys < y1)
    return ~visible


def random_rectangles(
    rng: np.random.Generator, size_wh: tuple[int, int], n_max: int = 3, max_frac: float = 0.3
) -> np.ndarray:
    """Up to ``n_max`` random rectangles, each up to ``max_frac`` of a side; (H, W) bool."""
    w, h = size_wh
    m = np.zeros((h, w), bool)
    for _ in range(int(rng.integers(1, n_max + 1))):
        rw, rh = int(rng.uniform(0.05, max_frac) * w), int(rng.uniform(0.05, max_frac) * h)
        x, y = int(rng.integers(0, max(1, w - rw))), int(rng.integers(0, max(1, h - rh)))
        m[y : y + rh, x : x + rw] = True
    return m


def apply_mask(img: np.ndarray, mask: np.ndarray, fill=(0, 0, 0)) -> tuple[np.ndarray, float]:
    """Paint ``mask`` with ``fill``; returns the image and the occluded share."""
    out = img.copy()
    out[mask] = fill
    return out, float(mask.mean())


def augment_frame(
    img: np.ndarray, labels: FrameLabels, rng: np.random.Generator, cfg: AugmentConfig | None = None
) -> tuple[np.ndarray, FrameLabels, float]:
    """Colour jitter, random homography, mirror, masking; returns (image, labels, occluded share)."""
    cfg = cfg or AugmentConfig()
    h, w = img.shape[:2]
    img = color_jitter(img, rng, cfg.jitter * rng.random())
    H = np.eye(3)
    if rng.random() < cfg.homography_prob:
        H = random_homography(rng, w, h, cfg)
    if rng.random() < cfg.mirror_prob:
        H = mirror_homography(w) @ H
    if not np.allclose(H, np.eye(3)):
        img = warp(img, H, w, h)
        labels = labels.transformed(H, w, h)
    mask = np.zeros((h, w), bool)
    if rng.random() < cfg.occlusion_prob:
        mask |= occlusion_mask((w, h), labels.vp_px, rng.uniform(*cfg.occlusion_ratio_range))
    if rng.random() < cfg.rect_prob:
        mask |= random_rectangles(rng, (w, h), cfg.rect_max, cfg.rect_max_frac)
    occ = 0.0
    if mask.any():
        fill = (0, 0, 0) if rng.random() < 0.6 else tuple(int(v) for v in rng.integers(0, 256, 3))
        img, occ = apply_mask(img, mask, fill)
        if labels.lane_map is not None:  # what is masked is not visible
            lane_map = labels.lane_map.copy()
            lane_map[mask] = LANE_OFF
            labels = replace(labels, lane_map=lane_map)
    return img, labels, occ
