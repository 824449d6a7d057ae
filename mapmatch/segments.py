"""Flat arrays of every centerline segment of a map, and vectorised point projection on them.

Matching many fixes spends its time finding, for each (fix, candidate lane), the distance to
the lane's centerline and the arc length of the foot point. ``shapely.distance`` and
``shapely.line_locate_point`` do that one pair at a time in GEOS and walk every segment of
the lane twice. Here the segments of all lanes are stored once as arrays (start point,
direction, length, arc length at the start, lane); :mod:`mapmatch.segment_grid` finds, for
all fixes at once, the short runs of segments ("chunks") that can hold each lane's nearest
point, and the projections on their segments are computed at once in numpy. The nearest
segment of each (fix, lane) pair then gives the lane's distance and station — the same
answer as GEOS: the closest point, the first segment winning exact ties.

Units: local metres of the map frame (x east, y north); stations are metres of arc length
from the start of the lane's centerline.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mapmatch.segment_grid import CHUNK_SEGMENTS, SegmentGrid, group_starts, run_lengths

__all__ = ["Projections", "SegmentIndex", "group_starts", "run_lengths"]

#: Where the padding of a short chunk lies: never the nearest of anything.
_FAR_M = 1e100
#: Up to this many (fix, segment) slots every np.hypot is cheaper than choosing which.
_SMALL_SLOTS = 512


@dataclass(frozen=True, slots=True, eq=False)
class Projections:
    """The foot point of fix ``fix[k]`` on lane ``lane[k]``'s centerline, one row per pair.

    ``dist_m`` is the distance from the fix to the centerline, ``station_m`` the arc length
    of the foot point, ``seg`` the segment it lies on (row of ``SegmentIndex`` arrays; on a
    vertex, the segment that starts there) and ``foot_m`` ``(K, 2)`` the foot point itself.
    """

    fix: np.ndarray
    lane: np.ndarray
    dist_m: np.ndarray
    station_m: np.ndarray
    seg: np.ndarray
    foot_m: np.ndarray


def _first_least(value: np.ndarray, start: np.ndarray) -> np.ndarray:
    """Per run of ``value`` (runs start at ``start``), the index of its first least value.

    The runs here are a few candidates long (most of them one), where a scan position by
    position over the longer runs costs a fraction of ``np.minimum.reduceat``'s call per
    run.
    """
    length = run_lengths(start, len(value))
    pick = start.copy()
    longer = np.flatnonzero(length > 1)
    at = 1
    while len(longer):
        alt = start.take(longer) + at
        better = value.take(alt) < value.take(pick.take(longer))  # strict: the first wins
        pick[longer[better]] = alt[better]
        at += 1
        longer = longer[length.take(longer) > at]
    return pick


class SegmentIndex:
    """All segments of ``lines`` (one ``(N_i, 2)`` polyline per lane, in lane order)."""

    def __init__(self, lines: list[np.ndarray]) -> None:
        counts = np.array([len(p) - 1 for p in lines], dtype=np.int64)
        self.lane_count = len(lines)
        self.lane_seg_first = np.r_[0, np.cumsum(counts)[:-1]].astype(np.int64)
        self.lane_seg_count = counts
        a = np.vstack([p[:-1] for p in lines])
        b = np.vstack([p[1:] for p in lines])
        d = b - a
        length = np.hypot(d[:, 0], d[:, 1])
        self.a = a  # (S, 2) segment start
        self.d = d  # (S, 2) segment vector
        self.len2 = length * length
        # Zero-length segments project onto their start point (GEOS does the same).
        self.inv_len2 = np.where(self.len2 > 0, 1.0 / np.where(self.len2 > 0, self.len2, 1.0), 0.0)
        self.length = length
        self.tan = d / np.where(length > 0, length, 1.0)[:, None]  # (S, 2) unit tangent
        self.lane = np.repeat(np.arange(len(lines), dtype=np.int64), counts)
        s0 = np.zeros(len(a))
        for first, n, p in zip(self.lane_seg_first, counts, lines, strict=True):
            seg = np.hypot(*np.diff(p, axis=0).T)
            s0[first : first + n] = np.r_[0.0, np.cumsum(seg)[:-1]]
        self.s0 = s0  # (S,) arc length at the segment start within its lane
        self.grid = SegmentGrid(a, b, self.lane_seg_first, counts)
        # The segments again, chunk by chunk: (C, CHUNK_SEGMENTS) rows, a short chunk padded
        # with segments far away, so that the projection gathers whole rows.
        g = self.grid
        slot = g.chunk_seg_first[:, None] + np.arange(CHUNK_SEGMENTS)
        real = np.arange(CHUNK_SEGMENTS) < g.chunk_seg_count[:, None]
        slot = np.where(real, slot, 0)
        self._c_ax = np.where(real, a[slot, 0], _FAR_M)
        self._c_ay = np.where(real, a[slot, 1], _FAR_M)
        self._c_dx = np.where(real, d[slot, 0], 0.0)
        self._c_dy = np.where(real, d[slot, 1], 0.0)
        self._c_inv_len2 = np.where(real, self.inv_len2[slot], 0.0)

    def _nearest(self, row: np.ndarray, chunk: np.ndarray, x, y) -> Projections:
        """Per key (fix ``row[k]``, lane of ``chunk[k]``; rows sorted by key, then chunk),
        the nearest segment of the chunks given: the first one on exact ties."""
        k = CHUNK_SEGMENTS
        if len(row) == 0:
            e = np.zeros(0)
            i = np.zeros(0, np.int64)
            return Projections(i, i, e, e, i, np.zeros((0, 2)))
        # t = ((xf - ax) dx + (yf - ay) dy) / len^2 clipped to [0, 1], f = a + t d,
        # dist = |p - f|: (P, K) rows, in place on the gathered copies.
        ax, ay = self._c_ax.take(chunk, axis=0), self._c_ay.take(chunk, axis=0)
        dx, dy = self._c_dx.take(chunk, axis=0), self._c_dy.take(chunk, axis=0)
        xf = np.repeat(x.take(row), k).reshape(-1, k)
        yf = np.repeat(y.take(row), k).reshape(-1, k)
        t = np.subtract(xf, ax)
        t *= dx
        tmp = np.subtract(yf, ay)
        tmp *= dy
        t += tmp
        t *= self._c_inv_len2.take(chunk, axis=0)
        np.minimum(np.maximum(t, 0.0, out=t), 1.0, out=t)
        dx *= t
        ax += dx  # the foot point's x
        dy *= t
        ay += dy
        ex = np.subtract(xf, ax, out=xf).ravel()
        ey = np.subtract(yf, ay, out=yf).ravel()
        key = row * self.lane_count + self.grid.chunk_lane.take(chunk)
        start = group_starts(key)
        counts = run_lengths(start, len(key))
        # The nearest by squared distance first (np.hypot costs four times as much); only
        # segments within rounding of it can have the least np.hypot distance, which is
        # the answer (and the tie rule) as before.
        if len(ex) <= _SMALL_SLOTS:  # a few fixes: every distance, fewer numpy calls
            dist = np.hypot(ex, ey)
            dmin = np.minimum.reduceat(dist, start * k)
            best = (dist == np.repeat(dmin, counts * k)).nonzero()[0]
            best = best[group_starts(key.take(best // k))]
            return self._projections(row, chunk, best, dist.take(best), t, ax, ay)
        sq = ex * ex
        tmp = tmp.ravel()
        np.multiply(ey, ey, out=tmp)
        sq += tmp
        sq2 = sq.reshape(-1, k)
        row_min = sq2[:, 0].copy()
        for j in range(1, k):
            np.minimum(row_min, sq2[:, j], out=row_min)
        sq_min = row_min.take(_first_least(row_min, start))
        sq_min *= 1.0 + 1e-12
        sq_min += 1e-300
        cand = (sq <= np.repeat(sq_min, counts * k)).nonzero()[0]
        dist = np.hypot(ex.take(cand), ey.take(cand))
        if len(cand) == len(start):  # one candidate per key
            best = cand
        else:  # the least distance of each key, the first one on exact ties
            pick = _first_least(dist, group_starts(key.take(cand // k)))
            best, dist = cand.take(pick), dist.take(pick)
        return self._projections(row, chunk, best, dist, t, ax, ay)

    def _projections(self, row, chunk, best, dist, t, ax, ay) -> Projections:
        """The rows of the chosen slots ``best`` of the (P, K) arrays."""
        k = CHUNK_SEGMENTS
        pair = best // k
        seg = self.grid.chunk_seg_first.take(chunk.take(pair)) + best % k
        t = t.ravel().take(best)
        # A foot point on a vertex belongs to the segment leaving it (the lane's direction
        # from there on), except at the lane's end.
        # (Within a nanometre: the tie with the next segment's start is decided by rounding.)
        nxt = ((1.0 - t) * self.length[seg] < 1e-9) & (seg + 1 < len(self.lane))
        nxt[nxt] = self.lane[seg[nxt] + 1] == self.lane[seg[nxt]]
        station = self.s0[seg] + t * self.length[seg]
        seg = np.where(nxt, seg + 1, seg)
        return Projections(
            fix=row.take(pair),
            lane=self.lane.take(seg),
            dist_m=dist,
            station_m=station,
            seg=seg,
            foot_m=np.column_stack([ax.ravel().take(best), ay.ravel().take(best)]),
        )

    def near(self, x: np.ndarray, y: np.ndarray, radius_m: np.ndarray) -> Projections:
        """Every lane whose centerline passes within ``radius_m[i]`` of fix ``(x[i], y[i])``.

        Rows are sorted by fix, then lane index; ``dist_m <= radius_m`` (as shapely's
        ``dwithin``). Radii must be finite.
        """
        x, y = np.asarray(x, float), np.asarray(y, float)
        radius_m = np.asarray(radius_m, float)
        row, chunk = self.grid.chunks_near(x, y, radius_m)
        p = self._nearest(row, chunk, x, y)
        # The chunks kept may hold lanes beyond the radius (their nearest is exact too).
        ok = p.dist_m <= radius_m[p.fix]
        if ok.all():
            return p
        return Projections(
            fix=p.fix[ok],
            lane=p.lane[ok],
            dist_m=p.dist_m[ok],
            station_m=p.station_m[ok],
            seg=p.seg[ok],
            foot_m=p.foot_m[ok],
        )

    def onto(self, x: np.ndarray, y: np.ndarray, lane: np.ndarray) -> Projections:
        """Project point ``(x[k], y[k])`` onto lane ``lane[k]``, row k: the nearest point of
        all its segments (``SegmentGrid.chunks_onto`` says which can hold it)."""
        x, y = np.asarray(x, float), np.asarray(y, float)
        row, chunk = self.grid.chunks_onto(x, y, np.asarray(lane, np.int64))
        return self._nearest(row, chunk, x, y)
