"""Loader for GeoJSON lane maps (``.geojson``); the schema is in ``docs/GEOJSON_LANES.md``."""

from __future__ import annotations

import json
import math
import os

import numpy as np

from mapmatch.errors import MapLoadError
from mapmatch.frame import LocalFrame
from mapmatch.raw import RawLane, RawMap, crossing_allowed

# marking name -> (Lanelet2 type, subtype)
_MARKINGS = {
    "dashed": ("line_thin", "dashed"),
    "solid": ("line_thin", "solid"),
    "solid_solid": ("line_thin", "solid_solid"),
    "dashed_solid": ("line_thin", "dashed_solid"),
    "solid_dashed": ("line_thin", "solid_dashed"),
    "virtual": ("virtual", ""),
    "curbstone": ("curbstone", "high"),
    "road_border": ("road_border", ""),
}


def _offset(center: np.ndarray, half_w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Left/right boundaries at ``half_w`` metres from a centerline (vertex normals)."""
    d = np.gradient(center, axis=0)
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    normal_left = np.column_stack([-d[:, 1], d[:, 0]])
    return center + normal_left * half_w[:, None], center - normal_left * half_w[:, None]


def _describe_json(doc: object) -> str:
    """What a JSON document that is not a lanes FeatureCollection looks like, for the
    refusal: its top-level type, GeoJSON ``type`` or first keys."""
    if isinstance(doc, dict):
        if "type" in doc:
            return f'it is a JSON object with "type": {str(doc["type"])[:40]!r}'
        keys = ", ".join(repr(str(k)[:30]) for k in list(doc)[:5])
        more = ", ..." if len(doc) > 5 else ""
        return f"it is a JSON object with keys {keys}{more}" if doc else "it is an empty object"
    if isinstance(doc, list):
        first = type(doc[0]).__name__ if doc else "nothing"
        return f"it is a JSON array of {len(doc)} items (the first a {first})"
    return f"it is a bare JSON {type(doc).__name__}"


def load_geojson_lanes(path: str, strict: bool = False) -> RawMap:
    """Parse a GeoJSON lanes FeatureCollection into a ``RawMap``."""
    doc, feats = _read_collection(path)
    problems: list[str] = []
    parsed = [f for i, ft in enumerate(feats) if (f := _feature_lines(i, ft, problems))]
    if strict and problems:
        raise MapLoadError(problems, path)
    if not parsed:
        raise MapLoadError(problems or ["no lanes"], path)
    ll = np.vstack([ln for _, _, _, lines in parsed for ln in lines])
    lon_min, lat_min = ll.min(axis=0)
    lon_max, lat_max = ll.max(axis=0)
    frame = LocalFrame.tmerc(round((lat_min + lat_max) / 2, 6), round((lon_min + lon_max) / 2, 6))
    lanes = [_raw_lane(frame, *f, problems) for f in parsed]
    if strict and problems:
        raise MapLoadError(problems, path)
    name = str(doc.get("name") or os.path.splitext(os.path.basename(path))[0])
    return RawMap(
        name=name,
        frame=frame,
        lanes=lanes,
        warnings=problems,
        bounds_deg=(float(lon_min), float(lat_min), float(lon_max), float(lat_max)),
    )


def _read_collection(path: str) -> tuple[dict, list]:
    """The document and its non-empty ``features`` list; ``MapLoadError`` otherwise."""
    if not os.path.exists(path):
        raise MapLoadError("no such file", path)
    if os.path.getsize(path) == 0:
        raise MapLoadError("empty file", path)
    try:
        with open(path, encoding="utf-8") as f:
            doc = json.load(f)
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise MapLoadError(f"not a JSON file ({e})", path) from e
    if not isinstance(doc, dict) or doc.get("type") != "FeatureCollection":
        raise MapLoadError(f"not a GeoJSON FeatureCollection ({_describe_json(doc)})", path)
    feats = doc.get("features")
    if not isinstance(feats, list) or not feats:
        raise MapLoadError("no features", path)
    return doc, feats


def _feature_lines(
    i: int, ft, problems: list[str]
) -> tuple[str, str, dict, list[np.ndarray]] | None:
    """``(where, lane id, properties, [lon, lat] lines)`` of feature ``i`` (one centreline
    with widths, or the left and right boundaries), or None with its problem appended."""
    props = (ft or {}).get("properties") or {}
    geom = (ft or {}).get("geometry") or {}
    lid = props.get("lane_id")
    where = f"feature {i}" + (f" (lane {lid})" if lid is not None else "")
    if lid is None:
        problems.append(f"{where}: missing 'lane_id'")
        return None
    gtype = geom.get("type")
    coords = geom.get("coordinates")
    try:
        if gtype == "LineString":
            lines = [np.asarray(coords, float)[:, :2]]
        elif gtype == "MultiLineString" and len(coords) == 2:
            lines = [np.asarray(c, float)[:, :2] for c in coords]
        else:
            problems.append(
                f"{where}: geometry must be a LineString or a MultiLineString of 2 lines"
            )
            return None
    except (TypeError, ValueError, IndexError):
        problems.append(f"{where}: malformed coordinates")
        return None
    if any(len(ln) < 2 or not np.isfinite(ln).all() for ln in lines):
        problems.append(f"{where}: a line has fewer than 2 finite positions")
        return None
    if any((np.abs(ln[:, 1]) > 90).any() or (np.abs(ln[:, 0]) > 180).any() for ln in lines):
        problems.append(f"{where}: coordinates are not [lon, lat] degrees")
        return None
    if len(lines) == 1:
        w = props.get("width_m")
        w_arr = np.asarray(w if isinstance(w, list) else [w] * len(lines[0]), dtype=object)
        if len(w_arr) != len(lines[0]) or not all(
            isinstance(v, int | float) and math.isfinite(v) and v > 0 for v in w_arr
        ):
            problems.append(
                f"{where}: centerline lanes need 'width_m' > 0 (a number or one per vertex)"
            )
            return None
    return where, str(lid), props, lines


def _raw_lane(
    frame: LocalFrame,
    where: str,
    lid: str,
    props: dict,
    lines: list[np.ndarray],
    problems: list[str],
) -> RawLane:
    """One lane in the map's metres, its markings read (an unknown one is a problem and
    drawn solid)."""
    loc = [np.column_stack(frame.to_local(ln[:, 1], ln[:, 0])) for ln in lines]
    if len(loc) == 1:
        w = props["width_m"]
        half = 0.5 * np.asarray(w if isinstance(w, list) else [w] * len(loc[0]), float)
        left, right = _offset(loc[0], half)
    else:
        left, right = loc
    marks = []
    for side in ("left_marking", "right_marking"):
        m = props.get(side, "dashed" if props.get("road_id") is not None else "solid")
        if m not in _MARKINGS:
            problems.append(f"{where}: unknown {side} {m!r} (one of {', '.join(_MARKINGS)})")
            m = "solid"
        marks.append(_MARKINGS[m])
    (lt, ls), (rt, rs) = marks
    road = props.get("road_id")
    idx = props.get("lane_index")
    succ = props.get("successors")
    return RawLane(
        id=lid,
        left_m=left,
        right_m=right,
        left_marking=f"{lt}:{ls}" if ls else lt,
        right_marking=f"{rt}:{rs}" if rs else rt,
        change_left=crossing_allowed(lt, ls)[0],
        change_right=crossing_allowed(rt, rs)[1],
        subtype="road",
        turn_direction=props.get("turn_direction"),
        road_hint=None if road is None else str(road),
        index_hint=int(idx) if isinstance(idx, int) else None,
        successors_hint=None if succ is None else tuple(str(s) for s in succ),
    )
