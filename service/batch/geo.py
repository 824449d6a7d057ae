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


def headings_deg(east_m: np.ndarray, north_m: np.ndarray, min_step_m: float = 0.5) -> np.ndarray:
    """Travel heading (degrees clockwise from north) at each point of a path (N,).

    Central difference over the nearest neighbours at least ``min_step_m`` apart on each
    side (so GNSS jitter while slow does not spin the heading); NaN where the whole path
    moves less than that. Stationary stretches inherit the last known heading.
    """
    e = np.asarray(east_m, dtype=np.float64)
    n = np.asarray(north_m, dtype=np.float64)
    count = e.size
    out = np.full(count, np.nan)
    for i in range(count):
        j = i + 1
        while j < count and np.hypot(e[j] - e[i], n[j] - n[i]) < min_step_m:
            j += 1
        k = i - 1
        while k >= 0 and np.hypot(e[k] - e[i], n[k] - n[i]) < min_step_m:
            k -= 1
        a = k if k >= 0 else i
        b = j if j < count else i
        de, dn = e[b] - e[a], n[b] - n[a]
        if np.hypot(de, dn) >= min_step_m:
            out[i] = np.degrees(np.arctan2(de, dn)) % 360.0
    # fill gaps (stationary) from the previous, then the next known heading
    known = np.flatnonzero(np.isfinite(out))
    if known.size:
        idx = np.arange(count)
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
