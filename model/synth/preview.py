"""Contact sheets: frames with lane lines, vanishing point and horizon drawn over them."""

from __future__ import annotations

import math

import cv2
import numpy as np


def annotate(img: np.ndarray, labels: dict, lines: list[np.ndarray] | None = None) -> np.ndarray:
    """Copy of ``img`` with carriageway lines (green), horizon (cyan), vp (red) and the
    labels ``left/right`` written in the corner."""
    out = img.copy()
    h, w = out.shape[:2]
    for ln in lines or []:
        if len(ln) >= 2:
            pts = np.round(ln * 16).astype(np.int32)
            cv2.polylines(out, [pts], False, (0, 220, 0), 1, cv2.LINE_AA, shift=4)
    a, b, c = labels["horizon"]
    if abs(b) > 1e-6:
        p0 = (-10.0, -(c + a * -10.0) / b)
        p1 = (w + 10.0, -(c + a * (w + 10.0)) / b)
    else:
        p0 = (-c / a, -10.0)
        p1 = (-c / a, h + 10.0)
    if all(math.isfinite(v) and abs(v) < 1e5 for v in (*p0, *p1)):
        cv2.line(
            out, (int(p0[0]), int(p0[1])), (int(p1[0]), int(p1[1])), (255, 255, 0), 1, cv2.LINE_AA
        )
        # a tick from the horizon towards the road side shows the sign of (a, b)
        vx, vy = labels["vp"]
        if math.isfinite(vx) and math.isfinite(vy):
            cv2.line(
                out, (int(vx), int(vy)), (int(vx + 12 * a), int(vy + 12 * b)), (255, 255, 0), 1
            )
            cv2.circle(out, (int(round(vx)), int(round(vy))), 4, (0, 0, 255), 1, cv2.LINE_AA)
    txt = f"L{labels['left']} R{labels['right']} n{labels['lane_count']}"
    cv2.putText(out, txt, (4, 14), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (0, 0, 0), 3, cv2.LINE_AA)
    cv2.putText(out, txt, (4, 14), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (255, 255, 255), 1, cv2.LINE_AA)
    return out


# BGR colours of lane offsets k = -5..5 (ego lane green) for :func:`overlay_lanes`
_LANE_COLORS = np.array(
    [
        (120, 40, 160),
        (160, 40, 120),
        (200, 60, 60),
        (220, 120, 30),
        (230, 180, 40),
        (60, 200, 60),
        (40, 200, 230),
        (30, 140, 240),
        (40, 80, 230),
        (90, 40, 200),
        (140, 30, 160),
    ],
    np.uint8,
)


def overlay_lanes(img: np.ndarray, lane_map: np.ndarray, alpha: float = 0.45) -> np.ndarray:
    """``img`` with a dense lane map over it: the ego lane green, lanes to its left blue
    to purple, to its right orange to red, markings and boundaries magenta."""
    from model.synth.labels import LANE_EGO, LANE_MARK, LANE_MAX_OFFSET

    out = img.copy()
    k = lane_map.astype(np.int16) - LANE_EGO
    road = np.abs(k) <= LANE_MAX_OFFSET
    col = np.zeros_like(img)
    col[road] = _LANE_COLORS[k[road] + LANE_MAX_OFFSET]
    col[lane_map == LANE_MARK] = (255, 0, 255)
    m = road | (lane_map == LANE_MARK)
    out[m] = (img[m] * (1 - alpha) + col[m] * alpha).astype(np.uint8)
    return out


def contact_sheet(tiles: list[np.ndarray], cols: int = 4, tile_w: int = 288) -> np.ndarray:
    """Grid of images scaled to ``tile_w`` wide (each keeps its aspect, padded grey)."""
    scaled = []
    for t in tiles:
        s = tile_w / t.shape[1]
        scaled.append(
            cv2.resize(
                t, (tile_w, max(1, int(round(t.shape[0] * s)))), interpolation=cv2.INTER_AREA
            )
        )
    th = max(t.shape[0] for t in scaled)
    rows = math.ceil(len(scaled) / cols)
    sheet = np.full((rows * (th + 4) + 4, cols * (tile_w + 4) + 4, 3), 40, np.uint8)
    for k, t in enumerate(scaled):
        r, c = divmod(k, cols)
        y, x = 4 + r * (th + 4), 4 + c * (tile_w + 4)
        sheet[y : y + t.shape[0], x : x + tile_w] = t
    return sheet
