"""Lane graph: centerlines, widths, successors, left/right neighbours, carriageways.

All geometry is in the map's local metres. A lane's centerline is built from its two
boundaries as Lanelet2 builds it (``zip_centerline``), then densified to about one point per
metre; its width at each point is the sum of the distances to the two boundaries. Neighbours come
from shared boundary ways (Lanelet2) or layout hints (GeoJSON), and — in maps that do not
share boundary ways (fewer than 5 % of lanes have a shared-way neighbour), or when asked —
from geometry: the neighbour's facing boundary runs parallel within ``NEIGHBOUR_GAP_M``
over a good part of the lane, in the same direction.
"""

from __future__ import annotations

import math
from collections import defaultdict

import numpy as np
import shapely

from mapmatch.polyline import arc_length
from mapmatch.raw import RawLane, RawMap
from mapmatch.segments import SegmentIndex

NEIGHBOUR_GAP_M = 0.5  # facing boundaries closer than this are one line drawn twice
SUCCESSOR_GAP_M = 1.0  # centerline end -> start gap that still counts as a connection
TURN_THRESHOLD_DEG = 30.0  # heading change over a successor that makes it a turn
_SAMPLE_STEP_M = 1.0
CENTERLINE_EPS_M = 1e-9  # see _seg_hits


def _orient(ax, ay, bx, by, cx, cy):
    """Twice the signed area of triangle (a, b, c); > 0 when c lies left of a -> b."""
    return (bx - ax) * (cy - ay) - (by - ay) * (cx - ax)


def _side(d: float, length: float) -> int:
    """-1, 0, +1: a point's side of a line from twice the triangle area ``d`` and the
    line's ``length``; within ``CENTERLINE_EPS_M`` of the line counts as on it."""
    dist = d / length if length > 0 else d
    if dist > CENTERLINE_EPS_M:
        return 1
    return -1 if dist < -CENTERLINE_EPS_M else 0


def _between(v: float, a: float, b: float) -> bool:
    e = CENTERLINE_EPS_M
    return (a if a < b else b) - e <= v <= (b if a < b else a) + e


def _seg_meets(ax, ay, bx, by, px, py, qx, qy) -> bool:
    """Whether segments a-b and p-q meet (touching and overlap count).

    Points within ``CENTERLINE_EPS_M`` of a line count as on it: the first centerline step
    starts on the entry line and the last ends on the exit line by construction, and
    whether rounding puts such a midpoint a femtometre to one side must not decide the
    centerline (it did for lanelets 45566, 45312, 45256 and 45334 of mapping_example.osm).
    """
    lpq = math.hypot(qx - px, qy - py)
    lab = math.hypot(bx - ax, by - ay)
    s1 = _side(_orient(px, py, qx, qy, ax, ay), lpq)
    s2 = _side(_orient(px, py, qx, qy, bx, by), lpq)
    s3 = _side(_orient(ax, ay, bx, by, px, py), lab)
    s4 = _side(_orient(ax, ay, bx, by, qx, qy), lab)
    if s1 * s2 < 0 and s3 * s4 < 0:
        return True
    return (
        (s1 == 0 and _between(ax, px, qx) and _between(ay, py, qy))
        or (s2 == 0 and _between(bx, px, qx) and _between(by, py, qy))
        or (s3 == 0 and _between(px, ax, bx) and _between(py, ay, by))
        or (s4 == 0 and _between(qx, ax, bx) and _between(qy, ay, by))
    )


class _Bounds:
    """Lanelet2's validity tests for centerline steps (``BoundChecker`` in Lanelet.cpp).

    Rows: all segments of the left bound, then of the right bound, then the entry (right
    start -> left start) and exit (left end -> right end) lines. A bounding-box test in
    numpy picks the few rows near a query segment; the exact test runs on those only.
    """

    def __init__(self, left: np.ndarray, right: np.ndarray) -> None:
        self.nl = len(left) - 1
        self.nb = self.nl + len(right) - 1
        p = np.vstack([left[:-1], right[:-1], right[:1], left[-1:]])
        q = np.vstack([left[1:], right[1:], left[:1], right[-1:]])
        e = CENTERLINE_EPS_M
        self.lo = np.minimum(p, q) - e
        self.hi = np.maximum(p, q) + e
        self.rows = [(*a, *b) for a, b in zip(p.tolist(), q.tolist(), strict=True)]

    def _near(self, a: np.ndarray, b: np.ndarray, stop: int) -> list[int]:
        lo, hi = np.minimum(a, b), np.maximum(a, b)
        m = (self.lo[:stop] <= hi).all(axis=1) & (self.hi[:stop] >= lo).all(axis=1)
        return m.nonzero()[0].tolist()

    def step_blocked(self, a: np.ndarray, b: np.ndarray) -> bool:
        """A centerline step a -> b meets a bound, or leaves through the entry or exit."""
        ax, ay, bx, by = float(a[0]), float(a[1]), float(b[0]), float(b[1])
        for k in self._near(a, b, len(self.rows)):
            px, py, qx, qy = self.rows[k]
            if not _seg_meets(ax, ay, bx, by, px, py, qx, qy):
                continue
            if k < self.nb:
                # A bound segment starting where the step starts does not count.
                if not (px == ax and py == ay):
                    return True
            # Leaving means ending strictly left of the entry/exit line.
            elif _side(_orient(px, py, qx, qy, bx, by), math.hypot(qx - px, qy - py)) > 0:
                return True
        return False

    def connection_blocked(self, other: np.ndarray, cand: np.ndarray, cand_left: bool) -> bool:
        """The connection between vertex ``cand`` (on the left bound if ``cand_left``) and
        ``other`` on the opposite bound meets a bound away from its own two end points."""
        ox, oy, cx, cy = float(other[0]), float(other[1]), float(cand[0]), float(cand[1])
        for k in self._near(other, cand, self.nb):
            px, py, qx, qy = self.rows[k]
            ex, ey = (cx, cy) if (k < self.nl) == cand_left else (ox, oy)
            if (px == ex and py == ey) or (qx == ex and qy == ey):
                continue
            if _seg_meets(ox, oy, cx, cy, px, py, qx, qy):
                return True
        return False


def zip_centerline(left: np.ndarray, right: np.ndarray) -> np.ndarray:
    """Lanelet2's centerline of a lanelet (``calculateCenterline`` in ``Lanelet.cpp``).

    Midpoints of boundary vertex pairs, advancing along the bounds: from the current pair
    (i on the left, j on the right), the candidate on each bound is its nearest later vertex
    to the current vertex on the other bound such that (1) the step from the last
    centerline point to the new midpoint meets neither bound nor leaves through the
    entry or exit line and (2) the connection between the two vertices meets neither bound
    except next to its own end points; the nearer of the two candidates wins (left on
    ties). The midpoint of the two end vertices closes the line. Keeping Lanelet2's
    construction makes our centerlines agree with Lanelet2's (the cross-check asks for
    10 cm); on curves an equal-fraction midline differs by up to 2 m.
    """
    bounds = _Bounds(left, right)
    out = [0.5 * (left[0] + right[0])]
    i = j = 0
    if np.array_equal(left[0], right[0]):
        i = 1
    nl, nr = len(left), len(right)

    def candidate(bound: np.ndarray, cur: int, other_pt: np.ndarray, is_left: bool):
        if cur + 1 >= len(bound):
            return None, None
        d = np.hypot(*(bound[cur + 1 :] - other_pt).T)
        last = out[-1]
        for k in np.argsort(d, kind="stable"):
            c = bound[cur + 1 + k]
            if bounds.step_blocked(last, 0.5 * (c + other_pt)):
                continue
            if bounds.connection_blocked(other_pt, c, is_left):
                continue
            return cur + 1 + int(k), float(d[k])
        return None, None

    while True:
        ci, dl = candidate(left, i, right[j], True)
        cj, dr = candidate(right, j, left[i], False)
        if dl is not None and (dr is None or dl <= dr):
            i = ci
        elif dr is not None:
            j = cj
        else:
            break
        out.append(0.5 * (left[i] + right[j]))
    if not (i == nl - 1 and j == nr - 1):
        out.append(0.5 * (left[-1] + right[-1]))
    c = np.array(out)
    keep = np.r_[True, np.linalg.norm(np.diff(c, axis=0), axis=1) > 1e-9]
    c = c[keep]
    if len(c) < 2:
        c = np.array([0.5 * (left[0] + right[0]), 0.5 * (left[-1] + right[-1])])
    return c


def densify(p: np.ndarray, step_m: float) -> np.ndarray:
    """Insert points so no segment of ``p`` is longer than ``step_m``; vertices are kept."""
    if len(p) < 2:
        return p.copy()
    d = np.diff(p, axis=0)
    k = np.maximum(1, np.ceil(np.hypot(d[:, 0], d[:, 1]) / step_m).astype(np.int64))
    seg = np.repeat(np.arange(len(d)), k)
    # j / k for j = 1..k within each segment
    j = np.arange(int(k.sum())) - np.repeat(np.cumsum(k) - k, k) + 1
    t = (j / k[seg])[:, None]
    return np.vstack([p[:1], p[seg] + d[seg] * t])


def heading_deg_of(dx, dy):
    """Heading of a direction vector (x east, y north), degrees clockwise from north."""
    return np.degrees(np.arctan2(dx, dy)) % 360.0


def angle_diff_deg(a, b):
    """Signed difference ``a - b`` wrapped to ``(-180, 180]`` degrees."""
    return (np.asarray(a) - np.asarray(b) + 180.0) % 360.0 - 180.0


class Lane:
    """One directional lane with its derived geometry (internal to mapmatch)."""

    __slots__ = (
        "id",
        "index",
        "raw",
        "centerline",
        "cum_s",
        "width",
        "length_m",
        "line",
        "successors",
        "predecessors",
        "left_ids",
        "right_ids",
        "road_id",
        "turn_direction",
        "turn",
    )

    def __init__(self, raw: RawLane, index: int) -> None:
        self.id = raw.id
        self.index = index
        self.raw = raw
        coarse = (
            zip_centerline(raw.left_m, raw.right_m)
            if raw.centerline_m is None
            else np.asarray(raw.centerline_m, float)
        )
        self.centerline = densify(coarse, _SAMPLE_STEP_M)
        self.cum_s = arc_length(self.centerline)
        if raw.width_m is not None and raw.centerline_m is not None:
            # The format states the width along its centerline (OpenDRIVE, OSM lanes).
            c_s = arc_length(raw.centerline_m)
            self.width = np.interp(self.cum_s, c_s, np.asarray(raw.width_m, float))
        else:
            pts = shapely.points(self.centerline)
            self.width = shapely.distance(pts, shapely.LineString(raw.left_m)) + shapely.distance(
                pts, shapely.LineString(raw.right_m)
            )
        self.length_m = float(self.cum_s[-1])
        # Same polyline as ``centerline`` (densifying adds points on it) but fewer vertices,
        # which makes the per-fix distance and projection cheaper.
        self.line = shapely.LineString(coarse)
        self.successors: list[str] = []
        self.predecessors: list[str] = []
        self.left_ids: list[str] = []
        self.right_ids: list[str] = []
        self.road_id = ""
        self.turn_direction = raw.turn_direction
        #: ``classify_turn`` of this lane, set once the graph is built (guidance reads it
        #: for every lane it looks ahead through).
        self.turn = ""

    def heading_at(self, s_m: float) -> float:
        """Travel direction (deg cw from north) at arc length ``s_m`` along the centerline."""
        k = int(np.clip(np.searchsorted(self.cum_s, s_m, side="right") - 1, 0, len(self.cum_s) - 2))
        d = self.centerline[k + 1] - self.centerline[k]
        return float(heading_deg_of(d[0], d[1]))

    def end_headings(self) -> tuple[float, float]:
        """Headings near the start and near the end (over the first/last quarter, <= 5 m)."""
        h = min(5.0, self.length_m / 4)
        a = np.array(self.line.interpolate(0.0).coords[0])
        b = np.array(self.line.interpolate(h).coords[0])
        c = np.array(self.line.interpolate(self.length_m - h).coords[0])
        d = np.array(self.line.interpolate(self.length_m).coords[0])
        return float(heading_deg_of(*(b - a))), float(heading_deg_of(*(d - c)))


def classify_turn(lane: Lane) -> str:
    """``"left"``, ``"right"`` or ``"straight"``: the ``turn_direction`` tag, else the heading
    change over the lane (> ``TURN_THRESHOLD_DEG`` clockwise = right)."""
    if lane.turn_direction in ("left", "right", "straight"):
        return lane.turn_direction
    h0, h1 = lane.end_headings()
    d = float(angle_diff_deg(h1, h0))
    if d > TURN_THRESHOLD_DEG:
        return "right"
    if d < -TURN_THRESHOLD_DEG:
        return "left"
    return "straight"


class LaneGraph:
    """All lanes of a map with their relations and a spatial index over the centerlines."""

    def __init__(self, raw: RawMap, neighbours_from_geometry: bool | None = None) -> None:
        self.neighbours_from_geometry = neighbours_from_geometry
        self.lanes: list[Lane] = []
        self.warnings: list[str] = list(raw.warnings)
        ids = set()
        for r in raw.lanes:
            if r.id in ids:
                self.warnings.append(f"lane {r.id}: duplicate id, later one dropped")
                continue
            ids.add(r.id)
            lane = Lane(r, len(self.lanes))
            if lane.length_m < 0.05:
                self.warnings.append(f"lane {r.id}: degenerate (centerline shorter than 5 cm)")
                continue
            lane.index = len(self.lanes)
            self.lanes.append(lane)
        self.by_id: dict[str, Lane] = {ln.id: ln for ln in self.lanes}
        self.tree = shapely.STRtree([ln.line for ln in self.lanes])
        self._link_successors()
        self._link_neighbours()
        self._name_roads()
        self._build_arrays()
        for ln in self.lanes:
            ln.turn = classify_turn(ln)
        # Cross-sections that do not depend on where along the lane the point is (one
        # neighbour a side all the way out), by lane index: most of a map's.
        self._fixed_xs: dict[int, tuple[Lane, ...]] = {}
        #: ``mapmatch.guidance``'s look-ahead step at each lane it has walked into, by
        #: lane index (it depends on the lane alone; filled on first use).
        self.lookahead_steps: dict[int, object] = {}

    # -- successors ------------------------------------------------------------------------
    def _link_successors(self) -> None:
        by_start: dict[tuple[str, str], list[Lane]] = defaultdict(list)
        for ln in self.lanes:
            if ln.raw.start_nodes is not None:
                by_start[ln.raw.start_nodes].append(ln)
        starts = shapely.points([ln.centerline[0] for ln in self.lanes])
        start_tree = shapely.STRtree(starts)
        for ln in self.lanes:
            succ: list[Lane] = []
            if ln.raw.successors_hint is not None:
                succ = [self.by_id[s] for s in ln.raw.successors_hint if s in self.by_id]
            elif ln.raw.end_nodes is not None and ln.raw.end_nodes in by_start:
                succ = list(by_start[ln.raw.end_nodes])
            else:
                # No shared nodes: connect by geometry (end near start, compatible heading).
                end = shapely.Point(ln.centerline[-1])
                h_end = ln.end_headings()[1]
                for j in start_tree.query(end, predicate="dwithin", distance=SUCCESSOR_GAP_M):
                    other = self.lanes[int(j)]
                    if other is ln:
                        continue
                    if abs(angle_diff_deg(other.end_headings()[0], h_end)) < 60.0:
                        succ.append(other)
            for o in succ:
                if o is not ln and o.id not in ln.successors:
                    ln.successors.append(o.id)
                    o.predecessors.append(ln.id)

    # -- neighbours ------------------------------------------------------------------------
    def _add_neighbour(self, left: Lane, right: Lane) -> None:
        if right.id not in left.right_ids:
            left.right_ids.append(right.id)
        if left.id not in right.left_ids:
            right.left_ids.append(left.id)

    def _link_neighbours(self) -> None:
        by_left_way: dict[str, list[Lane]] = defaultdict(list)
        for ln in self.lanes:
            if ln.raw.left_way is not None:
                by_left_way[ln.raw.left_way].append(ln)
        hinted: dict[str, dict[int, Lane]] = defaultdict(dict)
        for ln in self.lanes:
            if ln.raw.road_hint is not None and ln.raw.index_hint is not None:
                hinted[ln.raw.road_hint][ln.raw.index_hint] = ln
        for a in self.lanes:
            if a.raw.right_way is None:
                continue
            for b in by_left_way.get(a.raw.right_way, []):
                if b is a:
                    continue
                da = a.raw.right_m[-1] - a.raw.right_m[0]
                db = b.raw.left_m[-1] - b.raw.left_m[0]
                if float(np.dot(da, db)) > 0:  # same way, same direction: side by side
                    self._add_neighbour(a, b)
        for lanes in hinted.values():
            for k, a in lanes.items():
                if k + 1 in lanes:
                    self._add_neighbour(a, lanes[k + 1])
        shared = sum(1 for ln in self.lanes if ln.left_ids or ln.right_ids)
        use_geom = self.neighbours_from_geometry
        if use_geom is None:
            # A map that shares boundary ways between neighbours states its adjacency; a
            # parallel but separate boundary there is the author saying "not adjacent".
            use_geom = shared < 0.05 * len(self.lanes)
        self.geometric_neighbours = bool(use_geom)
        if use_geom:
            self._link_neighbours_by_geometry()

    def _link_neighbours_by_geometry(self) -> None:
        lefts = [shapely.LineString(ln.raw.left_m) for ln in self.lanes]
        tree = shapely.STRtree(lefts)
        fr = np.linspace(0.05, 0.95, 9)
        # Only sides without a neighbour from shared ways or hints are searched.
        had_left = {ln.id for ln in self.lanes if ln.left_ids}
        had_right = {ln.id for ln in self.lanes if ln.right_ids}
        for a in self.lanes:
            if a.id in had_right:
                continue
            right_line = shapely.LineString(a.raw.right_m)
            for j in tree.query(right_line, predicate="dwithin", distance=NEIGHBOUR_GAP_M):
                b = self.lanes[int(j)]
                if b is a or b.id in had_left or b.id in a.left_ids:
                    continue
                if b.id in a.successors or b.id in a.predecessors:
                    continue
                pa = shapely.line_interpolate_point(right_line, fr, normalized=True)
                pb = shapely.line_interpolate_point(lefts[b.index], fr, normalized=True)
                near_a = shapely.distance(pa, lefts[b.index]) < NEIGHBOUR_GAP_M
                near_b = shapely.distance(pb, right_line) < NEIGHBOUR_GAP_M
                if max(near_a.sum(), near_b.sum()) < 3:
                    continue
                # Same direction where they overlap, and b lies to the right of a.
                k = int(np.flatnonzero(near_a)[0]) if near_a.any() else None
                if k is None:
                    continue
                s_a = a.line.project(pa[k])
                s_b = b.line.project(pa[k])
                if abs(angle_diff_deg(a.heading_at(s_a), b.heading_at(s_b))) > 20.0:
                    continue
                self._add_neighbour(a, b)

    # -- carriageway ids -------------------------------------------------------------------
    def _name_roads(self) -> None:
        parent = list(range(len(self.lanes)))

        def find(i: int) -> int:
            while parent[i] != i:
                parent[i] = parent[parent[i]]
                i = parent[i]
            return i

        for a in self.lanes:
            for rid in a.right_ids:
                ra, rb = find(a.index), find(self.by_id[rid].index)
                if ra != rb:
                    parent[max(ra, rb)] = min(ra, rb)
        names: dict[int, str] = {}
        for ln in self.lanes:
            hint = ln.raw.road_hint
            root = find(ln.index)
            if root not in names:
                names[root] = hint if hint is not None else f"cw{len(names)}"
            ln.road_id = names[root]

    # -- flat arrays for vectorised tangents -----------------------------------------------
    def _build_arrays(self) -> None:
        pts, cum, wid, start = [], [], [], []
        base = 0.0
        offset = 0
        self.lane_base_s = np.zeros(len(self.lanes))
        self.lane_first = np.zeros(len(self.lanes), dtype=np.int64)
        self.lane_last_seg = np.zeros(len(self.lanes), dtype=np.int64)
        for ln in self.lanes:
            self.lane_base_s[ln.index] = base
            self.lane_first[ln.index] = offset
            self.lane_last_seg[ln.index] = offset + len(ln.cum_s) - 2
            pts.append(ln.centerline)
            cum.append(base + ln.cum_s)
            wid.append(ln.width)
            start.append(offset)
            offset += len(ln.cum_s)
            base += ln.length_m + 1.0  # gap keeps lanes apart in the global station axis
        self.all_pts = np.vstack(pts)
        self.all_s = np.concatenate(cum)
        self.all_w = np.concatenate(wid)
        self.lines = np.array([ln.line for ln in self.lanes], dtype=object)
        self.polygons = np.array(
            [
                shapely.Polygon(np.vstack([ln.raw.left_m, ln.raw.right_m[::-1]]))
                for ln in self.lanes
            ],
            dtype=object,
        )
        shapely.prepare(self.polygons)
        self.segments = SegmentIndex([np.asarray(ln.line.coords) for ln in self.lanes])
        self.seg_heading_deg = heading_deg_of(self.segments.tan[:, 0], self.segments.tan[:, 1])
        self.lane_length_m = np.array([ln.length_m for ln in self.lanes])

    def width_at(self, lane_idx: np.ndarray, s_m: np.ndarray) -> np.ndarray:
        """Vectorised lane width (m) at stations ``s_m`` (clipped to the lane) of lanes."""
        s = np.minimum(np.maximum(s_m, 0.0), self.lane_length_m[lane_idx])
        return np.interp(self.lane_base_s[lane_idx] + s, self.all_s, self.all_w)

    def cross_section(self, lane: Lane, x: float, y: float) -> list[Lane]:
        """Same-direction lanes beside ``lane`` at the point, ordered left to right."""
        hit = self._fixed_xs.get(lane.index)
        if hit is not None:
            return list(hit)
        xs = self._walk_cross_section(lane, x, y)
        # The point only decides between split neighbours; without any, the answer holds
        # all along the lane.
        if all(len(o.left_ids) <= 1 and len(o.right_ids) <= 1 for o in xs):
            self._fixed_xs[lane.index] = tuple(xs)
        return xs

    def cross_section_is_fixed(self, lane: Lane) -> bool:
        """Whether ``lane``'s cross-section is the same all along it (known once asked)."""
        return lane.index in self._fixed_xs

    def _walk_cross_section(self, lane: Lane, x: float, y: float) -> list[Lane]:
        p = shapely.Point(x, y)

        def pick(ids: list[str], seen: set[str]) -> Lane | None:
            cands = [self.by_id[i] for i in ids if i not in seen]
            if not cands:
                return None
            if len(cands) == 1:
                return cands[0]
            return min(cands, key=lambda c: c.line.distance(p))

        seen = {lane.id}  # shared by both walks: a lane joins one side at most

        def walk(neighbours) -> list[Lane]:
            # outwards from ``lane``, one neighbour at a time (at most 16 a side)
            out: list[Lane] = []
            cur = lane
            while (nxt := pick(neighbours(cur), seen)) is not None and len(out) < 16:
                out.append(nxt)
                seen.add(nxt.id)
                cur = nxt
            return out

        left = walk(lambda ln: ln.left_ids)
        right = walk(lambda ln: ln.right_ids)
        return left[::-1] + [lane] + right
