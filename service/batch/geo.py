"""Local metric coordinates for tracks without a map: ``mapmatch``'s local frame.

Scoring and heading derivation need metres but must not depend on a map. They measure in
the same frame the maps do (:class:`mapmatch.frame.LocalFrame`, transverse Mercator with
scale 1 at a reference point; within 10 km of it lengths are true to about 1e-6), so the
batch path has one metric frame. Never degrees, never Web Mercator.
"""

from __future__ import annotations

import numpy as np

from mapmatch.frame import LocalFrame


def enu_m(
    lat_deg: np.ndarray, lon_deg: np.ndarray, lat0_deg: float, lon0_deg: float
) -> tuple[np.ndarray, np.ndarray]:
    """East and north (metres) of WGS84 points in the local frame at ``(lat0, lon0)``."""
    x, y = LocalFrame.tmerc(float(lat0_deg), float(lon0_deg)).to_local(
        np.asarray(lat_deg, dtype=np.float64), np.asarray(lon_deg, dtype=np.float64)
    )
    return np.asarray(x, dtype=np.float64), np.asarray(y, dtype=np.float64)


#: Points examined beyond the arc-length bound when looking for a neighbour far enough
#: away (see :func:`headings_deg`): bounds the work on a jittering standing car.
HEADING_LOOKAHEAD_POINTS = 32


def _neighbour(
    e: np.ndarray, n: np.ndarray, s: np.ndarray, min_step_m: float, step: int, window: int
) -> np.ndarray:
    """Index of the nearest point at least ``min_step_m`` (straight line) from each point,
    after it (``step=1``) or before it (``step=-1``); -1 where there is none in reach.

    The path length ``s`` bounds the straight-line distance from above, so no point nearer
    along the path than ``min_step_m`` can qualify: the search starts at the first point
    that far along the path and looks at ``window`` points from there. The answer is
    exact unless a stretch keeps more than ``window`` points inside the radius beyond
    that bound (GNSS jitter while standing), where it is "none".
    """
    count = e.size
    idx = np.arange(count)
    if step > 0:
        start = np.searchsorted(s, s + min_step_m, side="left")
    else:
        start = np.searchsorted(s, s - min_step_m, side="right") - 1
    out = np.full(count, -1)
    todo = idx[(start >= 0) & (start < count)]
    for offset in range(window):
        if todo.size == 0:
            break
        cand = start[todo] + step * offset
        inside = (cand >= 0) & (cand < count)
        todo, cand = todo[inside], cand[inside]
        far = np.hypot(e[cand] - e[todo], n[cand] - n[todo]) >= min_step_m
        out[todo[far]] = cand[far]
        todo = todo[~far]
    return out


def headings_deg(
    east_m: np.ndarray,
    north_m: np.ndarray,
    min_step_m: float = 0.5,
    window: int = HEADING_LOOKAHEAD_POINTS,
) -> np.ndarray:
    """Travel heading (degrees clockwise from north) at each point of a path (N,).

    Central difference over the nearest neighbours at least ``min_step_m`` apart
    (straight line) on each side, so GNSS jitter while slow does not spin the heading; NaN
    where the whole path moves less than that. Stationary stretches inherit the last
    known heading. Vectorised, O(N log N + N * window) whatever the track (a standing
    car of 200 000 rows included); see :func:`_neighbour` for ``window``.
    """
    e = np.asarray(east_m, dtype=np.float64)
    n = np.asarray(north_m, dtype=np.float64)
    count = e.size
    if count == 0:
        return np.full(0, np.nan)
    s = np.r_[0.0, np.cumsum(np.hypot(np.diff(e), np.diff(n)))]
    idx = np.arange(count)
    after = _neighbour(e, n, s, min_step_m, 1, window)
    before = _neighbour(e, n, s, min_step_m, -1, window)
    b = np.where(after >= 0, after, idx)
    a = np.where(before >= 0, before, idx)
    de, dn = e[b] - e[a], n[b] - n[a]
    out = np.where(np.hypot(de, dn) >= min_step_m, np.degrees(np.arctan2(de, dn)) % 360.0, np.nan)
    # fill gaps (stationary) from the previous, then the next known heading
    known = np.flatnonzero(np.isfinite(out))
    if known.size:
        prev = np.maximum.accumulate(np.where(np.isfinite(out), idx, -1))
        fill = np.where(prev >= 0, out[np.maximum(prev, 0)], out[known[0]])
        out = np.where(np.isfinite(out), out, fill)
    return out


def lateral_errors_m(
    east_m: np.ndarray,
    north_m: np.ndarray,
    ref_east_m: np.ndarray,
    ref_north_m: np.ndarray,
    ref_heading_deg: np.ndarray,
) -> np.ndarray:
    """Signed lateral error (N,) of points against reference points with headings.

    ``> 0``: the point lies to the left of the reference's travel direction.
    """
    h = np.radians(np.asarray(ref_heading_deg, dtype=np.float64))
    de = np.asarray(east_m) - np.asarray(ref_east_m)
    dn = np.asarray(north_m) - np.asarray(ref_north_m)
    # left unit normal of heading h (clockwise from north): (-cos h, sin h) in (east, north)
    return -np.cos(h) * de + np.sin(h) * dn
