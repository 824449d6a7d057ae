"""Geometry description of a road scene, independent of how it was made.

Everything is in one local metric frame, metres: ``x`` and ``y`` span the ground plane,
``z`` is up. For procedurally generated scenes the frame has ``y`` forward along the lane
at the camera and ``x`` to the right; for a stretch of an HD map it is the map's local
frame (``x`` east, ``y`` north), and the camera pose is given in that same frame
(:meth:`model.synth.camera.Camera.from_pose`).

A :class:`Scene` holds

* ``carriageway``: the lane-boundary polylines of the travel direction, ordered left to
  right in the direction of travel. The labels (``left``, ``right``, ``lane_count``) are
  counted from these alone, at the camera's cross-section (see
  :func:`model.synth.labels.lane_labels`). A lane that starts or ends is simply a
  boundary polyline that covers only part of the stretch;
* ``other_boundaries``: painted lines that do not count (opposite carriageway, parking
  bays);
* ``surfaces``: ground polygons (road, shoulders, verges, sidewalks, kerbs, crosswalk
  stripes, arrows), drawn in ``layer`` order;
* ``shadows``: ground polygons that darken whatever ground lies under them;
* ``solids``: objects above the ground (vehicles, buildings, poles, trees) made of boxes
  and billboards, drawn far to near.

Build one from plain arrays with :func:`scene_from_polylines`.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from model.errors import ModelError


class SynthError(ModelError):
    """A synthetic-scene request that cannot be served (bad split, size, geometry)."""


MARKING_KINDS = ("none", "solid", "dashed", "double_solid", "solid_dashed", "dashed_solid")
"""``solid_dashed``: solid on the left, dashed on the right, in the polyline's direction."""

COLORS_BGR = {
    "white": (228, 232, 232),
    "yellow": (40, 180, 225),
    "blue": (190, 120, 40),
}


@dataclass(frozen=True, slots=True)
class Marking:
    """Paint along a boundary.

    ``width_m`` is one stripe's width; double lines are two stripes ``gap_double_m``
    apart (centre to centre). ``dash_m``/``gap_m`` are the painted and empty lengths of a
    dashed stripe, ``phase_m`` shifts the pattern along the polyline. ``wear`` in [0, 1]
    fades the paint towards the asphalt and removes that share of the pieces at random;
    ``contrast`` in (0, 1] blends the paint towards the asphalt (low-contrast paint).
    """

    kind: str = "solid"
    color: str = "white"
    width_m: float = 0.15
    dash_m: float = 3.0
    gap_m: float = 5.0
    phase_m: float = 0.0
    wear: float = 0.0
    gap_double_m: float = 0.3
    contrast: float = 1.0

    def __post_init__(self) -> None:
        if self.kind not in MARKING_KINDS:
            raise SynthError(f"unknown marking kind {self.kind!r}; expected one of {MARKING_KINDS}")
        if self.color not in COLORS_BGR:
            raise SynthError(f"unknown marking colour {self.color!r}")
        if self.dash_m <= 0 or self.gap_m < 0 or self.width_m <= 0:
            raise SynthError("marking dash, gap and width must be positive")


@dataclass(frozen=True, slots=True)
class LaneBoundary:
    """A lane boundary: ``points_m`` (N, 3) polyline in travel direction plus its paint."""

    points_m: np.ndarray
    marking: Marking = field(default_factory=Marking)


@dataclass(frozen=True, slots=True)
class Surface:
    """A ground polygon ``points_m`` (N, 3), filled with ``color_bgr``.

    Ground surfaces are assumed not to hide each other (no crest hides road behind it), so
    they are drawn by ``layer`` (low first) rather than by depth. ``shade`` in [0, 1] is
    how much the polygon's colour varies with the (vectorised) asphalt texture.
    """

    points_m: np.ndarray
    color_bgr: tuple[int, int, int]
    layer: int = 0
    kind: str = "road"


@dataclass(frozen=True, slots=True)
class Box:
    """An upright box: bottom centre ``center_m`` (3,), ``size_m`` = (length along its
    heading, width, height), ``heading_deg`` clockwise from the frame's ``+y`` axis.

    ``color_bgr`` is the base colour; faces are shaded by the sun in the renderer.
    ``top_color_bgr`` optionally overrides the top face (roofs), ``window_bands`` draws
    that many dark horizontal bands on the side faces (building floors, car windows).
    """

    center_m: np.ndarray
    size_m: tuple[float, float, float]
    heading_deg: float
    color_bgr: tuple[int, int, int]
    top_color_bgr: tuple[int, int, int] | None = None
    window_bands: int = 0
    window_color_bgr: tuple[int, int, int] = (60, 50, 45)


@dataclass(frozen=True, slots=True)
class Billboard:
    """A disc of radius ``radius_m`` centred at ``center_m`` (3,), always facing the
    camera (tree canopies, bushes, signs)."""

    center_m: np.ndarray
    radius_m: float
    color_bgr: tuple[int, int, int]


@dataclass(frozen=True, slots=True)
class Solid:
    """An object made of parts drawn in the given order (e.g. car body, then cabin).

    Solids are sorted far to near by the distance of ``anchor_m`` (3,) from the camera.
    """

    anchor_m: np.ndarray
    parts: tuple[Box | Billboard, ...]
    kind: str = "object"


@dataclass(frozen=True, slots=True)
class Shadow:
    """A ground polygon ``points_m`` (N, 3) that multiplies the ground below by
    ``1 - strength``."""

    points_m: np.ndarray
    strength: float = 0.5


@dataclass(frozen=True, slots=True)
class LaneArea:
    """The ground of one lane of the carriageway, ``index`` counted from the left (0-based)
    in the direction of travel: a polygon ``points_m`` (N, 3). Used only for the dense
    lane map (``<frame>.lanes.png``), never drawn into the image."""

    points_m: np.ndarray
    index: int


@dataclass(frozen=True, slots=True)
class Scene:
    """Geometry of one road scene (see module docstring).

    ``labels_known`` False marks scenes where the ego lane cannot be told (an
    intersection without markings); ``unknown_zones_m`` lists (start, end) arc lengths
    along the first carriageway boundary where that is the case.
    ``ground_color_bgr`` fills the ground beyond the modelled geometry up to the horizon.
    ``lanes``: the carriageway's lane areas, for the dense lane map only.
    """

    carriageway: tuple[LaneBoundary, ...]
    other_boundaries: tuple[LaneBoundary, ...] = ()
    surfaces: tuple[Surface, ...] = ()
    shadows: tuple[Shadow, ...] = ()
    solids: tuple[Solid, ...] = ()
    labels_known: bool = True
    unknown_zones_m: tuple[tuple[float, float], ...] = ()
    ground_color_bgr: tuple[int, int, int] = (90, 110, 100)
    asphalt_color_bgr: tuple[int, int, int] = (88, 88, 90)
    lanes: tuple[LaneArea, ...] = ()


@dataclass(frozen=True, slots=True)
class RoadStretch:
    """A carriageway of a real HD map around a camera pose, as plain arrays.

    Produced outside ``model`` (``service/datagen/stretches.py`` reads the map through
    ``mapmatch``; ``model`` never imports it) and turned into a :class:`Scene` plus a
    camera by :func:`model.synth.dataset.sample_map_setup`. All in the map's local metric
    frame (``x`` east, ``y`` north, metres).

    ``boundaries_m``: the travel direction's lane boundaries (N_i, 2) or (N_i, 3), left to
    right, each running in the direction of travel (``lane_count + 1`` at the pose; a lane
    that starts or ends is a boundary covering part of the stretch). ``markings``: a kind
    of :data:`MARKING_KINDS` per boundary (from the map's line types). ``position_m``
    (2,): the ego lane's centreline point at the pose; ``heading_deg``: the lane direction
    there, clockwise from north; ``ego_lane``: the ego lane from the left (0-based) and
    ``lane_count`` the map's lane count there; ``lane_id`` the map's lane id;
    ``lat_deg``/``lon_deg`` of ``position_m``. ``other_boundaries_m``: painted lines
    that do not count (the opposite carriageway), with ``other_markings``.
    """

    boundaries_m: tuple[np.ndarray, ...]
    markings: tuple[str, ...]
    position_m: np.ndarray
    heading_deg: float
    ego_lane: int
    lane_count: int
    lane_id: str = ""
    lat_deg: float = float("nan")
    lon_deg: float = float("nan")
    map_name: str = ""
    other_boundaries_m: tuple[np.ndarray, ...] = ()
    other_markings: tuple[str, ...] = ()


def as_points3(points: np.ndarray, z_m: float = 0.0) -> np.ndarray:
    """(N, 2) or (N, 3) array-like to float64 (N, 3); missing heights become ``z_m``."""
    p = np.asarray(points, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] not in (2, 3) or p.shape[0] < 2:
        raise SynthError(f"a polyline must be (N, 2) or (N, 3) with N >= 2, got {p.shape}")
    if p.shape[1] == 2:
        p = np.concatenate([p, np.full((p.shape[0], 1), z_m)], axis=1)
    if not np.all(np.isfinite(p)):
        raise SynthError("polyline has non-finite coordinates")
    return p


def strip_polygon(left_m: np.ndarray, right_m: np.ndarray) -> np.ndarray:
    """Polygon (N+M, 3) of the ground between two polylines running the same way."""
    return np.concatenate([as_points3(left_m), as_points3(right_m)[::-1]], axis=0)


def scene_from_polylines(
    boundaries_m: list[np.ndarray],
    markings: list[str | Marking] | None = None,
    *,
    shoulder_m: float = 0.5,
    verge_m: float = 8.0,
    asphalt_color_bgr: tuple[int, int, int] = (88, 88, 90),
    ground_color_bgr: tuple[int, int, int] = (80, 120, 95),
    solids: tuple[Solid, ...] = (),
    other_boundaries: tuple[LaneBoundary, ...] = (),
) -> Scene:
    """Scene of one carriageway from its lane boundaries (e.g. a stretch of an HD map).

    ``boundaries_m``: lane-boundary polylines (N_i, 2) or (N_i, 3) in a local metric frame,
    ordered left to right in the direction of travel (``lane_count + 1`` of them), each
    running in the direction of travel. ``markings``: a kind from :data:`MARKING_KINDS`
    or a :class:`Marking` per boundary (default: solid edges, dashed between lanes).
    A road surface is laid between the outermost boundaries (widened by ``shoulder_m``)
    and a grass verge of ``verge_m`` on each side; each pair of neighbouring boundaries
    bounds one lane area (for the dense lane map).

    Example::

        left = np.array([[0, 0], [0, 100]]); mid = left + [3.5, 0]; right = left + [7, 0]
        scene = scene_from_polylines([left, mid, right], ["solid", "dashed", "solid"])
    """
    if len(boundaries_m) < 2:
        raise SynthError("a carriageway needs at least two boundaries")
    pts = [as_points3(b) for b in boundaries_m]
    if markings is None:
        markings = ["solid"] + ["dashed"] * (len(pts) - 2) + ["solid"]
    if len(markings) != len(pts):
        raise SynthError(f"{len(pts)} boundaries but {len(markings)} markings")
    bounds = tuple(
        LaneBoundary(p, m if isinstance(m, Marking) else Marking(kind=m))
        for p, m in zip(pts, markings, strict=True)
    )
    left, right = pts[0], pts[-1]
    left_s = offset_polyline(left, shoulder_m)
    right_s = offset_polyline(right, -shoulder_m)
    surfaces = (
        Surface(
            strip_polygon(offset_polyline(left_s, verge_m), left_s), ground_color_bgr, 0, "verge"
        ),
        Surface(
            strip_polygon(right_s, offset_polyline(right_s, -verge_m)), ground_color_bgr, 0, "verge"
        ),
        Surface(strip_polygon(left_s, right_s), asphalt_color_bgr, 2, "road"),
    )
    lanes = tuple(
        LaneArea(strip_polygon(a, b), i)
        for i, (a, b) in enumerate(zip(pts[:-1], pts[1:], strict=True))
    )
    return Scene(
        carriageway=bounds,
        other_boundaries=other_boundaries,
        surfaces=surfaces,
        solids=solids,
        asphalt_color_bgr=asphalt_color_bgr,
        ground_color_bgr=ground_color_bgr,
        lanes=lanes,
    )


def polyline_normals(points_m: np.ndarray) -> np.ndarray:
    """Unit left-hand normals (N, 2) in the ground plane (direction of travel rotated
    90 degrees anticlockwise seen from above), averaged at interior vertices."""
    p = np.asarray(points_m, dtype=np.float64)[:, :2]
    d = np.diff(p, axis=0)
    d /= np.maximum(np.linalg.norm(d, axis=1, keepdims=True), 1e-12)
    t = np.concatenate([d[:1], d[:-1] + d[1:], d[-1:]], axis=0)
    t /= np.maximum(np.linalg.norm(t, axis=1, keepdims=True), 1e-12)
    return np.stack([-t[:, 1], t[:, 0]], axis=1)


def offset_polyline(points_m: np.ndarray, offset_m: float | np.ndarray) -> np.ndarray:
    """Polyline shifted sideways by ``offset_m`` (> 0: to the left of travel), (N, 3).

    Vertices move along :func:`polyline_normals` (no mitre: a corner's segments come a
    little closer than ``offset_m``, which the renderer's gentle curves never show);
    ``mapmatch.polyline.offset_polyline`` is the map side's mitred twin."""
    p = as_points3(points_m)
    n = polyline_normals(p)
    out = p.copy()
    out[:, :2] += n * np.asarray(offset_m, dtype=np.float64).reshape(-1, 1)
    return out


def arc_length(points_m: np.ndarray) -> np.ndarray:
    """Cumulative ground-plane arc length (N,) of a polyline, metres, starting at 0."""
    p = np.asarray(points_m, dtype=np.float64)[:, :2]
    return np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(p, axis=0), axis=1))])


def section_crossings(
    points_m: np.ndarray, origin_m: np.ndarray, direction: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Where a polyline (N, 2|3) crosses, running forward, the ground line through
    ``origin_m`` (2,) square to the unit direction ``direction`` (2,).

    Returns ``(lateral_m, seg, t)``, each (K,): the crossing's position along that line
    (m, > 0 left of ``direction``), the segment it lies on and the fraction along it (the
    crossing is ``p[seg] + t * (p[seg + 1] - p[seg])``). A segment counts when it starts
    on or behind the line and ends ahead of it, so a boundary running backwards does not.
    ``mapmatch.polyline.lateral_offsets_m`` is the map side's twin."""
    p = np.asarray(points_m, dtype=np.float64)
    d = np.asarray(direction, dtype=np.float64)
    rel = p[:, :2] - origin_m
    along = rel @ d
    lat = rel @ np.array([-d[1], d[0]])
    s0, s1 = along[:-1], along[1:]
    seg = np.nonzero((s0 <= 0) & (s1 > 0))[0]
    t = -s0[seg] / (s1[seg] - s0[seg])
    return lat[seg] + t * (lat[seg + 1] - lat[seg]), seg, t
