"""The loaders' common output: lanes as boundary polylines in local metres, before the graph.

Every loader (Lanelet2 OSM, GeoJSON, OpenDRIVE, OSM lanes) produces ``RawMap``; ``lanegraph`` turns it into lanes
with centerlines, widths, neighbours and successors.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from mapmatch.frame import LocalFrame

#: (type, subtype) -> which crossings of the line are allowed for vehicles, relative to the
#: line's own direction: "both", "to_left" (from its right side to its left), "to_right",
#: "none". Follows Lanelet2's vehicle rules, except that ``virtual`` is passable (a
#: virtual line is no marking at all; Lanelet2 only treats it passable towards areas).
_CHANGE_BY_MARKING: dict[tuple[str, str], str] = {
    ("line_thin", "dashed"): "both",
    ("line_thick", "dashed"): "both",
    ("line_thin", "dashed_solid"): "to_right",
    ("line_thick", "dashed_solid"): "to_right",
    ("line_thin", "solid_dashed"): "to_left",
    ("line_thick", "solid_dashed"): "to_left",
}


def crossing_allowed(
    type_: str, subtype: str, tags: dict[str, str] | None = None
) -> tuple[bool, bool]:
    """(to_left, to_right) crossings of a boundary line allowed, relative to the line direction.

    Explicit ``lane_change``/``lane_change:left``/``lane_change:right`` tags (yes/no) override
    the marking, as in Lanelet2.
    """
    tags = tags or {}
    if "lane_change" in tags:
        ok = tags["lane_change"] == "yes"
        return ok, ok
    if "lane_change:left" in tags or "lane_change:right" in tags:
        return tags.get("lane_change:left") == "yes", tags.get("lane_change:right") == "yes"
    if type_ == "virtual":
        return True, True
    kind = _CHANGE_BY_MARKING.get((type_, subtype), "none")
    return kind in ("both", "to_left"), kind in ("both", "to_right")


def marking_string(type_: str, subtype: str) -> str:
    return f"{type_}:{subtype}" if subtype else type_


@dataclass(slots=True)
class RawLane:
    """One directional lane as loaded.

    ``left_m``/``right_m``: ``(N, 2)`` boundaries in local metres, oriented in the travel
    direction. ``left_way``/``right_way``: ids of the boundary ways when the format has
    shared ways (Lanelet2), used to find neighbours; ``left_same_dir``: whether the way runs
    in the travel direction. ``change_left``/``change_right``: crossing that boundary towards
    the outside of this lane is allowed by its marking.
    """

    id: str
    left_m: np.ndarray
    right_m: np.ndarray
    left_marking: str
    right_marking: str
    change_left: bool
    change_right: bool
    subtype: str = "road"
    turn_direction: str | None = None
    left_way: str | None = None
    right_way: str | None = None
    start_nodes: tuple[str, str] | None = None
    end_nodes: tuple[str, str] | None = None
    road_hint: str | None = None
    index_hint: int | None = None
    successors_hint: tuple[str, ...] | None = None
    #: ``(N, 2)`` centerline in travel direction when the format defines it (OpenDRIVE:
    #: the mid-line at equal s; OSM lanes: the offset way); None: Lanelet2's construction.
    centerline_m: np.ndarray | None = None
    #: ``(N,)`` width at each ``centerline_m`` point (only with ``centerline_m``).
    width_m: np.ndarray | None = None


@dataclass(slots=True)
class RawMap:
    name: str
    frame: LocalFrame
    lanes: list[RawLane]
    warnings: list[str] = field(default_factory=list)
    bounds_deg: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)
    #: "surveyed" (lane geometry drawn in the map) or "approximate" (synthesised lanes).
    precision: str = "surveyed"
    #: The format it was read as: a name of ``mapmatch.loading.SUPPORTED_FORMATS``, set by
    #: the dispatcher that chose the loader ("" for a RawMap built otherwise).
    format: str = ""
