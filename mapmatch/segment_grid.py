"""Which centerline segments the projection of a fix must look at, for a whole batch at once.

The segments of every lane (:class:`mapmatch.segments.SegmentIndex`) are cut into
*chunks* of ``CHUNK_SEGMENTS`` consecutive segments, each with its bounding box and one
of its vertices. A *level* of radius ``R`` is a uniform grid of square cells of side
``R / CELLS_PER_RADIUS``; each cell lists, in chunk order, every chunk whose bounding box
comes within ``R`` of the cell. So a fix whose search radius is at most ``R`` finds every
chunk that can hold a segment within its radius in the one cell it lies in: no box query
per fix, no duplicate to remove, and the chunks come sorted by lane, then along the lane.
Levels double in radius from ``BASE_RADIUS_M``; each fix uses the smallest that covers its
radius. All of it is numpy over all fixes of a batch.

Of a lane's chunks, only those whose bounding box is no farther than the nearest of their
vertices (one per chunk, a point of the lane) can hold the lane's nearest point, or any
point tied with it; the others are dropped before any segment is projected on. With a
vertex every one or two metres (Lanelet2, OpenDRIVE) a fix meets some fifty chunks of its
nine or so lanes in its cell and keeps about thirteen: four segments each, against the
hundred-odd segments of the fix's search box before.

The bounds are compared with ``BOUND_SLACK_M`` of slack (a bound and a projection round
differently) and cells list chunks ``REACH_SLACK_M`` beyond their radius (a fix on a cell
edge is placed by rounding), so the chunks kept are always a superset of those needed:
the nearest segment found is the one found by projecting on every segment of the lane.

Units: local metres of the map frame (x east, y north).
"""

from __future__ import annotations

import threading
from dataclasses import dataclass

import numpy as np

#: Segments of a chunk: a few metres of a lane (the maps have a vertex every 1-2 m).
CHUNK_SEGMENTS = 4
#: Radius of the finest level (m); level ``j`` covers radii up to ``BASE_RADIUS_M * 2**j``.
#: ``HDMap``'s radius is 5 + 3 * accuracy_m: fixes stated to 3.7 m or better use level 0.
BASE_RADIUS_M = 16.0
#: Cells per level radius: smaller cells list fewer chunks a fix does not need (the cell
#: plus its radius all round is what a cell lists), at more list entries per chunk.
CELLS_PER_RADIUS = 4
REACH_SLACK_M = 0.01
BOUND_SLACK_M = 1e-6
#: Batches of at most this many fixes skip the pruning by bounds: its thirty numpy calls
#: cost more than projecting on every chunk listed (the map stage matches one fix).
SMALL_BATCH = 8


def starts_of(counts: np.ndarray) -> np.ndarray:
    """Start offsets of consecutive runs of ``counts`` items."""
    return np.cumsum(counts) - counts


def ranges(first: np.ndarray, counts: np.ndarray) -> np.ndarray:
    """``first[i] + 0..counts[i]-1`` for every ``i``, concatenated."""
    total = int(counts.sum())
    return np.repeat(first - starts_of(counts), counts) + np.arange(total)


def group_starts(key: np.ndarray) -> np.ndarray:
    """Indices where a run of equal values in ``key`` starts."""
    change = np.empty(len(key), bool)
    change[:1] = True
    np.not_equal(key[1:], key[:-1], out=change[1:])
    return change.nonzero()[0]


def run_lengths(start: np.ndarray, n: int) -> np.ndarray:
    """Lengths of the runs starting at ``start`` in ``n`` items (``np.diff(np.r_[...])``
    costs more than the work on a batch of one fix)."""
    length = np.empty_like(start)
    np.subtract(start[1:], start[:-1], out=length[:-1])
    length[-1:] = n - start[-1:]
    return length


@dataclass(frozen=True, slots=True, eq=False)
class _Level:
    """One grid: cell ``(cx, cy)`` (``0 <= cx < nx``, ``0 <= cy < ny``) has key
    ``cy * nx + cx``; ``keys`` are the keys of the cells that list any chunk (sorted),
    ``items[start[i] : start[i] + count[i]]`` the chunks of cell ``keys[i]``, ascending."""

    radius_m: float
    cell_m: float
    x0: float
    y0: float
    nx: int
    ny: int
    keys: np.ndarray
    start: np.ndarray
    count: np.ndarray
    items: np.ndarray
    #: ``rank of the cell in keys * lane_count + lane`` of every item (non-decreasing):
    #: where one lane's chunks in a cell are (``chunks_onto``; level 0 only, else empty).
    cell_lane: np.ndarray

    def lookup(self, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Per point: the rank of its cell in ``keys`` and how many chunks it lists (0 for a
        cell that lists none and for points off the grid)."""
        cx = np.floor((x - self.x0) / self.cell_m)
        cy = np.floor((y - self.y0) / self.cell_m)
        on = (cx >= 0) & (cx < self.nx) & (cy >= 0) & (cy < self.ny)  # False for NaN
        key = np.where(on, cy * self.nx + cx, -1.0).astype(np.int64)
        pos = np.minimum(np.searchsorted(self.keys, key), len(self.keys) - 1)
        hit = on & (self.keys[pos] == key)
        return pos, np.where(hit, self.count[pos], 0)


class SegmentGrid:
    """Chunks of the segments of lanes laid out lane after lane (``SegmentIndex`` order)
    and the grids over them.

    ``a``/``b`` ``(S, 2)``: segment ends; ``lane_seg_first``/``lane_seg_count`` ``(L,)``:
    each lane's segments. Level 0 is built here; coarser levels when a radius needs them.
    """

    def __init__(
        self,
        a: np.ndarray,
        b: np.ndarray,
        lane_seg_first: np.ndarray,
        lane_seg_count: np.ndarray,
    ) -> None:
        counts = np.asarray(lane_seg_count, np.int64)
        self.lane_count = len(counts)
        n_chunks = -(-counts // CHUNK_SEGMENTS)  # (L,) ceil
        self.lane_chunk_first = starts_of(n_chunks)
        self.lane_chunk_count = n_chunks
        self.chunk_lane = np.repeat(np.arange(len(counts), dtype=np.int64), n_chunks)
        within = np.arange(len(self.chunk_lane)) - np.repeat(self.lane_chunk_first, n_chunks)
        first = np.asarray(lane_seg_first, np.int64)
        self.chunk_seg_first = first[self.chunk_lane] + within * CHUNK_SEGMENTS
        self.chunk_seg_count = np.minimum(
            CHUNK_SEGMENTS, first[self.chunk_lane] + counts[self.chunk_lane] - self.chunk_seg_first
        )
        lo = np.minimum.reduceat(np.minimum(a, b), self.chunk_seg_first, axis=0)
        hi = np.maximum.reduceat(np.maximum(a, b), self.chunk_seg_first, axis=0)
        # Contiguous columns: the per-(fix, chunk) gathers are the hot loop.
        self.lo_x, self.lo_y = lo[:, 0].copy(), lo[:, 1].copy()
        self.hi_x, self.hi_y = hi[:, 0].copy(), hi[:, 1].copy()
        mid = a[self.chunk_seg_first + self.chunk_seg_count // 2]  # a vertex of the lane
        self.vx, self.vy = mid[:, 0].copy(), mid[:, 1].copy()
        self._levels: dict[int, _Level] = {}
        self._building = threading.Lock()  # the service matches in several threads
        self.level(0)

    # -- levels ----------------------------------------------------------------------------
    def level(self, j: int) -> _Level:
        """Level ``j`` (radius ``BASE_RADIUS_M * 2**j``), built on first use."""
        level = self._levels.get(j)
        if level is None:
            with self._building:
                level = self._levels.get(j)
                if level is None:
                    level = self._levels[j] = self._build(j)
        return level

    def _level_of(self, radius_m: np.ndarray) -> np.ndarray:
        """Per radius, the smallest level that covers it."""
        r = np.asarray(radius_m, float)
        if len(r) and not np.isfinite(r).all():
            raise ValueError("search radii must be finite")
        j = np.zeros(len(r), np.int64)
        top = float(r.max()) if len(r) else 0.0
        radius = BASE_RADIUS_M
        while radius < top:
            j += r > radius
            radius *= 2.0
        return j

    def _build(self, j: int) -> _Level:
        radius = BASE_RADIUS_M * 2.0**j
        cell = radius / CELLS_PER_RADIUS
        reach = radius + REACH_SLACK_M
        x0 = float(self.lo_x.min()) - reach - cell
        y0 = float(self.lo_y.min()) - reach - cell
        cx0 = np.floor((self.lo_x - reach - x0) / cell).astype(np.int64)
        cx1 = np.floor((self.hi_x + reach - x0) / cell).astype(np.int64)
        cy0 = np.floor((self.lo_y - reach - y0) / cell).astype(np.int64)
        cy1 = np.floor((self.hi_y + reach - y0) / cell).astype(np.int64)
        nx, ny = int(cx1.max()) + 2, int(cy1.max()) + 2
        wx, wy = cx1 - cx0 + 1, cy1 - cy0 + 1
        per = wx * wy
        chunk = np.repeat(np.arange(len(per), dtype=np.int64), per)
        k = np.arange(len(chunk)) - np.repeat(starts_of(per), per)
        cx = cx0[chunk] + k % wx[chunk]
        cy = cy0[chunk] + k // wx[chunk]
        # The cells of the chunk's box grown by the radius, less the corners farther away.
        gx = np.maximum(
            np.maximum(
                x0 + cx * cell - self.hi_x[chunk], self.lo_x[chunk] - (x0 + (cx + 1) * cell)
            ),
            0.0,
        )
        gy = np.maximum(
            np.maximum(
                y0 + cy * cell - self.hi_y[chunk], self.lo_y[chunk] - (y0 + (cy + 1) * cell)
            ),
            0.0,
        )
        near = np.hypot(gx, gy) <= reach
        chunk, key = chunk[near], (cy * nx + cx)[near]
        order = np.argsort(key * len(per) + chunk)
        chunk, key = chunk[order], key[order]
        start = group_starts(key)
        count = run_lengths(start, len(key))
        if j > 0:
            cell_lane = np.zeros(0, np.int64)  # only level 0's is looked at
        else:
            rank = np.repeat(np.arange(len(start), dtype=np.int64), count)
            cell_lane = rank * self.lane_count + self.chunk_lane[chunk]
        return _Level(
            radius_m=radius,
            cell_m=cell,
            x0=x0,
            y0=y0,
            nx=nx,
            ny=ny,
            keys=key[start],
            start=start,
            count=count,
            items=chunk,
            cell_lane=cell_lane,
        )

    # -- queries ---------------------------------------------------------------------------
    def _prune(self, row, chunk, x, y, key, cap=None):
        """Keep the (row, chunk) pairs whose box lies no farther than the nearest vertex of
        the same ``key`` (a (fix, lane) pair; rows sorted by key), nor than ``cap[row]``.

        Returns the rows and chunks kept and, per run of equal ``key``, the vertex bound.
        Squared distances (``np.hypot`` costs four times as much): the slack covers their
        rounding as it covers the bounds'.
        """
        px, py = x.take(row), y.take(row)
        gx = self.lo_x.take(chunk)
        gx -= px
        np.maximum(gx, np.subtract(px, self.hi_x.take(chunk)), out=gx)
        np.maximum(gx, 0.0, out=gx)
        gy = self.lo_y.take(chunk)
        gy -= py
        np.maximum(gy, np.subtract(py, self.hi_y.take(chunk)), out=gy)
        np.maximum(gy, 0.0, out=gy)
        gx *= gx
        gy *= gy
        gx += gy  # squared distance to the box
        vx = self.vx.take(chunk)
        vx -= px
        vy = self.vy.take(chunk)
        vy -= py
        vx *= vx
        vy *= vy
        vx += vy  # squared distance to the chunk's vertex
        gs = group_starts(key)
        counts = run_lengths(gs, len(key))
        upper = np.sqrt(np.minimum.reduceat(vx, gs)) if len(key) else vx
        bound = upper if cap is None else np.minimum(upper, cap.take(row.take(gs)))
        bound = bound + BOUND_SLACK_M
        bound *= bound
        keep = np.flatnonzero(gx <= np.repeat(bound, counts))
        return row.take(keep), chunk.take(keep), upper

    def chunks_near(
        self, x: np.ndarray, y: np.ndarray, radius_m: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """(fix, chunk) pairs, sorted by fix then chunk: for every lane whose centerline
        passes within ``radius_m[i]`` of fix ``i``, every chunk of it that holds a segment
        as near as the lane's nearest (and possibly more chunks, of that lane or others)."""
        lev = self._level_of(radius_m)
        levels = [int(lev[0])] if len(lev) and (lev == lev[0]).all() else np.unique(lev).tolist()
        parts = []
        for j in levels:
            sel = None if len(levels) == 1 else np.flatnonzero(lev == j)
            level = self.level(j)
            xs, ys = (x, y) if sel is None else (x[sel], y[sel])
            pos, cnt = level.lookup(xs, ys)
            row = np.repeat(np.arange(len(xs), dtype=np.int64), cnt)
            chunk = level.items[ranges(level.start[pos], cnt)]
            if sel is not None:
                row = sel[row]
            if len(x) > SMALL_BATCH:
                key = row * self.lane_count + self.chunk_lane.take(chunk)
                row, chunk, _ = self._prune(row, chunk, x, y, key, radius_m)
            parts.append((row, chunk))
        if len(parts) == 1:
            return parts[0]
        if not parts:
            return np.zeros(0, np.int64), np.zeros(0, np.int64)
        row = np.concatenate([p[0] for p in parts])
        chunk = np.concatenate([p[1] for p in parts])
        order = np.argsort(row, kind="stable")  # each part is sorted; a fix is in one part
        return row[order], chunk[order]

    def chunks_onto(
        self, x: np.ndarray, y: np.ndarray, lane: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """(row, chunk) pairs, sorted by row then chunk: for point ``(x[k], y[k])`` the
        chunks of lane ``lane[k]`` that hold a segment as near as the lane's nearest.

        The level-0 cell of the point answers when the lane's nearest listed vertex lies
        within the level's radius (every chunk at least as near is then listed there);
        the other rows look at every chunk of their lane, as do all rows of a small batch
        (fewer numpy calls than the grid's).
        """
        k = len(lane)
        lane = np.asarray(lane, np.int64)
        if k <= SMALL_BATCH:
            n_ch = self.lane_chunk_count.take(lane)
            return np.repeat(np.arange(k, dtype=np.int64), n_ch), ranges(
                self.lane_chunk_first.take(lane), n_ch
            )
        level = self.level(0)
        pos, cnt = level.lookup(x, y)
        want = pos * self.lane_count + lane
        lo = np.searchsorted(level.cell_lane, want, "left")
        hi = np.searchsorted(level.cell_lane, want, "right")
        cnt = np.where(cnt > 0, hi - lo, 0)
        row = np.repeat(np.arange(k, dtype=np.int64), cnt)
        chunk = level.items[ranges(lo, cnt)]
        row, chunk, upper = self._prune(row, chunk, x, y, row)
        listed = np.flatnonzero(cnt)
        answered = np.zeros(k, bool)
        answered[listed[upper + BOUND_SLACK_M <= level.radius_m]] = True
        if answered.all():
            return row, chunk
        ok = answered[row]
        rest = np.flatnonzero(~answered)
        n_ch = self.lane_chunk_count[lane[rest]]
        row2 = np.repeat(rest, n_ch)
        chunk2 = ranges(self.lane_chunk_first[lane[rest]], n_ch)
        row2, chunk2, _ = self._prune(row2, chunk2, x, y, row2)
        row = np.concatenate([row[ok], row2])
        chunk = np.concatenate([chunk[ok], chunk2])
        order = np.argsort(row, kind="stable")
        return row[order], chunk[order]
