"""Station/lateral coordinates along a road's reference line (the generator's road frame).

``s`` is arc length along the reference line (m), ``l`` the lateral offset from it
(m, **> 0 right of the travel direction**: the procedural generator lays lanes left to
right at increasing ``l`` from the carriageway's left edge). Headings are radians (or
degrees where named) clockwise from ``+y``. ``model.synth.generator.make_reference``
draws a procedural reference line; :func:`road_frame_along` follows a real map's
polyline.
"""

from __future__ import annotations

import bisect
import math

import numpy as np

_FEW = 8  # up to this many stations, RoadFrame.point computes in plain floats


class RoadFrame:
    """Station/lateral coordinates along the reference line.

    ``point(s, l)``: world point (K, 3) at arc length ``s`` and lateral offset ``l``
    (> 0: right of the travel direction), on the road surface; ``s`` a scalar, an array
    (K,) or a tuple of a few floats (``l`` then a scalar or a tuple as long).
    """

    def __init__(self, s: np.ndarray, xyz: np.ndarray, heading_rad: np.ndarray):
        self.s, self.xyz, self.heading = s, xyz, heading_rad
        self._table = np.column_stack([xyz, heading_rad])
        self._cos, self._sin = np.cos(heading_rad), np.sin(heading_rad)
        # plain-float copies for the scalar paths (numpy calls cost microseconds each)
        self._s_list = s.tolist()
        self._xyz_list = xyz.tolist()
        self._h_list = heading_rad.tolist()
        self._table_list = self._table.tolist()

    def point(self, s, lat) -> np.ndarray:
        if isinstance(s, tuple) and len(s) <= _FEW:  # a few stations as plain floats
            return self._point_few(s, lat)
        if s is not self.s:
            s = np.atleast_1d(np.asarray(s, dtype=np.float64))
            if len(s) <= _FEW:
                return self._point_few(s.tolist(), lat)
        if s is self.s or (len(s) == len(self.s) and np.array_equal(s, self.s)):
            # at its own stations the interpolation weights are exactly 0 and 1, so the
            # table itself is the interpolated value (lines and strips along the road)
            out = self.xyz.copy()
            out[:, 0] += self._cos * lat
            out[:, 1] -= self._sin * lat
            return out
        return self._point_arrays(s, lat)

    def _point_arrays(self, s: np.ndarray, lat) -> np.ndarray:
        """:meth:`point` for any stations ``s`` (K,), in array operations."""
        lat = np.asarray(lat, dtype=np.float64)
        # one index search for all four interpolated quantities (clamped at the ends)
        # (np.minimum/np.maximum: np.clip's Python dispatch costs more than the work here)
        i = np.minimum(np.maximum(self.s.searchsorted(s) - 1, 0), len(self.s) - 2)
        t = np.minimum(np.maximum((s - self.s[i]) / (self.s[i + 1] - self.s[i]), 0.0), 1.0)
        t = t[:, None]
        q = self._table[i] * (1 - t) + self._table[i + 1] * t  # (K, 4): x, y, z, heading
        out = q[:, :3].copy()
        out[:, 0] += np.cos(q[:, 3]) * lat
        out[:, 1] -= np.sin(q[:, 3]) * lat
        return out

    def _point_few(self, ss, lat) -> np.ndarray:
        """:meth:`point` for a few stations in plain floats: the same operations in the
        same order as the array path (IEEE-identical results, a tenth of the time)."""
        if isinstance(lat, tuple):
            lats = lat
        elif isinstance(lat, np.ndarray) and lat.ndim:
            lats = np.broadcast_to(lat, (len(ss),)).tolist()
        else:
            lats = [float(lat)] * len(ss)
        sl, tab, last = self._s_list, self._table_list, len(self._s_list) - 2
        rows = []
        for s, la in zip(ss, lats, strict=True):
            i = min(max(bisect.bisect_left(sl, s) - 1, 0), last)
            t = min(max((s - sl[i]) / (sl[i + 1] - sl[i]), 0.0), 1.0)
            a, b, u = tab[i], tab[i + 1], 1 - t
            h = a[3] * u + b[3] * t
            rows.append(
                (
                    a[0] * u + b[0] * t + math.cos(h) * la,
                    a[1] * u + b[1] * t - math.sin(h) * la,
                    a[2] * u + b[2] * t,
                )
            )
        return np.array(rows)

    def point1(self, s: float, lat: float) -> np.ndarray:
        """:meth:`point` for one scalar station (fast path), (3,)."""
        sl = self._s_list
        i = min(len(sl) - 2, max(0, bisect.bisect_left(sl, s) - 1))
        t = min(1.0, max(0.0, (s - sl[i]) / (sl[i + 1] - sl[i])))
        p0, p1 = self._xyz_list[i], self._xyz_list[i + 1]
        h0, h1 = self._h_list[i], self._h_list[i + 1]
        h = h0 + t * (h1 - h0)
        return np.array(
            [
                p0[0] + t * (p1[0] - p0[0]) + math.cos(h) * lat,
                p0[1] + t * (p1[1] - p0[1]) - math.sin(h) * lat,
                p0[2] + t * (p1[2] - p0[2]),
            ]
        )

    def heading_deg(self, s: float) -> float:
        """Heading (degrees clockwise from ``+y``) at station ``s``, as ``np.interp``."""
        xs, fs = self._s_list, self._h_list
        s = float(s)
        if s <= xs[0]:
            return math.degrees(fs[0])
        if s >= xs[-1]:
            return math.degrees(fs[-1])
        j = bisect.bisect_right(xs, s) - 1
        if xs[j] == s:
            return math.degrees(fs[j])
        slope = (fs[j + 1] - fs[j]) / (xs[j + 1] - xs[j])
        return math.degrees(slope * (s - xs[j]) + fs[j])


def road_frame_along(points_m: np.ndarray, origin_m: np.ndarray) -> RoadFrame:
    """A :class:`RoadFrame` along a polyline (N, 2|3), station 0 at the foot of
    ``origin_m`` (2,) on it; headings clockwise from ``+y`` (north in a map frame)."""
    p = np.asarray(points_m, dtype=np.float64)
    if p.shape[1] == 2:
        p = np.column_stack([p, np.zeros(len(p))])
    d = np.diff(p[:, :2], axis=0)
    seg = np.linalg.norm(d, axis=1)
    ok = np.concatenate([[True], seg > 1e-6])
    p = p[ok]
    d = np.diff(p[:, :2], axis=0)
    seg = np.linalg.norm(d, axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    head = np.arctan2(d[:, 0], d[:, 1])
    head = np.unwrap(np.concatenate([head, head[-1:]]))
    # station of the origin's foot point
    a, b = p[:-1, :2], p[1:, :2]
    ab = b - a
    t = np.clip(
        np.einsum("ij,ij->i", origin_m[:2] - a, ab) / np.maximum((ab * ab).sum(1), 1e-12), 0, 1
    )
    dist = np.linalg.norm(a + ab * t[:, None] - origin_m[:2], axis=1)
    k = int(np.argmin(dist))
    s0 = s[k] + t[k] * seg[k]
    return RoadFrame(s - s0, p, head)
