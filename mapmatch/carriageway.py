"""Following a carriageway's lanes along the lane graph, over the ``HDMap`` API only.

:func:`carriageway_polylines` gives the ``lane_count + 1`` boundaries (plain ``(N, 2)``
arrays, left to right, in the direction of travel) and their marking kinds (strings of
``model.synth``'s ``MARKING_KINDS``) of a carriageway around a point, each lane followed
along its straightest predecessors and successors; :class:`Centerline`,
:class:`LaneCache`, :func:`marking_kind` and :func:`straightest` are its parts (the plain
polyline geometry, clipping and lateral offsets, is :mod:`mapmatch.polyline`). The stretch sampler and the drive simulator of
``service.datagen`` use them.

Everything is in the map's local metric frame (x east, y north, metres); headings are
degrees clockwise from north.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np

from mapmatch.polyline import arc_length, clip_polyline


class Centerline:
    """A polyline (N, 2) with arc length: points and directions by station, projection."""

    def __init__(self, pts: np.ndarray) -> None:
        self.p = np.asarray(pts, dtype=np.float64)
        self.s = arc_length(self.p)
        self.length = float(self.s[-1])

    def at(self, s: float) -> tuple[np.ndarray, float]:
        """(point (2,), heading deg clockwise from north) at station ``s`` (clamped)."""
        s = min(max(s, 0.0), self.length)
        x = np.interp(s, self.s, self.p[:, 0])
        y = np.interp(s, self.s, self.p[:, 1])
        k = int(np.clip(np.searchsorted(self.s, s) - 1, 0, len(self.p) - 2))
        dx, dy = self.p[k + 1] - self.p[k]
        return np.array([x, y]), math.degrees(math.atan2(dx, dy)) % 360.0

    def project(self, q: np.ndarray) -> float:
        """Station of the point of the polyline nearest to ``q`` (2,)."""
        a, b = self.p[:-1], self.p[1:]
        ab = b - a
        t = np.clip(
            np.einsum("ij,ij->i", q - a, ab) / np.maximum(np.einsum("ij,ij->i", ab, ab), 1e-12),
            0,
            1,
        )
        foot = a + t[:, None] * ab
        k = int(np.argmin(np.linalg.norm(foot - q, axis=1)))
        return float(self.s[k] + t[k] * np.linalg.norm(ab[k]))


def marking_kind(m: str) -> str:
    """Lanelet2 ``type:subtype`` -> a synthetic marking kind (``MARKING_KINDS``)."""
    m = (m or "").lower()
    if m.startswith(("virtual", "curbstone", "road_border", "guard_rail", "wall", "fence")):
        return "none"
    for key, kind in (
        ("solid_dashed", "solid_dashed"),
        ("dashed_solid", "dashed_solid"),
        ("solid_solid", "double_solid"),
        ("dashed", "dashed"),
        ("solid", "solid"),
    ):
        if key in m:
            return kind
    return "solid" if m.startswith(("line_thin", "line_thick")) else "none"


def _direction(pts: np.ndarray, at_end: bool) -> np.ndarray:
    c = np.asarray(pts, dtype=np.float64)
    if at_end:
        return c[-1] - c[max(0, len(c) - 3)]
    return c[min(len(c) - 1, 2)] - c[0]


class LaneCache:
    """A map's lane geometry, centerlines and predecessors, read once per lane (the map
    copies its arrays on every ``lane_geometry`` call)."""

    def __init__(self, hdmap: Any) -> None:
        self.hdmap = hdmap
        self._geom: dict[str, Any] = {}
        self._line: dict[str, Centerline] = {}

    def geometry(self, lane_id: str) -> Any:
        g = self._geom.get(lane_id)
        if g is None:
            g = self._geom[lane_id] = self.hdmap.lane_geometry(lane_id)
        return g

    def centerline(self, lane_id: str) -> Centerline:
        c = self._line.get(lane_id)
        if c is None:
            c = self._line[lane_id] = Centerline(self.geometry(lane_id).centerline_m)
        return c

    def predecessors(self, lane_id: str) -> tuple[str, ...]:
        return tuple(self.hdmap.lane_info(lane_id).predecessors)


def straightest(
    lanes: LaneCache, direction: np.ndarray, candidates: Sequence[str], *, at_end: bool
) -> str:
    """The candidate lane whose centerline continues ``direction`` (2,) most straightly:
    compared at its start (successors, ``at_end=False``) or its end (predecessors)."""
    best, best_cos = candidates[0], -2.0
    for lid in candidates:
        d = _direction(lanes.geometry(lid).centerline_m, at_end)
        cos = float(np.dot(direction, d) / max(np.linalg.norm(direction) * np.linalg.norm(d), 1e-9))
        if cos > best_cos:
            best, best_cos = lid, cos
    return best


def _chain(lanes: LaneCache, lane_id: str, s0: float, ahead_m: float, behind_m: float):
    """Lane geometries from ``behind_m`` before station ``s0`` of ``lane_id`` to
    ``ahead_m`` after it, following the straightest predecessors and successors."""
    g0 = lanes.geometry(lane_id)
    chain = [g0]
    seen = {lane_id}
    covered = lanes.centerline(lane_id).length - s0
    g = g0
    while covered < ahead_m and g.successors:
        nxt = straightest(lanes, _direction(g.centerline_m, True), g.successors, at_end=False)
        if nxt in seen:
            break  # a loop (roundabout): the stretch is long enough
        seen.add(nxt)
        g = lanes.geometry(nxt)
        chain.append(g)
        covered += lanes.centerline(nxt).length
    covered, g = s0, g0
    while covered < behind_m:
        preds = lanes.predecessors(g.lane_id)
        if not preds:
            break
        prv = straightest(lanes, _direction(g.centerline_m, False), preds, at_end=True)
        if prv in seen:
            break
        seen.add(prv)
        g = lanes.geometry(prv)
        chain.insert(0, g)
        covered += lanes.centerline(prv).length
    return chain


def _stitch(parts: list[np.ndarray]) -> np.ndarray:
    # Consecutive lanelets share the end point of their boundaries; drop the repeat.
    out = [parts[0]]
    for p in parts[1:]:
        same = float(np.abs(p[0] - out[-1][-1]).max()) <= 1e-6
        out.append(p[1:] if same else p)
    return np.concatenate(out)


def carriageway_polylines(
    hdmap: Any,
    lane_ids: Sequence[str],
    point_m: np.ndarray,
    *,
    ahead_m: float = 150.0,
    behind_m: float = 10.0,
    lanes: LaneCache | None = None,
) -> tuple[list[np.ndarray], list[str]]:
    """Boundaries (N_i, 2) and marking kinds of the carriageway whose lanes, left to
    right, are ``lane_ids`` at the local point ``point_m`` (2,): ``lane_count + 1``
    polylines, left to right, each running in the direction of travel from ``behind_m``
    before the point to ``ahead_m`` after it. Each lane is followed along its straightest
    predecessors and successors; each boundary is cut at its own arc length around the
    point's foot on it (inner and outer boundaries of a curve differ in length).
    Markings are those of the lanes at the point. ``lanes``: a :class:`LaneCache` of
    ``hdmap`` to reuse across calls."""
    lanes = LaneCache(hdmap) if lanes is None else lanes
    q = np.asarray(point_m, dtype=np.float64)[:2]
    lefts, rights, lmarks, rmarks = [], [], [], []
    for lid in lane_ids:
        g = lanes.geometry(lid)
        s0 = lanes.centerline(lid).project(q)
        chain = _chain(lanes, lid, s0, ahead_m, behind_m)
        for parts, out in (
            ([c.left_m for c in chain], lefts),
            ([c.right_m for c in chain], rights),
        ):
            line = _stitch(parts)
            sb = Centerline(line).project(q)
            out.append(clip_polyline(line, sb - behind_m, sb + ahead_m))
        lmarks.append(g.left_marking)
        rmarks.append(g.right_marking)
    bounds = [lefts[0], *rights]
    marks = [marking_kind(lmarks[0])] + [marking_kind(m) for m in rmarks]
    return bounds, marks
