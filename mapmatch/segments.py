"""Flat arrays of every centerline segment of a map, and vectorised point projection on them.

Matching many fixes spends its time finding, for each (fix, candidate lane), the distance to
the lane's centerline and the arc length of the foot point. ``shapely.distance`` and
``shapely.line_locate_point`` do that one pair at a time in GEOS and walk every segment of
the lane twice. Here the segments of all lanes are stored once as arrays (start point,
direction, length, arc length at the start, lane), an ``STRtree`` over the segments finds
the ones whose bounding box meets each fix's search box (envelope tests only, one call for
all fixes), and the projections of all (fix, segment) pairs are computed at once in numpy.
The nearest segment of each (fix, lane) pair then gives the lane's distance and station —
the same answer as GEOS: the closest point, the first segment winning exact ties.

Units: local metres of the map frame (x east, y north); stations are metres of arc length
from the start of the lane's centerline.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import shapely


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


def group_starts(key: np.ndarray) -> np.ndarray:
    """Indices where a run of equal values in ``key`` starts."""
    change = np.empty(len(key), bool)
    change[:1] = True
    np.not_equal(key[1:], key[:-1], out=change[1:])
    return change.nonzero()[0]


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
        # Contiguous coordinate columns: the per-pair gathers below are the hot loop.
        self.ax, self.ay = a[:, 0].copy(), a[:, 1].copy()
        self.dx, self.dy = d[:, 0].copy(), d[:, 1].copy()
        self.tan = d / np.where(length > 0, length, 1.0)[:, None]  # (S, 2) unit tangent
        self.lane = np.repeat(np.arange(len(lines), dtype=np.int64), counts)
        s0 = np.zeros(len(a))
        for first, n, p in zip(self.lane_seg_first, counts, lines, strict=True):
            seg = np.hypot(*np.diff(p, axis=0).T)
            s0[first : first + n] = np.r_[0.0, np.cumsum(seg)[:-1]]
        self.s0 = s0  # (S,) arc length at the segment start within its lane
        self.tree = shapely.STRtree(shapely.linestrings(np.stack([a, b], axis=1)))
        self._build_chunks(a, b, counts)

    def _build_chunks(self, a: np.ndarray, b: np.ndarray, counts: np.ndarray) -> None:
        """Runs of ``CHUNK_SEGMENTS`` consecutive segments of a lane with their bounding
        boxes, for :meth:`onto` to skip the parts of a long lane far from the point."""
        n_chunks = -(-counts // CHUNK_SEGMENTS)  # (L,) ceil
        self.lane_chunk_first = np.r_[0, np.cumsum(n_chunks)[:-1]].astype(np.int64)
        self.lane_chunk_count = n_chunks
        chunk_lane = np.repeat(np.arange(len(counts), dtype=np.int64), n_chunks)
        within = np.arange(len(chunk_lane)) - np.repeat(self.lane_chunk_first, n_chunks)
        self.chunk_seg_first = self.lane_seg_first[chunk_lane] + within * CHUNK_SEGMENTS
        self.chunk_seg_count = np.minimum(
            CHUNK_SEGMENTS,
            self.lane_seg_first[chunk_lane] + counts[chunk_lane] - self.chunk_seg_first,
        )
        lo, hi = np.minimum(a, b), np.maximum(a, b)
        self.chunk_lo = np.minimum.reduceat(lo, self.chunk_seg_first, axis=0)  # (C, 2)
        self.chunk_hi = np.maximum.reduceat(hi, self.chunk_seg_first, axis=0)
        self.chunk_start = a[self.chunk_seg_first]  # (C, 2) a point of the lane

    def _project(self, fix: np.ndarray, seg: np.ndarray, x: np.ndarray, y: np.ndarray):
        """Distance, foot parameter t in [0, 1] and foot point of fixes on segments."""
        # The arithmetic of ``t = ((xf - ax) dx + (yf - ay) dy) / len^2``, ``f = a + t d``,
        # ``dist = |p - f|`` in place on the gathered copies: a third of the temporaries.
        ax, ay, dx, dy = self.ax[seg], self.ay[seg], self.dx[seg], self.dy[seg]
        xf, yf = x[fix], y[fix]
        t = np.subtract(xf, ax)
        t *= dx
        tmp = np.subtract(yf, ay)
        tmp *= dy
        t += tmp
        t *= self.inv_len2[seg]
        np.minimum(np.maximum(t, 0.0, out=t), 1.0, out=t)
        dx *= t
        ax += dx  # the foot point's x
        dy *= t
        ay += dy
        xf -= ax
        yf -= ay
        return np.hypot(xf, yf, out=xf), t, ax, ay

    def _reduce(self, key, fix, seg, dist, t, fx, fy, grouped: bool = False) -> Projections:
        """Keep, per key (a fix-lane pair), the nearest segment; the first one on exact ties.

        ``grouped``: rows already come sorted by key, then segment (skips the sort).
        """
        if not grouped:
            # key and segment in one int64 (keys < 2**31 and segments < 2**31 in practice).
            order = np.argsort(key * len(self.lane) + seg)
            key, fix, seg = key[order], fix[order], seg[order]
            dist, t, fx, fy = dist[order], t[order], fx[order], fy[order]
        start = group_starts(key)
        counts = np.empty_like(start)
        np.subtract(start[1:], start[:-1], out=counts[:-1])
        counts[-1:] = len(key) - start[-1:]
        gmin = np.minimum.reduceat(dist, start) if len(key) else dist
        # First row of each group that attains the group's minimum.
        best = (dist == np.repeat(gmin, counts)).nonzero()[0]
        best = best[group_starts(key[best])]
        seg, t = seg[best], t[best]
        # A foot point on a vertex belongs to the segment leaving it (the lane's direction
        # from there on), except at the lane's end.
        # (Within a nanometre: the tie with the next segment's start is decided by rounding.)
        nxt = ((1.0 - t) * self.length[seg] < 1e-9) & (seg + 1 < len(self.lane))
        nxt[nxt] = self.lane[seg[nxt] + 1] == self.lane[seg[nxt]]
        station = self.s0[seg] + t * self.length[seg]
        seg = np.where(nxt, seg + 1, seg)
        return Projections(
            fix=fix[best],
            lane=self.lane[seg],
            dist_m=dist[best],
            station_m=station,
            seg=seg,
            foot_m=np.column_stack([fx[best], fy[best]]),
        )

    def near(self, x: np.ndarray, y: np.ndarray, radius_m: np.ndarray) -> Projections:
        """Every lane whose centerline passes within ``radius_m[i]`` of fix ``(x[i], y[i])``.

        Rows are sorted by fix, then lane index; ``dist_m <= radius_m`` (as shapely's
        ``dwithin``).
        """
        boxes = shapely.box(x - radius_m, y - radius_m, x + radius_m, y + radius_m)
        fix, seg = self.tree.query(boxes)
        # The query answers fix by fix, segments in tree order: sorted by fix, then
        # segment (so by lane, then segment), the pairs are grouped for the reduction, and
        # the segment gathers of the projection run through memory in order.
        order = np.argsort(fix * len(self.lane) + seg)
        fix, seg = fix[order], seg[order]
        dist, t, fx, fy = self._project(fix, seg, x, y)
        p = self._reduce(fix * self.lane_count + self.lane[seg], fix, seg, dist, t, fx, fy, True)
        # A lane is within the radius iff its nearest segment is: the rows further away do
        # not change any kept lane's minimum, so they are dropped after the reduction.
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
        all its segments.

        Only the chunks of the lane whose bounding box lies no farther than the nearest
        chunk start (a point of the lane) are projected on: the nearest point, and every
        segment tied with it, lies in one of them, so the answer is that of all segments.
        """
        k = len(lane)
        counts = self.lane_chunk_count[lane]
        crow = np.repeat(np.arange(k, dtype=np.int64), counts)  # (row, chunk) pairs
        chunk = _ranges(self.lane_chunk_first[lane], counts)
        px, py = x[crow], y[crow]
        lo, hi = self.chunk_lo[chunk], self.chunk_hi[chunk]
        gap_x = np.maximum(np.maximum(lo[:, 0] - px, px - hi[:, 0]), 0.0)
        gap_y = np.maximum(np.maximum(lo[:, 1] - py, py - hi[:, 1]), 0.0)
        lower = np.hypot(gap_x, gap_y)
        start = self.chunk_start[chunk]
        upper = np.minimum.reduceat(np.hypot(start[:, 0] - px, start[:, 1] - py), _starts(counts))
        # (a micrometre of slack: the bound and the projection round differently)
        keep = lower <= np.repeat(upper, counts) + 1e-6
        crow, chunk = crow[keep], chunk[keep]
        n_seg = self.chunk_seg_count[chunk]
        row = np.repeat(crow, n_seg)
        seg = _ranges(self.chunk_seg_first[chunk], n_seg)
        dist, t, fx, fy = self._project(row, seg, x, y)
        return self._reduce(row, row, seg, dist, t, fx, fy, grouped=True)


#: Segments of a chunk (:meth:`SegmentIndex.onto`): long lanes (OpenDRIVE, a vertex every
#: metre) have hundreds, of which a point's nearest lies in one or two chunks.
CHUNK_SEGMENTS = 16


def _starts(counts: np.ndarray) -> np.ndarray:
    return np.cumsum(counts) - counts


def _ranges(first: np.ndarray, counts: np.ndarray) -> np.ndarray:
    """``first[i] + 0..counts[i]-1`` for every ``i``, concatenated."""
    total = int(counts.sum())
    return np.repeat(first - _starts(counts), counts) + np.arange(total)
