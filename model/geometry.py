"""Image-plane geometry shared by preprocessing, the renderer and augmentation.

Conventions (``../shared/DESIGN.md``):

* points are pixels ``(x, y)``; homographies map homogeneous column vectors, ``p' = H p``;
* a horizon is a homogeneous line ``(a, b, c)`` with ``a*x + b*y + c = 0``, normalised so
  that ``(a, b)`` is a unit vector pointing from the sky side to the road side; lines map
  as ``l' = H^-T l``;
* the model regresses the vanishing point in normalised input coordinates
  ``(x/W*2-1, y/H*2-1)`` and the horizon's unit normal ``(a, b)``.
"""

from __future__ import annotations

import cv2
import numpy as np

ASPECT_W_OVER_H = 1.5  # the paper's 1:1.5 crop


def crop_box_3x2(width: int, height: int) -> tuple[int, int, int, int]:
    """Centre crop ``(x0, y0, w, h)`` that takes the longer side evenly down to 3:2.

    Frames taller than 3:2 (portrait phones, 4:3 cameras) lose rows top and bottom, as in
    the paper; frames wider than 3:2 (16:9, CULane's 1640x590) lose columns at the sides.
    """
    if width <= 0 or height <= 0:
        raise ValueError(f"image size must be positive, got {width}x{height}")
    if width / height > ASPECT_W_OVER_H:
        w = max(1, int(round(height * ASPECT_W_OVER_H)))
        return (width - w) // 2, 0, w, height
    h = max(1, int(round(width / ASPECT_W_OVER_H)))
    return 0, (height - h) // 2, width, h


def crop_resize_homography(width: int, height: int, out_w: int, out_h: int) -> np.ndarray:
    """3x3 homography from original pixels to model-input pixels (crop, then resize).

    Pixel centres are mapped consistently with ``cv2.resize`` (INTER_AREA / LINEAR):
    ``x' = (x - x0 + 0.5) * s - 0.5``.
    """
    x0, y0, w, h = crop_box_3x2(width, height)
    sx, sy = out_w / w, out_h / h
    return np.array(
        [
            [sx, 0.0, (0.5 - x0) * sx - 0.5],
            [0.0, sy, (0.5 - y0) * sy - 0.5],
            [0.0, 0.0, 1.0],
        ]
    )


def crop_resize(img: np.ndarray, out_w: int, out_h: int) -> tuple[np.ndarray, np.ndarray]:
    """Centre-crop ``img`` (HxWxC) to 3:2 and resize to ``out_w x out_h``.

    Returns the resized image and the homography from original to output pixels.
    """
    height, width = img.shape[:2]
    x0, y0, w, h = crop_box_3x2(width, height)
    crop = img[y0 : y0 + h, x0 : x0 + w]
    interp = cv2.INTER_AREA if w > out_w else cv2.INTER_LINEAR
    out = cv2.resize(crop, (out_w, out_h), interpolation=interp)
    return out, crop_resize_homography(width, height, out_w, out_h)


def transform_point(H: np.ndarray, p: np.ndarray) -> np.ndarray:
    """Apply ``H`` to one point ``(x, y)`` or an array of points ``(N, 2)``."""
    p = np.asarray(p, dtype=np.float64)
    ph = np.concatenate([p.reshape(-1, 2), np.ones((p.reshape(-1, 2).shape[0], 1))], axis=1)
    q = ph @ np.asarray(H, dtype=np.float64).T
    out = q[:, :2] / q[:, 2:3]
    return out.reshape(p.shape)


def normalize_horizon(line: np.ndarray, road_point: np.ndarray | None = None) -> np.ndarray:
    """Scale ``(a, b, c)`` so that ``(a, b)`` is a unit vector.

    With ``road_point`` (a pixel known to lie on the road side, e.g. the image of a
    ground point below the camera), the sign is chosen so that ``a*x + b*y + c > 0``
    there; without it the sign of the input is kept (callers that transform an already
    oriented line keep its orientation as long as ``H`` does not flip the image).
    """
    line = np.asarray(line, dtype=np.float64)
    n = float(np.hypot(line[0], line[1]))
    if n == 0.0 or not np.isfinite(n):
        raise ValueError(f"degenerate horizon line {line.tolist()}")
    line = line / n
    if road_point is not None:
        x, y = road_point
        if line[0] * x + line[1] * y + line[2] < 0:
            line = -line
    return line


def transform_line(H: np.ndarray, line: np.ndarray) -> np.ndarray:
    """Map a homogeneous line by ``H^-T`` and renormalise it.

    The road-side sign is kept: ``l'.(H p) = l.p`` exactly, so a point's side only
    flips where ``H`` sends it through the line at infinity (``w' < 0``). For affine maps
    (crops, resizes, mirrors, rotations) and the mild perspective warps used in
    augmentation over the image area this never happens.
    """
    H = np.asarray(H, dtype=np.float64)
    out = np.linalg.inv(H).T @ np.asarray(line, dtype=np.float64)
    return normalize_horizon(out)


def to_normalized(p_px: np.ndarray, width: int, height: int) -> np.ndarray:
    """Pixels ``(x, y)`` to normalised input coordinates ``(x/W*2-1, y/H*2-1)``."""
    p = np.asarray(p_px, dtype=np.float64)
    return np.stack([p[..., 0] / width * 2 - 1, p[..., 1] / height * 2 - 1], axis=-1)


def from_normalized(p_n: np.ndarray, width: int, height: int) -> np.ndarray:
    """Inverse of :func:`to_normalized`."""
    p = np.asarray(p_n, dtype=np.float64)
    return np.stack([(p[..., 0] + 1) / 2 * width, (p[..., 1] + 1) / 2 * height], axis=-1)


def horizon_from_normal(normal_ab: np.ndarray, vp_px: np.ndarray) -> np.ndarray:
    """Horizon line through the vanishing point with the given unit normal ``(a, b)``.

    The network predicts the normal of the horizon in *input pixel* space and the
    vanishing point; the horizon passes through the vanishing point of any ground
    direction, so ``c = -(a*x_vp + b*y_vp)``.
    """
    a, b = np.asarray(normal_ab, dtype=np.float64) / max(float(np.hypot(*normal_ab)), 1e-12)
    x, y = vp_px
    return np.array([a, b, -(a * x + b * y)])
