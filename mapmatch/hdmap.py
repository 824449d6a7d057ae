"""``HDMap``: load a vector HD map, match GNSS fixes onto carriageways, snap, guide.

Matching (``match``/``match_batch``), per fix:

1. Candidates: lanes whose centerline lies within ``r = min(5 + 3 * accuracy_m, 100)`` m
   (``mapmatch.segments``: every centerline segment in flat arrays, found through the
   uniform grids of ``mapmatch.segment_grid``, built at load; all fixes of a batch at once).
2. Heading gate: with a heading, lanes whose travel direction at the foot point differs by
   more than ``HEADING_GATE_DEG`` are dropped, so opposite carriageways and crossing roads
   cannot win.
3. Likelihood of each candidate lane (stated, not tuned):
   ``log L = -0.5 * (d / sigma)^2 + kappa * (cos(dh) - 1)`` with ``d`` the distance from the
   fix to the lane's centerline, ``sigma = max(accuracy_m / 1.5096, 0.5)`` m (the per-axis
   sigma of the stated 68 % radius) and the von Mises heading
   term (``kappa = 8``, about 20 deg spread) only when a heading is given, minus 2 nats when
   the fix lies outside the lane's area (so a predecessor or successor whose centerline
   ends right beside the fix does not win).
4. The best lane fixes the carriageway; its cross-section (same-direction lanes beside it at
   the fix) is ordered left to right and ``nearest_lane_index`` is the lane whose boundaries
   contain the raw fix (the smallest ``|offset| - width / 2``).
"""

from __future__ import annotations

import itertools
import logging
import operator
import os
from collections.abc import Sequence

import numpy as np
import shapely

from mapmatch.errors import MapLoadError, MapMatchError
from mapmatch.frame import LocalFrame
from mapmatch.lanegraph import Lane, LaneGraph
from mapmatch.loading import read_raw_map
from mapmatch.nogc import no_cyclic_gc
from mapmatch.records import from_columns
from mapmatch.segments import group_starts, run_lengths
from mapmatch.types import (
    RADIUS68_PER_SIGMA,
    GnssFix,
    Guidance,
    LaneGeometry,
    LaneInfo,
    RoadMatch,
    SnappedPosition,
)

log = logging.getLogger(__name__)

HEADING_GATE_DEG = 70.0
KAPPA = 8.0
MAX_RADIUS_M = 100.0
BATCH_CHUNK = 2048  # fixes per vectorised pass
OUTSIDE_PENALTY = 2.0  # nats off the log-likelihood of a lane whose area does not hold the fix


#: Map warnings shown in the log at load (``HDMap.warnings`` holds them all).
SHOWN_WARNINGS = 3


def _radius_m(accuracy_m):
    return np.minimum(5.0 + 3.0 * np.asarray(accuracy_m, dtype=float), MAX_RADIUS_M)


_LAT = operator.attrgetter("lat_deg")
_LON = operator.attrgetter("lon_deg")
_ACC = operator.attrgetter("accuracy_m")
_HEADING = operator.attrgetter("heading_deg")
_FIX_X = operator.attrgetter("fix_x_m")
_FIX_Y = operator.attrgetter("fix_y_m")
_ROAD_ID = operator.attrgetter("road_id")
_LANES = operator.attrgetter("lanes")
_LANE_COUNT = operator.attrgetter("lane_count")
_ID = operator.attrgetter("id")


def _is_lane_number_type(t: type) -> bool:
    """A lane number is an int or a numpy integer, never a bool."""
    return t is int or (issubclass(t, int | np.integer) and not issubclass(t, bool))


def _first_extreme(reduce: np.ufunc, value: np.ndarray, group: np.ndarray) -> np.ndarray:
    """Per run of equal ``group`` values, the index of the first row whose ``value`` is the
    run's extreme (``np.maximum`` or ``np.minimum``); ``value`` has no NaN."""
    start = group_starts(group)
    counts = run_lengths(start, len(group))
    best = (value == np.repeat(reduce.reduceat(value, start), counts)).nonzero()[0]
    return best[group_starts(group[best])]


class HDMap:
    """A loaded map: lanes in one local metric frame, a spatial index, the lane graph."""

    def __init__(
        self,
        graph: LaneGraph,
        frame: LocalFrame,
        name: str,
        bounds_deg,
        map_precision: str = "surveyed",
    ) -> None:
        self._g = graph
        self._frame = frame
        self.name = name
        self.bounds_deg: tuple[float, float, float, float] = tuple(bounds_deg)
        #: "surveyed" or "approximate" (OSM lanes); copied into every RoadMatch/SnappedPosition.
        self.map_precision = map_precision
        pts = graph.all_pts if graph.lanes else np.zeros((1, 2))
        #: Local bounding box of every lane's centerline (min_x, min_y, max_x, max_y), metres.
        self.bounds_m: tuple[float, float, float, float] = (
            float(pts[:, 0].min()),
            float(pts[:, 1].min()),
            float(pts[:, 0].max()),
            float(pts[:, 1].max()),
        )
        self.warnings: tuple[str, ...] = tuple(graph.warnings)
        #: The file format it was read as (``mapmatch.loading.SUPPORTED_FORMATS``), "" when
        #: built from a graph directly.
        self.format = ""
        self._xs_cache: dict[int, tuple[int, ...]] = {}
        self._info_cache: dict[int, LaneInfo] = {}
        self._index_of = {ln.id: ln.index for ln in graph.lanes}
        self._lane_ids = [ln.id for ln in graph.lanes]
        self._road_ids = [ln.road_id for ln in graph.lanes]
        self.max_lane_count = max(
            (len(self._cross_section_mid(ln)) for ln in graph.lanes), default=0
        )

    # -- loading ---------------------------------------------------------------------------
    @classmethod
    def load(
        cls,
        path: str | os.PathLike,
        origin_latlon: tuple[float, float] | None = None,
        strict: bool = False,
        neighbours_from_geometry: bool | None = None,
    ) -> HDMap:
        """Load a map of any supported format (``mapmatch.formats.SUPPORTED_FORMATS``:
        Lanelet2 ``.osm``/``.osm_xy``, OpenDRIVE ``.xodr``, OpenStreetMap roads ``.osm``/
        ``.osm.pbf``, GeoJSON lanes); ``mapmatch.load_map`` is the same with ``origin=``.

        ``origin_latlon``: the geographic origin of maps in local metres without a usable
        georeference (``local_x``/``local_y`` node tags, OpenDRIVE without or with a placeholder
        ``geoReference``). ``strict``: raise ``MapLoadError`` on any problem instead of
        dropping the bad lanes with warnings (``HDMap.warnings``).
        ``neighbours_from_geometry``: infer left/right neighbours from parallel boundaries;
        None (default) does so only for maps that do not share boundary ways.

        An ``HDMap`` given as ``path`` is returned as is, so APIs that take a map path also
        take a map loaded with options (an origin).
        """
        if isinstance(path, HDMap):
            return path
        p = os.fspath(path)
        raw = read_raw_map(p, origin_latlon=origin_latlon, strict=strict)
        graph = LaneGraph(raw, neighbours_from_geometry)
        if not graph.lanes:
            raise MapLoadError(graph.warnings or ["no usable lanes"], p)
        m = cls(graph, raw.frame, raw.name, raw.bounds_deg, raw.precision)
        m.format = raw.format
        log.info("loaded map %s: %d lanes, %d warnings", m.name, len(graph.lanes), len(m.warnings))
        if m.warnings:
            # counted is not shown: the first few go to the log, map-info lists them all
            first = "; ".join(m.warnings[:SHOWN_WARNINGS])
            rest = len(m.warnings) - SHOWN_WARNINGS
            log.warning(
                "map %s: %s%s",
                m.name,
                first,
                f" (and {rest} more: `lanenav map-info {p}` lists them all)" if rest > 0 else "",
            )
        return m

    # -- frame -----------------------------------------------------------------------------
    @property
    def origin_latlon(self) -> tuple[float, float]:
        """The frame origin (lat_deg, lon_deg)."""
        return (self._frame.origin_lat_deg, self._frame.origin_lon_deg)

    @property
    def frame_kind(self) -> str:
        return self._frame.kind

    def to_local(self, lat: float, lon: float) -> tuple[float, float]:
        """WGS84 degrees -> local metres (x east, y north) of this map's frame."""
        x, y = self._frame.to_local(lat, lon)
        return float(x), float(y)

    def to_wgs84(self, x_m: float, y_m: float) -> tuple[float, float]:
        """Local metres -> (lat_deg, lon_deg)."""
        lat, lon = self._frame.to_wgs84(x_m, y_m)
        return float(lat), float(lon)

    # -- extent ----------------------------------------------------------------------------
    def contains(self, lat_deg, lon_deg, margin_m: float = MAX_RADIUS_M):
        """Whether fixes lie within ``margin_m`` of the map's lane bounding box (local metres).

        Cheap (a projection and four comparisons), scalar or array in, bool or bool array out;
        a fix outside can never match (the search radius is at most ``MAX_RADIUS_M``), so
        callers can say "outside the map" instead of "no lane near".
        """
        x, y = self._frame.to_local(lat_deg, lon_deg)
        x0, y0, x1, y1 = self.bounds_m
        inside = (
            (np.asarray(x) >= x0 - margin_m)
            & (np.asarray(x) <= x1 + margin_m)
            & (np.asarray(y) >= y0 - margin_m)
            & (np.asarray(y) <= y1 + margin_m)
        )
        return bool(inside) if np.ndim(inside) == 0 else inside

    def bounds_text(self) -> str:
        """The map's extent for messages: lat/lon box and size in metres."""
        w, s, e, n = self.bounds_deg
        x0, y0, x1, y1 = self.bounds_m
        return f"lat {s:.6f}..{n:.6f}, lon {w:.6f}..{e:.6f} ({x1 - x0:.0f} m x {y1 - y0:.0f} m)"

    # -- lane access -----------------------------------------------------------------------
    @property
    def road_ids(self) -> tuple[str, ...]:
        """Ids of the carriageways (groups of same-direction lanes side by side), sorted."""
        return tuple(sorted(set(self._road_ids)))

    @property
    def lane_ids(self) -> tuple[str, ...]:
        return tuple(ln.id for ln in self._g.lanes)

    def _lane(self, lane_id: str) -> Lane:
        try:
            return self._g.by_id[str(lane_id)]
        except KeyError:
            raise MapMatchError(f"unknown lane id {lane_id!r}") from None

    def lane_info(self, lane_id: str, station_m: float | None = None) -> LaneInfo:
        """Relations of one lane; ``width_m`` at ``station_m`` (default: mid-lane)."""
        ln = self._lane(lane_id)
        s = ln.length_m / 2 if station_m is None else float(station_m)
        w = float(np.interp(s, ln.cum_s, ln.width))
        return self._info(ln, w, bool(ln.left_ids), bool(ln.right_ids))

    def lane_geometry(self, lane_id: str) -> LaneGeometry:
        """Boundaries, centerline and markings of one lane (local metres)."""
        ln = self._lane(lane_id)
        return LaneGeometry(
            lane_id=ln.id,
            left_m=ln.raw.left_m.copy(),
            right_m=ln.raw.right_m.copy(),
            centerline_m=ln.centerline.copy(),
            width_m=ln.width.copy(),
            left_marking=ln.raw.left_marking,
            right_marking=ln.raw.right_marking,
            successors=tuple(ln.successors),
        )

    def lanes_near(self, x_m: float, y_m: float, radius_m: float) -> tuple[str, ...]:
        """Ids of lanes whose centerline passes within ``radius_m`` of a local point."""
        idx = self._g.tree.query(shapely.Point(x_m, y_m), predicate="dwithin", distance=radius_m)
        return tuple(self._g.lanes[int(i)].id for i in np.sort(idx))

    # LaneInfo is immutable: one per (lane, has a left lane, has a right lane, width in cm),
    # packed into one int key so that the batch path can compute keys in numpy.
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

    def _cross_section_mid(self, ln: Lane) -> list[Lane]:
        x, y = ln.centerline[len(ln.centerline) // 2]
        return self._g.cross_section(ln, float(x), float(y))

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

    # -- matching --------------------------------------------------------------------------
    def match(self, fix: GnssFix) -> RoadMatch | None:
        """The carriageway and lane the fix is on, or None when nothing is near."""
        return self.match_with_reason(fix)[0]

    def match_with_reason(self, fix: GnssFix) -> tuple[RoadMatch | None, str | None]:
        """Like ``match``; the second item says why there is no match (else None)."""
        m, r = self._match_arrays([fix])
        return m[0], r[0]

    def match_batch(self, fixes: Sequence[GnssFix]) -> list[RoadMatch | None]:
        """Vectorised ``match`` over many fixes (shapely 2 / numpy); same results."""
        return self.match_batch_with_reasons(fixes)[0]

    def match_batch_with_reasons(
        self, fixes: Sequence[GnssFix]
    ) -> tuple[list[RoadMatch | None], list[str | None]]:
        """Vectorised ``match_with_reason``: the matches and, for each fix left unmatched,
        why (None where it matched); same results as one call per fix."""
        with no_cyclic_gc():  # a match and its lane infos a fix, no cycles
            return self._match_arrays(fixes)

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
        lat = np.fromiter(map(_LAT, fixes), float, n)
        lon = np.fromiter(map(_LON, fixes), float, n)
        acc = np.fromiter(map(_ACC, fixes), float, n)
        hdg = np.array(list(map(_HEADING, fixes)), dtype=float)  # None -> NaN
        # One pyproj call for all fixes (a single fix as floats: pyproj's scalar path costs
        # a fraction of its array path and gives the same bits).
        x, y = self._frame.to_local(*((float(lat[0]), float(lon[0])) if n == 1 else (lat, lon)))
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
        if has_h.all():  # the same values as below, without the masks
            dh = (lane_h - h + 180.0) % 360.0 - 180.0
            ll = ll + KAPPA * (np.cos(np.radians(dh)) - 1.0)
        else:
            dh = np.where(has_h, (lane_h - np.where(has_h, h, 0.0) + 180.0) % 360.0 - 180.0, 0.0)
            ll = ll + np.where(has_h, KAPPA * (np.cos(np.radians(dh)) - 1.0), 0.0)
        ok = ~has_h | (np.abs(dh) <= HEADING_GATE_DEG)
        qv, lv, llv = qi[ok], lj[ok], ll[ok]
        # Lengthwise neighbours (predecessor/successor) are as close as the lane itself near
        # its ends; the lane whose area holds the fix is preferred. The area is looked up
        # only for lanes that could still win: one scoring below the fix's best score less
        # the penalty loses with or without it.
        runs = group_starts(qv)
        floor = np.maximum.reduceat(llv, runs) - OUTSIDE_PENALTY if len(qv) else llv
        ask = np.flatnonzero(llv >= np.repeat(floor, run_lengths(runs, len(qv))))
        inside_area = np.zeros(len(qv), bool)
        inside_area[ask] = shapely.contains_xy(g.polygons[lv[ask]], x[qv[ask]], y[qv[ask]])
        llv = llv - np.where(inside_area, 0.0, OUTSIDE_PENALTY)
        # Best lane per fix (rows come by fix, then lane): equal scores go to the lower
        # lane index.
        top = _first_extreme(np.maximum, llv, qv)
        best_q, best_l, best_ll = qv[top], lv[top], llv[top]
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
        # Cached cross-sections in one C loop; the rest (split neighbours) one by one.
        xs_list = list(map(self._xs_cache.get, bl))
        if not all(xs_list):  # (truth in C: ``None in`` would call each one's __eq__)
            for k, (q, l_) in enumerate(zip(bq, bl, strict=True)):
                if xs_list[k] is None:
                    xs_list[k] = self._cross_section(lanes[l_], xl[q], yl[q])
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
        j = _first_extreme(np.minimum, inside, grp)
        pos_in = np.arange(total) - np.repeat(start, sizes)
        info_key = self._info_keys(pair_lane, w, pos_in > 0, pos_in < np.repeat(sizes, sizes) - 1)
        keys = info_key.tolist()
        infos = list(map(self._info_cache.get, keys))
        if not all(infos):
            for k, key in enumerate(keys):
                if infos[k] is None:
                    infos[k] = self._info_from_key(key)
        cuts = map(slice, start.tolist(), (start + sizes).tolist())
        lanes_of = list(map(tuple, map(infos.__getitem__, cuts)))
        built = from_columns(
            RoadMatch,
            nb,
            {
                "road_id": list(map(self._road_ids.__getitem__, bl)),
                "lanes": lanes_of,
                "lane_count": sizes.tolist(),
                "station_m": s2[j].tolist(),
                "nearest_lane_index": (j - start).tolist(),
                "heading_deg": g.seg_heading_deg[seg2[j]].tolist(),
                "lateral_offset_m": offset[j].tolist(),
                "fix_x_m": x[best_q].tolist(),
                "fix_y_m": y[best_q].tolist(),
                "log_likelihood": best_ll.tolist(),
            },
            map_precision=self.map_precision,
        )
        if nb == n:  # every fix matched: best_q is 0..n-1
            return built, reasons
        for q, m in zip(bq, built, strict=True):
            matches[q] = m
        return matches, reasons

    # -- snapping --------------------------------------------------------------------------
    def snap(self, match: RoadMatch, lane_from_left: int) -> SnappedPosition:
        """Move the fix across onto lane ``lane_from_left``'s centerline (along-track kept).

        The foot point of the fix on the target centerline is where the normal through the
        fix meets it, so the along-track position is unchanged for parallel lanes.
        """
        return self.snap_batch([match], [lane_from_left])[0]

    def snap_batch(
        self, matches: Sequence[RoadMatch], lanes_from_left: Sequence[int]
    ) -> list[SnappedPosition]:
        """Vectorised ``snap``; ``lanes_from_left[i]`` applies to ``matches[i]``."""
        if len(matches) != len(lanes_from_left):
            raise ValueError("matches and lanes_from_left differ in length")
        n = len(matches)
        with no_cyclic_gc():  # a position a fix, no cycles
            return [
                s
                for a in range(0, n, BATCH_CHUNK)
                for s in self._snap_arrays(
                    matches[a : a + BATCH_CHUNK], lanes_from_left[a : a + BATCH_CHUNK]
                )
            ]

    def _snap_lanes(self, matches: Sequence[RoadMatch], lanes_from_left: Sequence[int]):
        """The target lane of each snap: its ids and its index in the lane graph.

        The checks run over the whole batch in C loops (``map``); a batch that fails one
        goes through :meth:`_snap_lanes_checked`, which raises the first error in order.
        """
        ks = list(lanes_from_left)
        if not all(map(_is_lane_number_type, set(map(type, ks)))):
            return self._snap_lanes_checked(matches, ks)
        n = len(ks)
        try:
            k = np.fromiter(ks, np.int64, n)
        except OverflowError:  # beyond int64: out of range, said by the checked path
            return self._snap_lanes_checked(matches, ks)
        counts = np.fromiter(map(_LANE_COUNT, matches), np.int64, n)
        if ((k < 0) | (k >= counts)).any():
            return self._snap_lanes_checked(matches, ks)
        ids = list(map(_ID, map(operator.getitem, map(_LANES, matches), ks)))
        idx = list(map(self._index_of.get, ids))
        if None in idx:
            return self._snap_lanes_checked(matches, ks)
        return ids, idx

    def _snap_lanes_checked(self, matches: Sequence[RoadMatch], lanes_from_left: Sequence[int]):
        """Like :meth:`_snap_lanes`, one snap after the other."""
        ids: list[str] = []
        idx: list[int] = []
        for m, k in zip(matches, lanes_from_left, strict=True):
            if not _is_lane_number_type(type(k)) or not 0 <= k < m.lane_count:
                raise ValueError(f"lane_from_left must be an int in [0, {m.lane_count}), got {k!r}")
            lid = m.lanes[k].id
            i = self._index_of.get(lid)
            if i is None:
                raise MapMatchError(f"unknown lane id {lid!r}")
            ids.append(lid)
            idx.append(i)
        return ids, idx

    def _snap_arrays(
        self, matches: Sequence[RoadMatch], lanes_from_left: Sequence[int]
    ) -> list[SnappedPosition]:
        n = len(matches)
        lane_ids, idx_l = self._snap_lanes(matches, lanes_from_left)
        idx = np.array(idx_l, np.int64)
        g = self._g
        x = np.fromiter(map(_FIX_X, matches), float, n)
        y = np.fromiter(map(_FIX_Y, matches), float, n)
        p = g.segments.onto(x, y, idx)
        foot = p.foot_m
        tan = g.segments.tan[p.seg]
        corr = tan[:, 0] * (foot[:, 1] - y) - tan[:, 1] * (foot[:, 0] - x)
        if n == 1:  # as in _match_arrays
            lat, lon = self._frame.to_wgs84(float(foot[0, 0]), float(foot[0, 1]))
        else:
            lat, lon = self._frame.to_wgs84(foot[:, 0], foot[:, 1])
        return from_columns(
            SnappedPosition,
            n,
            {
                "lat_deg": np.atleast_1d(lat).tolist(),
                "lon_deg": np.atleast_1d(lon).tolist(),
                "lane_id": lane_ids,
                "road_id": list(map(_ROAD_ID, matches)),
                "lateral_correction_m": corr.tolist(),
                "heading_deg": g.seg_heading_deg[p.seg].tolist(),
            },
            map_precision=self.map_precision,
        )

    # -- guidance --------------------------------------------------------------------------
    def guidance(
        self,
        match: RoadMatch,
        lane_from_left: int,
        target_lanes: Sequence[int] | None = None,
        maneuver: str | None = None,
    ) -> Guidance:
        """Lane-change advice; see ``mapmatch.guidance.compute_guidance``."""
        from mapmatch.guidance import compute_guidance

        return compute_guidance(self._g, match, lane_from_left, target_lanes, maneuver)


def load_map(path: str | os.PathLike, origin: tuple[float, float] | None = None, **kwargs):
    """Load any supported map as an ``HDMap``.

    ``origin``: ``(lat_deg, lon_deg)`` of the file's (0, 0) for maps in local metres without
    a usable georeference (CARLA/esmini OpenDRIVE, Autoware ``local_x``/``local_y``); the map
    is then placed with x east, y north, and ``HDMap.warnings`` says so. Other keywords go to
    ``HDMap.load`` (``strict``, ``neighbours_from_geometry``).
    """
    return HDMap.load(path, origin_latlon=origin, **kwargs)
