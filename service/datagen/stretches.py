"""Stretches of real HD maps as training scenes: the map side of issue 10.

``model`` draws a synthetic frame from a :class:`~model.synth.scene.RoadStretch` (plain
arrays: the carriageway's lane boundaries around a pose, their marking kinds, the ego
lane and the lane count); ``model`` never imports ``mapmatch``, so the stretches are cut
here, where the two meet.

:func:`sample_stretches`: random poses on a map's lanes, kept only where the lane count
is well defined (see its docstring for every test a pose must pass). The carriageway
around a pose comes from :func:`mapmatch.carriageway.carriageway_polylines`; which maps
train is :mod:`service.datagen.maps`, the bank of many maps' stretches
:mod:`service.datagen.bank`.

Everything is in the map's local metric frame (x east, y north, metres); headings are
degrees clockwise from north.
"""

from __future__ import annotations

import logging
from collections import Counter
from dataclasses import replace
from typing import Any

import numpy as np

from mapmatch import GnssFix
from mapmatch.carriageway import LaneCache, carriageway_polylines
from mapmatch.polyline import lateral_offsets_m
from model.synth.camera import Camera
from model.synth.labels import lane_labels
from model.synth.scene import RoadStretch, scene_from_polylines

log = logging.getLogger(__name__)

#: Narrower than any drivable lane at the pose: a taper where a lane starts or ends, whose
#: count a camera cannot tell.
MIN_LANE_WIDTH_M = 2.0
#: Wider than any lane: a mis-drawn lanelet or a paved area mapped as one lane. A single
#: circulating lane of a German roundabout is up to ~8.5 m (DR_DEU_Roundabout_OF); the
#: INTERACTION US roundabouts map 12-18 m wide paved rings as one lanelet.
MAX_LANE_WIDTH_M = 9.0
#: Farthest the opposite carriageway's nearest lane centre may lie from the pose.
OPPOSITE_RADIUS_M = 15.0


def _labels_agree(bounds, marks, position_m, heading_deg, ego_lane, lane_count) -> bool:
    scene = scene_from_polylines(list(bounds), list(marks))
    cam = Camera.from_pose(
        np.array([position_m[0], position_m[1], 1.5]), heading_deg, 0.0, 0.0, 60.0, (64, 48)
    )
    g = lane_labels(scene, cam)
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
    # offsets are + left: the opposite carriageway lies wholly left or wholly right of ours
    if not (np.all(theirs[keep] > ours[0]) or np.all(theirs[keep] < ours[1])):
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
        # Draw and match in batches (the poses left over once ``count`` are kept are dropped).
        n = min(max(2 * (count - len(out)), 16), tries - drawn)
        drawn += n
        for k, (pos, h), fix, m, mo in _draw_poses(hdmap, lines, prob, n, rng, opposite):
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


def _draw_poses(hdmap: Any, lines: list, prob: np.ndarray, n: int, rng, opposite: bool):
    """``n`` random poses (lane index, (position, heading)), each with its fix and its
    match, and the match of the reverse heading (None without ``opposite``)."""
    lane_k = rng.choice(len(lines), size=n, p=prob)
    u = rng.random(n)
    poses = [lines[k].at(float(ui) * lines[k].length) for k, ui in zip(lane_k, u, strict=True)]
    fixes, back = [], []
    for pos, h in poses:
        lat, lon = hdmap.to_wgs84(float(pos[0]), float(pos[1]))
        fixes.append(GnssFix(lat, lon, heading_deg=h, accuracy_m=0.5))
        back.append(GnssFix(lat, lon, heading_deg=(h + 180.0) % 360.0, accuracy_m=3.0))
    # One vectorised match per batch: the same result as one call per fix.
    matches = hdmap.match_batch(fixes)
    opp = hdmap.match_batch(back) if opposite else [None] * n
    return zip(lane_k, poses, fixes, matches, opp, strict=True)


def _stretch_at(lanes, lane_id, pos, heading, fix, m, m_opposite, ahead_m, behind_m, marked):
    """(RoadStretch, None) or (None, reason) for one pose (see sample_stretches)."""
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
    widths = -np.diff(
        off
    )  # offsets are + left, boundaries left to right; NaN (a boundary misses the cross-section) fails both tests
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
