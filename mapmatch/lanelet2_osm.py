"""Loader for Lanelet2 OSM maps (``.osm``).

Coordinates: nodes with ``lat``/``lon`` (the usual case), or with ``local_x``/``local_y`` tags
(Autoware style) when ``lat``/``lon`` are empty or ``origin_latlon`` is given. Maps whose
every node lies within 0.5 deg of (0, 0) use *pseudo* lat/lon (INTERACTION, levelX): they
are projected with UTM zone 31 from origin (0, 0), the frame of INTERACTION's ``*.osm_xy``
files and track CSVs.

Drivable lanelets (``type=lanelet``) are those with ``subtype`` in ``DRIVABLE_SUBTYPES``
(Lanelet2's German vehicle rules pass ``road``, ``highway``, ``play_street``, ``exit`` and
an absent subtype; we add ``bus_lane`` because a camera counts it as a lane of the
carriageway). Crosswalks, walkways, bicycle lanes, rails, stairs, parking and emergency
lanes are skipped. ``one_way=no`` lanelets give a second lane ``"<id>:inv"`` driven the
other way.

Problems (dangling references, degenerate, self-crossing or inverted lanelets) are all
collected: the offending lanelet is dropped and the problem becomes a warning; with
``strict=True`` or when no lane is left, ``MapLoadError`` lists every problem.
"""

from __future__ import annotations

import logging
import os
import xml.etree.ElementTree as ET
from dataclasses import dataclass

import numpy as np
import shapely

from mapmatch.errors import MapLoadError
from mapmatch.frame import PSEUDO_LATLON_LIMIT_DEG, LocalFrame
from mapmatch.raw import RawLane, RawMap, crossing_allowed, marking_string

log = logging.getLogger(__name__)

DRIVABLE_SUBTYPES = frozenset({"road", "highway", "play_street", "exit", "bus_lane", ""})


def _float(s: str | None) -> float | None:
    if s is None or s.strip() == "":
        return None
    try:
        v = float(s)
    except ValueError:
        return None
    return v if np.isfinite(v) else None


def _parse_xml(path: str) -> ET.Element:
    if not os.path.exists(path):
        raise MapLoadError("no such file", path)
    if os.path.isdir(path):
        raise MapLoadError("is a directory, not a map file", path)
    if os.path.getsize(path) == 0:
        raise MapLoadError("empty file", path)
    try:
        root = ET.parse(path).getroot()
    except ET.ParseError as e:
        raise MapLoadError(f"not an OSM XML file ({e})", path) from e
    except OSError as e:
        raise MapLoadError(f"cannot read file ({e.strerror})", path) from e
    if root.tag not in ("osm", "osm_xy"):
        raise MapLoadError(f"not an OSM file (root element <{root.tag}>)", path)
    return root


def _tags(el: ET.Element) -> dict[str, str]:
    return {t.get("k", ""): t.get("v", "") for t in el.findall("tag")}


def load_lanelet2_osm(
    path: str,
    origin_latlon: tuple[float, float] | None = None,
    strict: bool = False,
    root: ET.Element | None = None,
) -> RawMap:
    """Parse a Lanelet2 OSM file into a ``RawMap`` (boundaries in local metres).

    ``root``: the already parsed document (the format dispatcher parses it to sniff).
    An ``<osm_xy>`` document (INTERACTION) has nodes with ``x``/``y`` in the metres of the
    UTM-31-from-(0, 0) frame, the frame its ``.osm`` twin and its tracks use.
    """
    path = os.fspath(path)
    if root is None:
        root = _parse_xml(path)
    problems: list[str] = []
    nodes = _georeference(root, path, origin_latlon)
    ways = _Ways(root, nodes, problems)
    lanes: list[RawLane] = []
    n_lanelets = 0
    for rel in root.iter("relation"):
        tags = _tags(rel)
        if tags.get("type") != "lanelet":
            continue
        n_lanelets += 1
        lanes += _lanelet_lanes(rel, tags, ways, problems)
    if n_lanelets == 0:
        raise MapLoadError("no lanelet relations: not a Lanelet2 map", path)
    if strict and problems:
        raise MapLoadError(problems, path)
    if not lanes:
        raise MapLoadError(problems or ["no drivable lanelets (road, highway, ...)"], path)
    if problems:
        # debug only: HDMap.load shows the map's warnings (these among them) once
        log.debug("%s: %d problems, first: %s", path, len(problems), problems[0])
    lat_arr, lon_arr = nodes.frame.to_wgs84(nodes.xy[:, 0], nodes.xy[:, 1])
    bounds = (
        float(np.min(lon_arr)),
        float(np.min(lat_arr)),
        float(np.max(lon_arr)),
        float(np.max(lat_arr)),
    )
    name = os.path.splitext(os.path.basename(path))[0]
    return RawMap(
        name=name,
        frame=nodes.frame,
        lanes=lanes,
        warnings=nodes.warnings + problems,
        bounds_deg=bounds,
    )


@dataclass(frozen=True, slots=True)
class _Nodes:
    """The document's nodes in one local metric frame: ``xy`` (N, 2) metres, row
    ``index[node id]``; ``warnings`` about the georeference."""

    frame: LocalFrame
    xy: np.ndarray
    index: dict[str, int]
    warnings: list[str]


def _georeference(root: ET.Element, path: str, origin_latlon: tuple[float, float] | None) -> _Nodes:
    """Choose the map's frame from what its nodes carry (see the module docstring) and
    put every node in it."""
    node_ids: list[str] = []
    lat, lon, lx, ly = [], [], [], []
    xy_doc = root.tag == "osm_xy"
    for n in root.iter("node"):
        tags = _tags(n)
        node_ids.append(n.get("id", ""))
        lat.append(_float(n.get("lat")))
        lon.append(_float(n.get("lon")))
        lx.append(_float(n.get("x") if xy_doc else tags.get("local_x")))
        ly.append(_float(n.get("y") if xy_doc else tags.get("local_y")))
    if not node_ids:
        raise MapLoadError("no nodes: not a Lanelet2 map", path)
    has_ll = all(a is not None and b is not None for a, b in zip(lat, lon, strict=True))
    has_local = all(a is not None and b is not None for a, b in zip(lx, ly, strict=True))
    warnings: list[str] = []
    if xy_doc:
        if not has_local:
            raise MapLoadError("osm_xy nodes need x and y attributes", path)
        frame = LocalFrame.utm31_origin()
        xy = np.array([lx, ly], dtype=float).T
    elif origin_latlon is not None and has_local:
        frame = LocalFrame.tmerc(float(origin_latlon[0]), float(origin_latlon[1]))
        xy = np.array([lx, ly], dtype=float).T
    elif has_ll:
        la = np.array(lat, dtype=float)
        lo = np.array(lon, dtype=float)
        if np.abs(la).max() > 90 or np.abs(lo).max() > 180:
            raise MapLoadError("node lat/lon out of range", path)
        if max(np.abs(la).max(), np.abs(lo).max()) < PSEUDO_LATLON_LIMIT_DEG:
            frame = LocalFrame.utm31_origin()
        else:
            # Origin at the centre of the node bounding box, rounded so it is easy to state.
            frame = LocalFrame.tmerc(
                round(float(la.min() + la.max()) / 2, 6), round(float(lo.min() + lo.max()) / 2, 6)
            )
        x, y = frame.to_local(la, lo)
        xy = np.column_stack([x, y])
    elif has_local:
        frame = LocalFrame.tmerc(0.0, 0.0)
        xy = np.array([lx, ly], dtype=float).T
        warnings.append(
            "nodes have only local_x/local_y and no origin was given: lat/lon outputs are "
            "relative to (0, 0); pass origin_latlon=(lat, lon) for real coordinates"
        )
    else:
        raise MapLoadError("nodes have neither lat/lon nor local_x/local_y coordinates", path)
    return _Nodes(frame, xy, {nid: i for i, nid in enumerate(node_ids)}, warnings)


class _Ways:
    """The document's ways: node references and tags, and their cleaned-up geometry."""

    def __init__(self, root: ET.Element, nodes: _Nodes, problems: list[str]) -> None:
        self.nodes, self.problems = nodes, problems
        self.refs_tags: dict[str, tuple[list[str], dict[str, str]]] = {
            w.get("id", ""): ([nd.get("ref", "") for nd in w.findall("nd")], _tags(w))
            for w in root.iter("way")
        }

    def __contains__(self, wid: str) -> bool:
        return wid in self.refs_tags

    def tags(self, wid: str) -> dict[str, str]:
        return self.refs_tags[wid][1]

    def coords(self, wid: str, where: str) -> tuple[np.ndarray, list[str]] | None:
        """(points (N, 2), node refs) of way ``wid`` without repeated points; None (and a
        problem about ``where``) when a node is missing or fewer than 2 points remain."""
        refs, _ = self.refs_tags[wid]
        index = self.nodes.index
        missing = [r for r in refs if r not in index]
        if missing:
            self.problems.append(
                f"{where}: way {wid} references missing node(s) {', '.join(missing[:3])}"
            )
            return None
        pts = self.nodes.xy[[index[r] for r in refs]] if refs else np.zeros((0, 2))
        # Drop consecutive duplicates; they carry no geometry and break tangents.
        if len(pts) > 1:
            keep = np.r_[True, np.linalg.norm(np.diff(pts, axis=0), axis=1) > 1e-6]
            pts, refs = pts[keep], [r for r, k in zip(refs, keep, strict=True) if k]
        if len(pts) < 2:
            self.problems.append(f"{where}: way {wid} is degenerate (fewer than 2 distinct points)")
            return None
        return pts, refs


@dataclass(frozen=True, slots=True)
class _Bound:
    """One boundary of a lanelet, oriented in its travel direction; ``reversed`` when
    that is against the way's own node order."""

    way: str
    points: np.ndarray
    refs: list[str]
    reversed: bool


def _lanelet_lanes(
    rel: ET.Element, tags: dict[str, str], ways: _Ways, problems: list[str]
) -> list[RawLane]:
    """The lanes of one lanelet relation: none (not drivable, or a problem recorded in
    ``problems``), one, or two for a ``one_way=no`` lanelet."""
    rid = rel.get("id", "")
    subtype = tags.get("subtype", "")
    if subtype not in DRIVABLE_SUBTYPES:
        return []
    # participant:* tags override the subtype (as in Lanelet2's traffic rules).
    if any(k.startswith("participant:") for k in tags) and tags.get("participant:vehicle") != "yes":
        return []
    where = f"lanelet {rid}"
    bounds = _member_bounds(rel, ways, where, problems)
    if bounds is None:
        return []
    left, right = bounds
    if left.way == right.way:
        problems.append(f"{where}: left and right are the same way {left.way}")
        return []
    oriented = _orient(left, right, tags, where, problems)
    if oriented is None:
        return []
    left, right = oriented
    lline, rline = shapely.LineString(left.points), shapely.LineString(right.points)
    if lline.crosses(rline) or not lline.is_simple or not rline.is_simple:
        problems.append(f"{where}: boundaries cross each other (self-crossing lanelet)")
        return []
    return _raw_lanes(rid, subtype, tags, left, right, ways)


def _member_bounds(
    rel: ET.Element, ways: _Ways, where: str, problems: list[str]
) -> tuple[_Bound, _Bound] | None:
    """The ``left`` and ``right`` members as the file gives them (not yet oriented);
    None when either is missing or broken (every problem of both is recorded)."""
    members = {m.get("role"): m for m in rel.findall("member")}
    got: dict[str, _Bound] = {}
    for role in ("left", "right"):
        m = members.get(role)
        if m is None:
            problems.append(f"{where}: no '{role}' member")
            continue
        ref = m.get("ref", "")
        if m.get("type") != "way" or ref not in ways:
            problems.append(f"{where}: {role} way {ref} missing")
            continue
        coords = ways.coords(ref, where)
        if coords is not None:
            got[role] = _Bound(ref, coords[0], coords[1], False)
    if len(got) < 2:
        return None
    return got["left"], got["right"]


def _orient(
    left: _Bound, right: _Bound, tags: dict[str, str], where: str, problems: list[str]
) -> tuple[_Bound, _Bound] | None:
    """Both bounds running in the travel direction. Bounds may run either way: aligned
    bounds fix the travel direction; opposed ones are oriented the way that puts the left
    bound on the left (as Lanelet2 does). None when no way does (inverted lanelet)."""
    lp, rp = left.points, right.points
    straight = np.linalg.norm(lp[0] - rp[0]) + np.linalg.norm(lp[-1] - rp[-1])
    cross = np.linalg.norm(lp[0] - rp[-1]) + np.linalg.norm(lp[-1] - rp[0])
    options = (
        [(False, False), (True, True)] if straight <= cross else [(False, True), (True, False)]
    )
    for flip_l, flip_r in options:
        lft = lp[::-1] if flip_l else lp
        rgt = rp[::-1] if flip_r else rp
        ring = np.vstack([lft, rgt[::-1]])
        # Shoelace area: walking the left bound forward and the right bound back is
        # clockwise (negative) when the left bound really is on the left.
        xr, yr = ring[:, 0], ring[:, 1]
        area = 0.5 * float(np.dot(xr, np.roll(yr, -1)) - np.dot(yr, np.roll(xr, -1)))
        if area < 0:
            break
    else:
        problems.append(f"{where}: inverted boundaries (left bound lies right of the right bound)")
        return None
    if flip_l and flip_r and tags.get("one_way") != "no":
        # Lanelet2 reads such a lanelet reversed; we do the same but say so.
        problems.append(
            f"{where}: inverted boundaries (left bound lies right of the right bound); "
            "travel direction reversed as Lanelet2 does"
        )
    return (
        _Bound(left.way, lft, left.refs[::-1] if flip_l else left.refs, flip_l),
        _Bound(right.way, rgt, right.refs[::-1] if flip_r else right.refs, flip_r),
    )


def _raw_lanes(
    rid: str, subtype: str, tags: dict[str, str], left: _Bound, right: _Bound, ways: _Ways
) -> list[RawLane]:
    """The lane of an oriented lanelet, with its markings and lane-change permissions,
    and its twin ``"<id>:inv"`` driven the other way when ``one_way=no``."""
    ltags, rtags = ways.tags(left.way), ways.tags(right.way)
    lmark = marking_string(ltags.get("type", ""), ltags.get("subtype", ""))
    rmark = marking_string(rtags.get("type", ""), rtags.get("subtype", ""))
    l_to_left, l_to_right = crossing_allowed(ltags.get("type", ""), ltags.get("subtype", ""), ltags)
    r_to_left, r_to_right = crossing_allowed(rtags.get("type", ""), rtags.get("subtype", ""), rtags)
    # A bound's to_left/to_right are in its way's own direction: swapped where reversed.
    if left.reversed:
        l_to_left, l_to_right = l_to_right, l_to_left
    if right.reversed:
        r_to_left, r_to_right = r_to_right, r_to_left
    turn = tags.get("turn_direction") or None
    lanes = [
        RawLane(
            id=rid,
            left_m=left.points,
            right_m=right.points,
            left_marking=lmark,
            right_marking=rmark,
            change_left=l_to_left,  # leaving leftwards crosses the left bound to its left
            change_right=r_to_right,
            subtype=subtype or "road",
            turn_direction=turn,
            left_way=left.way,
            right_way=right.way,
            start_nodes=(left.refs[0], right.refs[0]),
            end_nodes=(left.refs[-1], right.refs[-1]),
        )
    ]
    if tags.get("one_way") == "no":
        # Driven the other way: the right bound becomes the left one, both reversed.
        lanes.append(
            RawLane(
                id=f"{rid}:inv",
                left_m=right.points[::-1].copy(),
                right_m=left.points[::-1].copy(),
                left_marking=rmark,
                right_marking=lmark,
                change_left=r_to_right,
                change_right=l_to_left,
                subtype=subtype or "road",
                turn_direction=turn,
                left_way=right.way,
                right_way=left.way,
                start_nodes=(right.refs[-1], left.refs[-1]),
                end_nodes=(right.refs[0], left.refs[0]),
            )
        )
    return lanes
