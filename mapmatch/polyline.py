"""Plain-array polyline geometry, the one home in ``mapmatch`` for each of these ideas.

Polylines are ``(N, 2)`` (or ``(N, k)``, x and y first) arrays in a local metric frame,
metres, running in their direction of travel. Lateral quantities follow
``../shared/DESIGN.md``: **+ is left of the direction of travel**. Headings are degrees
clockwise from north (``+y``).

``model.synth.scene`` has its own :func:`arc_length`, :func:`offset_polyline` and
cross-section crossing (``model`` never imports ``mapmatch``) with the same sign
convention; ``tests/test_polyline_agreement.py`` checks that the two agree.
"""

from __future__ import annotations

import math
from collections.abc import Iterable

import numpy as np


def arc_length(points_m: np.ndarray) -> np.ndarray:
    """Cumulative arc length (N,) in the x-y plane, metres, starting at 0."""
    p = np.asarray(points_m, dtype=np.float64)[:, :2]
    return np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(p, axis=0), axis=1))])


def clip_polyline(poly: np.ndarray, s0: float, s1: float) -> np.ndarray:
    """Part of a polyline between arc lengths ``s0`` and ``s1``, cut exactly there (within
    the polyline; at least 2 points; arc length in x-y, every column interpolated). Map
    boundaries can be a few vertices hundreds of metres apart, so keeping whole segments
    would not clip at all."""
    p = np.asarray(poly, dtype=np.float64)
    s = arc_length(p)
    a, b = max(float(s0), 0.0), min(float(s1), float(s[-1]))
    if b - a < 1e-6:  # the range misses the polyline: its nearest segment
        k = int(np.clip(np.searchsorted(s, a), 1, len(p) - 1))
        return p[k - 1 : k + 1]
    inner = (s > a) & (s < b)
    ends = [np.array([np.interp(v, s, p[:, j]) for j in range(p.shape[1])]) for v in (a, b)]
    return np.vstack([ends[0], p[inner], ends[1]])


def offset_polyline(points_m: np.ndarray, offset_m: float) -> np.ndarray:
    """``points_m`` (N, 2) moved ``offset_m`` metres sideways, > 0 to the left of travel.

    Mitred joins: each segment lies exactly ``offset_m`` from its original (the vertex
    shift is ``offset_m / cos(half the turn)``, capped at about 2.9x for hairpins)."""
    p = np.asarray(points_m, dtype=np.float64)
    d = np.diff(p, axis=0)
    d /= np.maximum(np.linalg.norm(d, axis=1, keepdims=True), 1e-12)
    n_seg = np.column_stack([-d[:, 1], d[:, 0]])  # left normals of the segments
    n = np.vstack([n_seg[:1], n_seg[:-1] + n_seg[1:], n_seg[-1:]])
    n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)
    cos_half = np.ones(len(p))
    cos_half[1:-1] = np.einsum("ij,ij->i", n[1:-1], n_seg[:-1])
    return p + n * (offset_m / np.clip(cos_half, 0.35, 1.0))[:, None]


def lateral_offsets_m(
    polylines: Iterable[np.ndarray], point_m: np.ndarray, heading_deg: float
) -> np.ndarray:
    """Where each polyline crosses the cross-section through ``point_m`` (2,) square to
    ``heading_deg``: the signed distance (m, > 0 left of travel) of the crossing nearest
    the point, in either direction of the polyline; NaN for a polyline that does not cross
    it. Left-to-right boundaries give decreasing offsets."""
    h = math.radians(heading_deg)
    fwd = np.array([math.sin(h), math.cos(h)])
    left = np.array([-math.cos(h), math.sin(h)])
    q = np.asarray(point_m, dtype=np.float64)[:2]
    out = []
    for b in polylines:
        rel = np.asarray(b, dtype=np.float64)[:, :2] - q
        along, lat = rel @ fwd, rel @ left
        i = np.flatnonzero((along[:-1] <= 0) != (along[1:] <= 0))
        if len(i) == 0:
            out.append(math.nan)
            continue
        t = along[i] / (along[i] - along[i + 1])
        cross = lat[i] + t * (lat[i + 1] - lat[i])
        out.append(float(cross[np.argmin(np.abs(cross))]))
    return np.array(out)
