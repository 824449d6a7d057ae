"""Stretches of real HD maps as training scenes: the map side of issue 10.

``model`` draws a synthetic frame from a :class:`~model.synth.scene.RoadStretch` (plain
arrays: the carriageway's lane boundaries around a pose, their marking kinds, the ego
lane and the lane count); ``model`` never imports ``mapmatch``, so the stretches are cut
here, where the two meet.

* :data:`TRAINING_MAPS` / :data:`EVAL_MAPS`: which map files train and which only evaluate.
* :func:`sample_stretches`: random poses on a map's lanes, kept only where the lane count
  is well defined (see its docstring for every test a pose must pass).
* :func:`build_stretch_bank`, :func:`save_bank`, :func:`load_bank`, :func:`cached_bank`:
  build stretches over many maps once, deterministically for a seed, and keep them in one
  pickle-free ``.npz``.
* :func:`carriageway_polylines` and its helpers (:class:`Centerline`,
  :func:`clip_polyline`, :func:`marking_kind`, :func:`straightest`) are the one home of
  "follow a carriageway's lanes along the lane graph"; the drive simulator
  (:mod:`service.batch.simulate`) uses them too.

Everything is in the map's local metric frame (x east, y north, metres); headings are
degrees clockwise from north.
"""

from __future__ import annotations

import hashlib
import logging
import math
import os
import time
import zlib
from collections import Counter
from collections.abc import Iterable, Sequence
from dataclasses import replace
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:  # model.synth pulls in the renderer; import it only where used
    from model.synth.scene import RoadStretch

log = logging.getLogger(__name__)

# --------------------------------------------------------------------------------------
# which maps train, which evaluate

#: Root of the third-party maps (``../shared/data/maps`` beside the repository);
#: ``LANENAV_MAPS_DIR`` points elsewhere. Map names are paths relative to it.
MAPS_ROOT = Path(
    os.environ.get("LANENAV_MAPS_DIR")
    or Path(__file__).resolve().parents[1].parent / "shared" / "data" / "maps"
)

#: (folder under MAPS_ROOT, file pattern) of the maps that may train. OpenDRIVE
#: (``("opendrive", "*.xodr")``) joins once ``mapmatch`` loads it (``mapmatch.load_map``).
TRAINING_MAP_GLOBS: tuple[tuple[str, str], ...] = (("lanelet2", "*.osm"),)

#: Reserved for evaluation: NEVER use these maps (or byte-identical copies of them) for
#: training, or the held-out map scenes measure memorised roads. DESIGN.md names them.
#: ``DR_LaneChange_ET0`` and ``ET1`` are one file under two names.
RESERVED_FOR_EVAL: tuple[str, ...] = (
    "lanelet2/fzi_lanelet2/mapping_example.osm",
    "lanelet2/interaction/maps/DR_LaneChange_ET0.osm",
    "lanelet2/interaction/maps/DR_LaneChange_ET1.osm",
)


def _sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def map_name(path: str | os.PathLike, root: Path | None = None) -> str:
    """A map's name: its path relative to ``root`` (default :data:`MAPS_ROOT`), else its
    file name."""
    p = Path(path).resolve()
    try:
        return p.relative_to(Path(root or MAPS_ROOT).resolve()).as_posix()
    except ValueError:
        return p.name


def eval_maps(root: Path | None = None) -> tuple[Path, ...]:
    """The reserved evaluation maps that exist under ``root``."""
    root = Path(root or MAPS_ROOT)
    return tuple(root / n for n in RESERVED_FOR_EVAL if (root / n).is_file())


def training_maps(root: Path | None = None) -> tuple[Path, ...]:
    """Every map matching :data:`TRAINING_MAP_GLOBS` under ``root`` except the reserved
    evaluation maps, by name and by content (a renamed copy is still held out), and
    only the first of byte-identical files (INTERACTION ships ``DR_Merging_TR0`` and
    ``TR1`` as one file; two copies would weigh that road twice). Sorted, so that a seed
    gives the same bank on every machine. Empty when ``root`` is absent."""
    root = Path(root or MAPS_ROOT)
    reserved = eval_maps(root)
    found = [
        p
        for folder, pattern in TRAINING_MAP_GLOBS
        for p in sorted((root / folder).rglob(pattern))
        if p.is_file() and map_name(p, root) not in RESERVED_FOR_EVAL
    ]
    # Only files of equal size can be equal: hash just those.
    sizes = Counter(p.stat().st_size for p in (*reserved, *found))

    def content(p: Path) -> str:
        size = p.stat().st_size
        return _sha256(p) if sizes[size] > 1 else f"size:{size}"

    seen = {content(p): "reserved" for p in reserved}
    out = []
    for p in found:
        h = content(p)
        if seen.get(h) == "reserved":
            log.warning("%s is a copy of a reserved evaluation map; not for training", p)
        elif h in seen:
            log.info("%s is a copy of %s; using that one", p, seen[h])
        else:
            seen[h] = map_name(p, root)
            out.append(p)
    return tuple(out)


# Reserved for evaluation, never for training: EVAL_MAPS (RESERVED_FOR_EVAL above).
# Everything else under the lanelet2 folder trains: TRAINING_MAPS (training_maps()).
# Both are read from disk on first use, not at import (simulate.py and the command line
# import this module): see __getattr__.
EVAL_MAPS: tuple[Path, ...]
TRAINING_MAPS: tuple[Path, ...]
_MAP_LISTS: dict[str, tuple[Path, ...]] = {}


def __getattr__(name: str) -> tuple[Path, ...]:
    if name in ("EVAL_MAPS", "TRAINING_MAPS"):
        if name not in _MAP_LISTS:
            _MAP_LISTS[name] = eval_maps() if name == "EVAL_MAPS" else training_maps()
        return _MAP_LISTS[name]
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def load_map(path: str | os.PathLike) -> Any:
    """Load a map with ``mapmatch``'s format-dispatching loader (``mapmatch.load_map``
    once it exists, for OpenDRIVE and OSM PBF; ``HDMap.load`` for Lanelet2/GeoJSON)."""
    import mapmatch

    loader = getattr(mapmatch, "load_map", None) or mapmatch.HDMap.load
    return loader(path)


# --------------------------------------------------------------------------------------
# following a carriageway along the lane graph


class Centerline:
    """A polyline (N, 2) with arc length: points and directions by station, projection."""

    def __init__(self, pts: np.ndarray) -> None:
        self.p = np.asarray(pts, dtype=np.float64)
        d = np.linalg.norm(np.diff(self.p, axis=0), axis=1)
        self.s = np.concatenate([[0.0], np.cumsum(d)])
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


def clip_polyline(poly: np.ndarray, s0: float, s1: float) -> np.ndarray:
    """Part of a polyline between arc lengths ``s0`` and ``s1``, cut exactly there (within
    the polyline; at least 2 points). Map boundaries can be a few vertices hundreds of
    metres apart, so keeping whole segments would not clip at all."""
    p = np.asarray(poly, dtype=np.float64)
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(p, axis=0), axis=1))])
    a, b = max(float(s0), 0.0), min(float(s1), float(s[-1]))
    if b - a < 1e-6:  # the range misses the polyline: its nearest segment
        k = int(np.clip(np.searchsorted(s, a), 1, len(p) - 1))
        return p[k - 1 : k + 1]
    inner = (s > a) & (s < b)
    ends = [np.array([np.interp(v, s, p[:, j]) for j in range(p.shape[1])]) for v in (a, b)]
    return np.vstack([ends[0], p[inner], ends[1]])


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


# --------------------------------------------------------------------------------------
# sampling stretches

#: Narrower than any drivable lane at the pose: a taper where a lane starts or ends, whose
#: count a camera cannot tell.
MIN_LANE_WIDTH_M = 2.0
#: Wider than any lane: a mis-drawn lanelet or a paved area mapped as one lane. A single
#: circulating lane of a German roundabout is up to ~8.5 m (DR_DEU_Roundabout_OF); the
#: INTERACTION US roundabouts map 12-18 m wide paved rings as one lanelet.
MAX_LANE_WIDTH_M = 9.0
#: Farthest the opposite carriageway's nearest lane centre may lie from the pose.
OPPOSITE_RADIUS_M = 15.0


def _lane_labels():
    # The lead may move the geometric labels to model/synth/labels.py.
    try:
        from model.synth.labels import lane_labels
    except ImportError:
        from model.synth.render import lane_labels
    return lane_labels


def lateral_offsets_m(
    polylines: Iterable[np.ndarray], point_m: np.ndarray, heading_deg: float
) -> np.ndarray:
    """Where each polyline crosses the cross-section through ``point_m`` (2,) square to
    ``heading_deg``: the signed distance (m, > 0 right of travel) of the crossing nearest
    the point, NaN for a polyline that does not cross it. Left-to-right boundaries give
    increasing offsets."""
    h = math.radians(heading_deg)
    fwd = np.array([math.sin(h), math.cos(h)])
    right = np.array([math.cos(h), -math.sin(h)])
    q = np.asarray(point_m, dtype=np.float64)[:2]
    out = []
    for b in polylines:
        rel = np.asarray(b, dtype=np.float64)[:, :2] - q
        along, lat = rel @ fwd, rel @ right
        i = np.flatnonzero((along[:-1] <= 0) != (along[1:] <= 0))
        if len(i) == 0:
            out.append(math.nan)
            continue
        t = along[i] / (along[i] - along[i + 1])
        cross = lat[i] + t * (lat[i + 1] - lat[i])
        out.append(float(cross[np.argmin(np.abs(cross))]))
    return np.array(out)


def _labels_agree(bounds, marks, position_m, heading_deg, ego_lane, lane_count) -> bool:
    from model.synth.camera import Camera
    from model.synth.scene import scene_from_polylines

    scene = scene_from_polylines(list(bounds), list(marks))
    cam = Camera.from_pose(
        np.array([position_m[0], position_m[1], 1.5]), heading_deg, 0.0, 0.0, 60.0, (64, 48)
    )
    g = _lane_labels()(scene, cam)
    return (g["left"], g["right"]) == (ego_lane, lane_count - 1 - ego_lane)


def _opposite(lanes: LaneCache, m, ids, pos, heading, bounds, ahead_m, behind_m):
    """The boundaries of the opposite carriageway ``m`` (matched at the pose with the
    reverse heading) beside the pose; empty when there is none within
    :data:`OPPOSITE_RADIUS_M` or it is not cleanly to one side of ours."""
    if m is None or any(lane.id in ids for lane in m.lanes):
        return [], []
    near = lanes.centerline(m.lanes[m.nearest_lane_index].id)
    foot, _ = near.at(near.project(pos))
    if np.linalg.norm(foot - pos) > OPPOSITE_RADIUS_M:
        return [], []
    # its travel direction is our reverse: what lies ahead of us is behind it
    ob, om = carriageway_polylines(
        lanes.hdmap,
        [lane.id for lane in m.lanes],
        pos,
        ahead_m=behind_m,
        behind_m=ahead_m,
        lanes=lanes,
    )
    ours = lateral_offsets_m([bounds[0], bounds[-1]], pos, heading)
    theirs = lateral_offsets_m(ob, pos, heading)
    if not np.all(np.isfinite(theirs)):
        return [], []  # not beside the pose all across
    keep = np.abs(theirs - ours[0]) > 0.3  # a shared centre line is painted once, as ours
    if not (np.all(theirs[keep] < ours[0]) or np.all(theirs[keep] > ours[1])):
        return [], []
    return [b for b, k in zip(ob, keep, strict=True) if k], [
        mk for mk, k in zip(om, keep, strict=True) if k
    ]


def sample_stretches(
    hdmap: Any,
    count: int,
    rng: np.random.Generator,
    *,
    ahead_m: float = 150.0,
    behind_m: float = 10.0,
    opposite: bool = True,
    marked_divisions: bool = True,
    name: str | None = None,
    max_tries: int | None = None,
) -> list[RoadStretch]:
    """Up to ``count`` stretches of ``hdmap`` at random poses where the lane count is well
    defined (fewer when the map has too few such poses within ``max_tries`` draws,
    default ``20 * count + 100``).

    A pose is a random lane (weighted by length) and a uniform station on its centreline;
    position and heading are the centreline's there. It is kept only if

    1. ``hdmap.match`` at the pose with the lane's heading finds a carriageway whose
       left-to-right cross-section holds the lane (else a junction overlap: another
       lane's area wins), and the fix falls in that lane (``nearest_lane_index``);
    2. the ``lane_count + 1`` boundaries (each lane followed ``ahead_m`` ahead and
       ``behind_m`` behind, :func:`carriageway_polylines`) cross the line square to the
       heading at the pose left to right, every lane :data:`MIN_LANE_WIDTH_M` to
       :data:`MAX_LANE_WIDTH_M` wide there;
    3. with ``marked_divisions``, every line between two lanes is painted (not ``none``:
       a virtual line or a kerb inside the carriageway): nothing in the image would
       divide the lanes, so the label could not be learnt from it;
    4. the model's own geometric labels for a camera at the pose on that scene
       (``lane_labels`` on ``scene_from_polylines``) equal the map's
       ``(ego_lane, lane_count - 1 - ego_lane)``, so training never sees a label that
       its geometry contradicts.

    ``opposite``: add the opposite carriageway's lines (matched at the pose with the
    reverse heading, within :data:`OPPOSITE_RADIUS_M`, wholly to one side) as
    ``other_boundaries_m``.
    ``name``: the stretches' ``map_name`` (default ``hdmap.name``). Logs the share of
    rejected poses and why.
    """
    if count < 0:
        raise ValueError(f"count must be >= 0, got {count}")
    from mapmatch import GnssFix

    name = hdmap.name if name is None else name
    lanes = LaneCache(hdmap)
    ids = list(hdmap.lane_ids)
    lines = [lanes.centerline(i) for i in ids]
    lengths = np.array([c.length for c in lines])
    if count == 0 or not ids or lengths.sum() <= 0:
        return []
    prob = lengths / lengths.sum()
    tries = 20 * count + 100 if max_tries is None else int(max_tries)
    out: list[RoadStretch] = []
    why: Counter[str] = Counter()
    drawn = 0
    while len(out) < count and drawn < tries:
        # Draw and match in batches: one vectorised match per batch, same result as single.
        n = min(max(2 * (count - len(out)), 16), tries - drawn)
        lane_k = rng.choice(len(ids), size=n, p=prob)
        u = rng.random(n)
        drawn += n
        poses = [lines[k].at(float(ui) * lines[k].length) for k, ui in zip(lane_k, u, strict=True)]
        fixes, back = [], []
        for pos, h in poses:
            lat, lon = hdmap.to_wgs84(float(pos[0]), float(pos[1]))
            fixes.append(GnssFix(lat, lon, heading_deg=h, accuracy_m=0.5))
            back.append(GnssFix(lat, lon, heading_deg=(h + 180.0) % 360.0, accuracy_m=3.0))
        matches = hdmap.match_batch(fixes)
        opp = hdmap.match_batch(back) if opposite else [None] * n
        for k, (pos, h), fix, m, mo in zip(lane_k, poses, fixes, matches, opp, strict=True):
            if len(out) >= count:
                break
            st, reason = _stretch_at(
                lanes, ids[k], pos, h, fix, m, mo, ahead_m, behind_m, marked_divisions
            )
            if st is None:
                why[reason] += 1
                continue
            out.append(replace(st, map_name=name))
    tried = len(out) + sum(why.values())
    log.info(
        "%s: %d stretches from %d poses (%.0f %% rejected: %s)",
        name,
        len(out),
        tried,
        100.0 * sum(why.values()) / max(tried, 1),
        ", ".join(f"{r} {c}" for r, c in why.most_common()) or "none",
    )
    return out


def _stretch_at(lanes, lane_id, pos, heading, fix, m, m_opposite, ahead_m, behind_m, marked):
    """(RoadStretch, None) or (None, reason) for one pose (see sample_stretches)."""
    from model.synth.scene import RoadStretch

    if m is None:
        return None, "unmatched"
    ids = [lane.id for lane in m.lanes]
    if lane_id not in ids:
        return None, "not in cross-section"
    ego = ids.index(lane_id)
    if m.nearest_lane_index != ego:
        return None, "ambiguous cross-section"
    bounds, marks = carriageway_polylines(
        lanes.hdmap, ids, pos, ahead_m=ahead_m, behind_m=behind_m, lanes=lanes
    )
    off = lateral_offsets_m(bounds, pos, heading)
    widths = np.diff(off)  # NaN (a boundary misses the cross-section) fails both tests
    if not np.all(widths >= MIN_LANE_WIDTH_M):
        return None, "narrow, disordered or missing lanes"
    if not np.all(widths <= MAX_LANE_WIDTH_M):
        return None, "lane too wide"
    if marked and "none" in marks[1:-1]:
        return None, "unmarked lane division"
    if not _labels_agree(bounds, marks, pos, heading, ego, m.lane_count):
        return None, "labels disagree"
    other, other_marks = _opposite(lanes, m_opposite, ids, pos, heading, bounds, ahead_m, behind_m)
    return RoadStretch(
        boundaries_m=tuple(bounds),
        markings=tuple(marks),
        position_m=np.asarray(pos, dtype=np.float64),
        heading_deg=float(heading),
        ego_lane=ego,
        lane_count=int(m.lane_count),
        lane_id=lane_id,
        lat_deg=float(fix.lat_deg),
        lon_deg=float(fix.lon_deg),
        other_boundaries_m=tuple(other),
        other_markings=tuple(other_marks),
    ), None


# --------------------------------------------------------------------------------------
# the bank: stretches over many maps, built once


def build_stretch_bank(
    paths: Iterable[str | os.PathLike],
    per_map: int,
    seed: int,
    *,
    ahead_m: float = 150.0,
    behind_m: float = 10.0,
    timings: dict[str, float] | None = None,
) -> list[RoadStretch]:
    """Up to ``per_map`` stretches from each map in ``paths``, in the order given.

    Each map draws from its own generator seeded by ``(seed, crc32(map name))``, so a
    map's stretches do not change when maps are added or removed. Maps that fail to load
    or give no stretch are skipped with a warning. Passing a reserved evaluation map is
    allowed (evaluation banks) but logged. ``timings``, if given, receives the seconds
    spent loading maps (``load_s``) and sampling them (``sample_s``)."""
    from mapmatch import MapMatchError

    out: list[RoadStretch] = []
    t0 = time.perf_counter()
    load_s = 0.0
    reserved = {p.resolve() for p in eval_maps()}
    for p in paths:
        p = Path(p)
        name = map_name(p)
        if p.resolve() in reserved:
            log.info("%s is a reserved evaluation map: use this bank for evaluation only", name)
        t = time.perf_counter()
        try:
            hdmap = load_map(p)
        except (MapMatchError, OSError, ValueError) as e:  # one bad map must not stop it
            log.warning("skipping map %s: %s", name, e)
            continue
        finally:
            load_s += time.perf_counter() - t
        rng = np.random.default_rng([int(seed), zlib.crc32(name.encode())])
        got = sample_stretches(hdmap, per_map, rng, ahead_m=ahead_m, behind_m=behind_m, name=name)
        if not got:
            log.warning("skipping map %s: no usable carriageway", name)
        out.extend(got)
    total_s = time.perf_counter() - t0
    log.info(
        "stretch bank: %d stretches in %.1f s (%.1f s loading maps)", len(out), total_s, load_s
    )
    if timings is not None:
        timings.update(load_s=load_s, sample_s=total_s - load_s)
    return out


BANK_FORMAT = 1


def _pack_lines(lines: list[np.ndarray]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Polylines -> (points (P, 3), offsets (L + 1,), dims (L,)); 2-D lines get z = 0."""
    dims = np.array([np.asarray(b).shape[1] for b in lines], dtype=np.int8)
    pts = [
        np.pad(np.asarray(b, np.float64), ((0, 0), (0, 3 - np.asarray(b).shape[1]))) for b in lines
    ]
    lens = np.array([len(b) for b in lines], dtype=np.int64)
    offsets = np.concatenate([[0], np.cumsum(lens)]).astype(np.int64)
    points = np.concatenate(pts) if pts else np.zeros((0, 3))
    return points, offsets, dims


def save_bank(path: str | os.PathLike, stretches: Sequence[RoadStretch], key: str = "") -> None:
    """Write stretches to one ``.npz`` of plain arrays (no pickle; :func:`load_bank`
    reads it back exactly). ``key`` is stored for :func:`cached_bank`."""
    lines: list[np.ndarray] = []
    marks: list[str] = []
    n_b, n_o = [], []
    for st in stretches:
        if len(st.markings) != len(st.boundaries_m) or len(st.other_markings) != len(
            st.other_boundaries_m
        ):
            raise ValueError("a stretch needs one marking per boundary")
        lines += [*st.boundaries_m, *st.other_boundaries_m]
        marks += [*st.markings, *st.other_markings]
        n_b.append(len(st.boundaries_m))
        n_o.append(len(st.other_boundaries_m))
    points, offsets, dims = _pack_lines(lines)
    s = list(stretches)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp.npz")
    np.savez_compressed(
        tmp,
        format=np.int64(BANK_FORMAT),
        key=np.array(key),
        points=points,
        offsets=offsets,
        dims=dims,
        line_markings=np.array(marks, dtype=str),
        n_boundaries=np.array(n_b, dtype=np.int64),
        n_other=np.array(n_o, dtype=np.int64),
        position_m=np.array([st.position_m for st in s], dtype=np.float64).reshape(-1, 2),
        heading_deg=np.array([st.heading_deg for st in s], dtype=np.float64),
        ego_lane=np.array([st.ego_lane for st in s], dtype=np.int64),
        lane_count=np.array([st.lane_count for st in s], dtype=np.int64),
        lane_id=np.array([st.lane_id for st in s], dtype=str),
        lat_deg=np.array([st.lat_deg for st in s], dtype=np.float64),
        lon_deg=np.array([st.lon_deg for st in s], dtype=np.float64),
        map_name=np.array([st.map_name for st in s], dtype=str),
    )
    os.replace(tmp, path)  # a reader never sees half a bank


def _read(path: str | os.PathLike) -> dict[str, np.ndarray]:
    with np.load(path, allow_pickle=False) as z:
        data = {k: z[k] for k in z.files}
    if int(data["format"]) != BANK_FORMAT:
        raise ValueError(
            f"{path}: stretch bank format {int(data['format'])}, expected {BANK_FORMAT}"
        )
    return data


def load_bank(path: str | os.PathLike) -> list[RoadStretch]:
    """Stretches written by :func:`save_bank`, in the same order, equal array for array."""
    from model.synth.scene import RoadStretch

    z = _read(path)
    pts, off, dims, marks = z["points"], z["offsets"], z["dims"], z["line_markings"]
    lines = [pts[off[i] : off[i + 1], : int(dims[i])].copy() for i in range(len(dims))]
    out, j = [], 0
    for i in range(len(z["heading_deg"])):
        nb, no = int(z["n_boundaries"][i]), int(z["n_other"][i])
        out.append(
            RoadStretch(
                boundaries_m=tuple(lines[j : j + nb]),
                markings=tuple(str(m) for m in marks[j : j + nb]),
                position_m=z["position_m"][i].copy(),
                heading_deg=float(z["heading_deg"][i]),
                ego_lane=int(z["ego_lane"][i]),
                lane_count=int(z["lane_count"][i]),
                lane_id=str(z["lane_id"][i]),
                lat_deg=float(z["lat_deg"][i]),
                lon_deg=float(z["lon_deg"][i]),
                map_name=str(z["map_name"][i]),
                other_boundaries_m=tuple(lines[j + nb : j + nb + no]),
                other_markings=tuple(str(m) for m in marks[j + nb : j + nb + no]),
            )
        )
        j += nb + no
    return out


def bank_key(paths: Iterable[str | os.PathLike], per_map: int, seed: int, **kw: float) -> str:
    """What a bank depends on: format, arguments, and each map's name and content."""
    h = hashlib.sha256(f"{BANK_FORMAT}|{per_map}|{seed}|{sorted(kw.items())}".encode())
    for p in paths:
        h.update(f"|{map_name(p)}:{_sha256(Path(p))}".encode())
    return h.hexdigest()


def cached_bank(
    path: str | os.PathLike,
    paths: Sequence[str | os.PathLike] | None = None,
    per_map: int = 60,
    seed: int = 0,
) -> list[RoadStretch]:
    """The bank at ``path`` if it was built from the same maps (by content), ``per_map``
    and ``seed``; else build it (default maps: :func:`training_maps`) and save it there.
    The sampling code itself is not in the key: delete the file after changing it."""
    paths = list(training_maps() if paths is None else paths)
    key = bank_key(paths, per_map, seed)
    p = Path(path)
    if p.is_file():
        try:
            if str(_read(p)["key"]) == key:
                return load_bank(p)
            log.info("%s was built from other maps or arguments; rebuilding", p)
        except (OSError, ValueError, KeyError) as e:
            log.warning("%s unreadable (%s); rebuilding", p, e)
    bank = build_stretch_bank(paths, per_map, seed)
    save_bank(p, bank, key=key)
    return bank
