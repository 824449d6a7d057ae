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

    # --- nodes -------------------------------------------------------------------------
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
    node_index = {nid: i for i, nid in enumerate(node_ids)}

    # --- ways --------------------------------------------------------------------------
    ways: dict[str, tuple[list[str], dict[str, str]]] = {}
    for w in root.iter("way"):
        ways[w.get("id", "")] = ([nd.get("ref", "") for nd in w.findall("nd")], _tags(w))

    def way_coords(wid: str, where: str) -> tuple[np.ndarray, list[str]] | None:
        refs, _ = ways[wid]
        missing = [r for r in refs if r not in node_index]
        if missing:
            problems.append(
                f"{where}: way {wid} references missing node(s) {', '.join(missing[:3])}"
            )
            return None
        pts = xy[[node_index[r] for r in refs]] if refs else np.zeros((0, 2))
        # Drop consecutive duplicates; they carry no geometry and break tangents.
        if len(pts) > 1:
            keep = np.r_[True, np.linalg.norm(np.diff(pts, axis=0), axis=1) > 1e-6]
            pts, refs = pts[keep], [r for r, k in zip(refs, keep, strict=True) if k]
        if len(pts) < 2:
            problems.append(f"{where}: way {wid} is degenerate (fewer than 2 distinct points)")
            return None
        return pts, refs

    # --- lanelets ----------------------------------------------------------------------
    lanes: list[RawLane] = []
    n_lanelets = 0
    for rel in root.iter("relation"):
        tags = _tags(rel)
        if tags.get("type") != "lanelet":
            continue
        n_lanelets += 1
        rid = rel.get("id", "")
        subtype = tags.get("subtype", "")
        if subtype not in DRIVABLE_SUBTYPES:
            continue
        # participant:* tags override the subtype (as in Lanelet2's traffic rules).
        if (
            any(k.startswith("participant:") for k in tags)
            and tags.get("participant:vehicle") != "yes"
        ):
            continue
        where = f"lanelet {rid}"
        members = {m.get("role"): m for m in rel.findall("member")}
        bad = False
        bounds = {}
        for role in ("left", "right"):
            m = members.get(role)
            if m is None:
                problems.append(f"{where}: no '{role}' member")
                bad = True
                continue
            ref = m.get("ref", "")
            if m.get("type") != "way" or ref not in ways:
                problems.append(f"{where}: {role} way {ref} missing")
                bad = True
                continue
            got = way_coords(ref, where)
            if got is None:
                bad = True
                continue
            bounds[role] = (ref, *got)
        if bad:
            continue
        lw, left, lrefs = bounds["left"]
        rw, right, rrefs = bounds["right"]
        if lw == rw:
            problems.append(f"{where}: left and right are the same way {lw}")
            continue
        # Bounds may run either way. Aligned bounds fix the travel direction; opposed ones
        # are oriented the way that puts the left bound on the left (as Lanelet2 does).
        straight = np.linalg.norm(left[0] - right[0]) + np.linalg.norm(left[-1] - right[-1])
        cross = np.linalg.norm(left[0] - right[-1]) + np.linalg.norm(left[-1] - right[0])
        left_same = right_same = True
        options = (
            [(False, False), (True, True)] if straight <= cross else [(False, True), (True, False)]
        )
        chosen = None
        for flip_l, flip_r in options:
            lft = left[::-1] if flip_l else left
            rgt = right[::-1] if flip_r else right
            ring = np.vstack([lft, rgt[::-1]])
            # Shoelace area: walking the left bound forward and the right bound back is
            # clockwise (negative) when the left bound really is on the left.
            xr, yr = ring[:, 0], ring[:, 1]
            area = 0.5 * float(np.dot(xr, np.roll(yr, -1)) - np.dot(yr, np.roll(xr, -1)))
            if area < 0:
                chosen = (flip_l, flip_r, lft, rgt, ring)
                break
        if chosen is None:
            problems.append(
                f"{where}: inverted boundaries (left bound lies right of the right bound)"
            )
            continue
        flip_l, flip_r, left, right, ring = chosen
        if flip_l and flip_r and tags.get("one_way") != "no":
            # Lanelet2 reads such a lanelet reversed; we do the same but say so.
            problems.append(
                f"{where}: inverted boundaries (left bound lies right of the right bound); "
                "travel direction reversed as Lanelet2 does"
            )
        left_same, right_same = not flip_l, not flip_r
        if flip_l:
            lrefs = lrefs[::-1]
        if flip_r:
            rrefs = rrefs[::-1]
        lline, rline = shapely.LineString(left), shapely.LineString(right)
        if lline.crosses(rline) or not lline.is_simple or not rline.is_simple:
            problems.append(f"{where}: boundaries cross each other (self-crossing lanelet)")
            continue
        ltags, rtags = ways[lw][1], ways[rw][1]
        lmark = marking_string(ltags.get("type", ""), ltags.get("subtype", ""))
        rmark = marking_string(rtags.get("type", ""), rtags.get("subtype", ""))
        l_to_left, l_to_right = crossing_allowed(
            ltags.get("type", ""), ltags.get("subtype", ""), ltags
        )
        r_to_left, r_to_right = crossing_allowed(
            rtags.get("type", ""), rtags.get("subtype", ""), rtags
        )
        # The left bound runs in the travel direction: leaving leftwards crosses it to_left.
        change_left = l_to_left if left_same else l_to_right
        change_right = r_to_right if right_same else r_to_left
        turn = tags.get("turn_direction") or None
        lanes.append(
            RawLane(
                id=rid,
                left_m=left,
                right_m=right,
                left_marking=lmark,
                right_marking=rmark,
                change_left=change_left,
                change_right=change_right,
                subtype=subtype or "road",
                turn_direction=turn,
                left_way=lw,
                right_way=rw,
                start_nodes=(lrefs[0], rrefs[0]),
                end_nodes=(lrefs[-1], rrefs[-1]),
            )
        )
        if tags.get("one_way") == "no":
            # Driven the other way: the right bound becomes the left one, both reversed.
            lanes.append(
                RawLane(
                    id=f"{rid}:inv",
                    left_m=right[::-1].copy(),
                    right_m=left[::-1].copy(),
                    left_marking=rmark,
                    right_marking=lmark,
                    change_left=(r_to_right if right_same else r_to_left),
                    change_right=(l_to_left if left_same else l_to_right),
                    subtype=subtype or "road",
                    turn_direction=turn,
                    left_way=rw,
                    right_way=lw,
                    start_nodes=(rrefs[-1], lrefs[-1]),
                    end_nodes=(rrefs[0], lrefs[0]),
                )
            )
    if n_lanelets == 0:
        raise MapLoadError("no lanelet relations: not a Lanelet2 map", path)
    if strict and problems:
        raise MapLoadError(problems, path)
    if not lanes:
        raise MapLoadError(problems or ["no drivable lanelets (road, highway, ...)"], path)
    if problems:
        log.warning(
            "%s: %d problems (see HDMap.warnings), first: %s", path, len(problems), problems[0]
        )
    lat_arr, lon_arr = frame.to_wgs84(xy[:, 0], xy[:, 1])
    bounds = (
        float(np.min(lon_arr)),
        float(np.min(lat_arr)),
        float(np.max(lon_arr)),
        float(np.max(lat_arr)),
    )
    name = os.path.splitext(os.path.basename(path))[0]
    return RawMap(
        name=name, frame=frame, lanes=lanes, warnings=warnings + problems, bounds_deg=bounds
    )
