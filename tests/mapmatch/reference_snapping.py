"""Batch matching and snapping as they were before issue 22 made them fast: a verbatim
copy of ``mapmatch.segments.SegmentIndex`` (an STRtree over every segment, the projection
of every (fix, segment) pair in the fix's search box) and of ``HDMap._match_arrays`` /
``HDMap._snap_arrays`` at ``d4cc4cc``. Tests compare the fast path with it, answer for
answer; only the class names and the wrapper around a loaded map are new."""

from __future__ import annotations

import itertools
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import shapely

from mapmatch.errors import MapMatchError
from mapmatch.hdmap import (
    HEADING_GATE_DEG,
    KAPPA,
    OUTSIDE_PENALTY,
    HDMap,
    _radius_m,
)
from mapmatch.lanegraph import Lane, heading_deg_of
from mapmatch.nogc import no_cyclic_gc
from mapmatch.types import (
    RADIUS68_PER_SIGMA,
    GnssFix,
    LaneInfo,
    RoadMatch,
    SnappedPosition,
)

BATCH_CHUNK = 2048  # fixes per vectorised pass


class _RefGraph:
    """The map's lane graph with the reference segment index in place of its own."""

    def __init__(self, g) -> None:
        self._g = g
        self.segments = ReferenceSegmentIndex([np.asarray(ln.line.coords) for ln in g.lanes])
        self.seg_heading_deg = heading_deg_of(self.segments.tan[:, 0], self.segments.tan[:, 1])

    def __getattr__(self, name):
        return getattr(self._g, name)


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


class ReferenceSegmentIndex:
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


class ReferenceMatcher:
    """``HDMap``'s batch matching and snapping as they were: the map's lane graph, frame and
    lane tables, its own caches and its own (reference) segment index."""

    def __init__(self, hdmap: HDMap) -> None:
        self._g = _RefGraph(hdmap._g)
        self._frame = hdmap._frame
        self.map_precision = hdmap.map_precision
        self._xs_cache: dict[int, tuple[int, ...]] = {}
        self._info_cache: dict[int, LaneInfo] = {}
        self._index_of = {ln.id: ln.index for ln in hdmap._g.lanes}
        self._lane_ids = [ln.id for ln in hdmap._g.lanes]
        self._road_ids = [ln.road_id for ln in hdmap._g.lanes]

    def match_batch_with_reasons(self, fixes):
        with no_cyclic_gc():
            return self._match_arrays(fixes)

    def snap_batch(self, matches, lanes_from_left):
        if len(matches) != len(lanes_from_left):
            raise ValueError("matches and lanes_from_left differ in length")
        n = len(matches)
        with no_cyclic_gc():
            return [
                s
                for a in range(0, n, BATCH_CHUNK)
                for s in self._snap_arrays(
                    matches[a : a + BATCH_CHUNK], lanes_from_left[a : a + BATCH_CHUNK]
                )
            ]

    @staticmethod
    def _info_keys(lane_idx, width_m, has_left, has_right) -> np.ndarray:
        cm = np.rint(np.asarray(width_m, float) * 100.0).astype(np.int64)
        side = np.asarray(has_left, np.int64) * 2 + np.asarray(has_right, np.int64)
        return ((np.asarray(lane_idx, np.int64) * 4 + side) << 24) | np.minimum(
            np.maximum(cm, 0), (1 << 24) - 1
        )

    def _info_from_key(self, key: int) -> LaneInfo:
        if len(self._info_cache) > 200_000:
            self._info_cache.clear()
        ln = self._g.lanes[key >> 26]
        has_left, has_right = bool(key >> 25 & 1), bool(key >> 24 & 1)
        info = self._info_cache[key] = LaneInfo(
            id=ln.id,
            width_m=(key & 0xFFFFFF) / 100.0,
            can_change_left=ln.raw.change_left and has_left,
            can_change_right=ln.raw.change_right and has_right,
            successors=tuple(ln.successors),
            predecessors=tuple(ln.predecessors),
            left_ids=tuple(ln.left_ids),
            right_ids=tuple(ln.right_ids),
            turn_direction=ln.turn_direction,
        )
        return info

    def _info(self, ln: Lane, width_m: float, has_left: bool, has_right: bool) -> LaneInfo:
        key = int(self._info_keys(ln.index, width_m, has_left, has_right))
        return self._info_cache.get(key) or self._info_from_key(key)

    def _cross_section(self, ln: Lane, x: float, y: float) -> tuple[int, ...]:
        hit = self._xs_cache.get(ln.index)
        if hit is not None:
            return hit
        out = tuple(o.index for o in self._g.cross_section(ln, x, y))
        # Only cross-sections the same all along the lane are kept (split neighbours
        # depend on where along the lane the fix is).
        if self._g.cross_section_is_fixed(ln):
            self._xs_cache[ln.index] = out
        return out

    def _match_arrays(self, fixes: Sequence[GnssFix]):
        n = len(fixes)
        if n == 0:
            return [], []
        if n > BATCH_CHUNK:
            # Chunks keep the (fix, segment) temporaries (~85 rows a fix) in cache; one
            # pass over 20 000 fixes spends more time faulting in fresh pages than computing.
            matches: list[RoadMatch | None] = []
            reasons: list[str | None] = []
            for a in range(0, n, BATCH_CHUNK):
                m, r = self._match_arrays(fixes[a : a + BATCH_CHUNK])
                matches += m
                reasons += r
            return matches, reasons
        lat = np.fromiter((f.lat_deg for f in fixes), float, n)
        lon = np.fromiter((f.lon_deg for f in fixes), float, n)
        acc = np.fromiter((f.accuracy_m for f in fixes), float, n)
        hdg = np.fromiter(
            (np.nan if f.heading_deg is None else f.heading_deg for f in fixes), float, n
        )
        # One pyproj call for all fixes.
        x, y = self._frame.to_local(lat, lon)
        x, y = np.asarray(x, float).reshape(n), np.asarray(y, float).reshape(n)
        g = self._g
        segs = g.segments
        radius = _radius_m(acc)
        # Candidates: (fix, lane) rows sorted by fix then lane, with distance and foot point.
        c = segs.near(x, y, radius)
        qi, lj = c.fix, c.lane
        matches: list[RoadMatch | None] = [None] * n
        reasons: list[str | None] = [None] * n
        lane_h = g.seg_heading_deg[c.seg]
        sigma = np.maximum(acc[qi] / RADIUS68_PER_SIGMA, 0.5)  # accuracy_m: 68 % radius
        ll = -0.5 * (c.dist_m / sigma) ** 2
        h = hdg[qi]
        has_h = ~np.isnan(h)
        dh = np.where(has_h, (lane_h - np.where(has_h, h, 0.0) + 180.0) % 360.0 - 180.0, 0.0)
        ll = ll + np.where(has_h, KAPPA * (np.cos(np.radians(dh)) - 1.0), 0.0)
        # Lengthwise neighbours (predecessor/successor) are as close as the lane itself near
        # its ends; the lane whose area holds the fix is preferred.
        inside_area = shapely.contains_xy(g.polygons[lj], x[qi], y[qi])
        ll = ll - np.where(inside_area, 0.0, OUTSIDE_PENALTY)
        ok = ~has_h | (np.abs(dh) <= HEADING_GATE_DEG)
        qv, lv, llv = qi[ok], lj[ok], ll[ok]
        # Best lane per fix; lexsort is stable, so equal scores go to the lower lane index.
        order = np.lexsort((-llv, qv))
        qv, lv, llv = qv[order], lv[order], llv[order]
        first = group_starts(qv)
        best_q, best_l, best_ll = qv[first], lv[first], llv[first]
        has_cand = np.zeros(n, bool)
        has_cand[qi] = True
        for i in np.flatnonzero(~has_cand):
            reasons[i] = f"no lane within {radius[i]:.0f} m of the fix"
        matched = np.zeros(n, bool)
        matched[best_q] = True
        for i in np.flatnonzero(has_cand & ~matched):
            reasons[i] = (
                f"no lane within {radius[i]:.0f} m runs within {HEADING_GATE_DEG:.0f} deg "
                f"of the fix heading {hdg[i]:.0f} deg"
            )
        nb = len(best_q)
        if nb == 0:
            return matches, reasons
        # Cross-sections of the winners, then the fix projected on every lane in them.
        lanes = g.lanes
        bq, bl = best_q.tolist(), best_l.tolist()
        xl, yl = x.tolist(), y.tolist()
        xs_cache = self._xs_cache
        xs_list = [
            xs_cache.get(l_) or self._cross_section(lanes[l_], xl[q], yl[q])
            for q, l_ in zip(bq, bl, strict=True)
        ]
        sizes = np.fromiter(map(len, xs_list), np.int64, nb)
        total = int(sizes.sum())
        start = np.cumsum(sizes) - sizes
        pair_fix = np.repeat(best_q, sizes)
        pair_lane = np.fromiter(itertools.chain.from_iterable(xs_list), np.int64, total)
        # Most cross-section lanes are candidates already; the others (beyond the search
        # radius) are projected over all their segments.
        nl = segs.lane_count
        ckey = qi * nl + lj  # sorted: candidates come sorted by fix, then lane
        pkey = pair_fix * nl + pair_lane
        pos = np.minimum(np.searchsorted(ckey, pkey), len(ckey) - 1)
        hit = ckey[pos] == pkey
        pos = pos[hit]
        d2 = np.empty(total)
        s2 = np.empty(total)
        seg2 = np.empty(total, np.int64)
        foot = np.empty((total, 2))
        d2[hit], s2[hit], seg2[hit], foot[hit] = (
            c.dist_m[pos],
            c.station_m[pos],
            c.seg[pos],
            c.foot_m[pos],
        )
        miss = ~hit
        if miss.any():
            o = segs.onto(x[pair_fix[miss]], y[pair_fix[miss]], pair_lane[miss])
            d2[miss], s2[miss], seg2[miss], foot[miss] = o.dist_m, o.station_m, o.seg, o.foot_m
        w = g.width_at(pair_lane, s2)
        tan = segs.tan[seg2]
        offset = tan[:, 0] * (y[pair_fix] - foot[:, 1]) - tan[:, 1] * (x[pair_fix] - foot[:, 0])
        inside = d2 - 0.5 * w
        # The lane holding the raw fix: smallest inside per cross-section, the first on ties.
        grp = np.repeat(np.arange(nb), sizes)
        j = np.lexsort((inside, grp))[start]
        pos_in = np.arange(total) - np.repeat(start, sizes)
        info_key = self._info_keys(pair_lane, w, pos_in > 0, pos_in < np.repeat(sizes, sizes) - 1)
        cache = self._info_cache
        infos = [cache.get(k) or self._info_from_key(k) for k in info_key.tolist()]
        road_ids = self._road_ids
        startl, endl = start.tolist(), (start + sizes).tolist()
        s_j, head_j = s2[j].tolist(), g.seg_heading_deg[seg2[j]].tolist()
        off_j, near_j = offset[j].tolist(), (j - start).tolist()
        ll_b = best_ll.tolist()
        for k, q in enumerate(bq):
            a, b = startl[k], endl[k]
            matches[q] = RoadMatch(
                road_id=road_ids[bl[k]],
                lanes=tuple(infos[a:b]),
                lane_count=b - a,
                station_m=s_j[k],
                nearest_lane_index=near_j[k],
                heading_deg=head_j[k],
                lateral_offset_m=off_j[k],
                fix_x_m=xl[q],
                fix_y_m=yl[q],
                log_likelihood=ll_b[k],
                map_precision=self.map_precision,
            )
        return matches, reasons

    def _snap_arrays(
        self, matches: Sequence[RoadMatch], lanes_from_left: Sequence[int]
    ) -> list[SnappedPosition]:
        n = len(matches)
        index_of = self._index_of
        idx = np.empty(n, np.int64)
        for i, (m, k) in enumerate(zip(matches, lanes_from_left, strict=True)):
            if (
                isinstance(k, bool)
                or not isinstance(k, int | np.integer)
                or not 0 <= k < m.lane_count
            ):
                raise ValueError(f"lane_from_left must be an int in [0, {m.lane_count}), got {k!r}")
            lid = m.lanes[int(k)].id
            if lid not in index_of:
                raise MapMatchError(f"unknown lane id {lid!r}")
            idx[i] = index_of[lid]
        g = self._g
        x = np.fromiter((m.fix_x_m for m in matches), float, n)
        y = np.fromiter((m.fix_y_m for m in matches), float, n)
        p = g.segments.onto(x, y, idx)
        foot = p.foot_m
        tan = g.segments.tan[p.seg]
        corr = tan[:, 0] * (foot[:, 1] - y) - tan[:, 1] * (foot[:, 0] - x)
        lat, lon = self._frame.to_wgs84(foot[:, 0], foot[:, 1])
        lat, lon = np.atleast_1d(lat).tolist(), np.atleast_1d(lon).tolist()
        heads = g.seg_heading_deg[p.seg].tolist()
        corr = corr.tolist()
        lane_ids = self._lane_ids
        idx_l = idx.tolist()
        return [
            SnappedPosition(
                lat_deg=lat[i],
                lon_deg=lon[i],
                lane_id=lane_ids[idx_l[i]],
                road_id=matches[i].road_id,
                lateral_correction_m=corr[i],
                heading_deg=heads[i],
                map_precision=self.map_precision,
            )
            for i in range(n)
        ]
