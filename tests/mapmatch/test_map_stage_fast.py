"""The map stage's prepared structures (issue 22) answer as the straightforward path:
cross-sections cached per lane against the walk at the point, turn classes computed at
load, guidance through both, and the segment search against its pre-issue form, on the
demo map and on real maps (skipped without ``../shared``)."""

from __future__ import annotations

import numpy as np
import pytest

import mapmatch.guidance as guidance_mod
from mapmatch import GnssFix, HDMap
from mapmatch.demo_map import demo_map_path
from mapmatch.lanegraph import LaneGraph, classify_turn
from mapmatch.segments import Projections, SegmentIndex
from tests.mapmatch.conftest import SHARED, need
from tests.mapmatch.reference_snapping import ReferenceSegmentIndex

TOWN04 = SHARED / "data" / "maps" / "opendrive" / "carla" / "Town04.xodr"


def _near_before_issue_22(idx: ReferenceSegmentIndex, x, y, radius_m) -> Projections:
    """``SegmentIndex.near`` as it was: rows beyond the radius dropped first, then the
    reduction sorted them."""
    import shapely

    boxes = shapely.box(x - radius_m, y - radius_m, x + radius_m, y + radius_m)
    fix, seg = idx.tree.query(boxes)
    dist, t, fx, fy = idx._project(fix, seg, x, y)
    ok = dist <= radius_m[fix]
    fix, seg = fix[ok], seg[ok]
    key = fix * idx.lane_count + idx.lane[seg]
    return idx._reduce(key, fix, seg, dist[ok], t[ok], fx[ok], fy[ok])


def _onto_every_segment(idx: ReferenceSegmentIndex, x, y, lane) -> Projections:
    """``SegmentIndex.onto`` as it was: every segment of the lane projected on."""
    counts = idx.lane_seg_count[lane]
    row = np.repeat(np.arange(len(lane), dtype=np.int64), counts)
    within = np.arange(len(row)) - np.repeat(np.cumsum(counts) - counts, counts)
    seg = idx.lane_seg_first[lane][row] + within
    dist, t, fx, fy = idx._project(row, seg, x, y)
    return idx._reduce(row, row, seg, dist, t, fx, fy, grouped=True)


def _assert_same(got: Projections, want: Projections) -> None:
    for name in ("fix", "lane", "dist_m", "station_m", "seg", "foot_m"):
        assert np.array_equal(getattr(got, name), getattr(want, name)), name


def test_onto__chunks_skipped_give_every_segment_s_answer() -> None:
    rng = np.random.default_rng(9)
    # long wiggly lanes, a closed loop (a point equally near both ends), and a lane that
    # doubles back on itself (ties between far-apart chunks)
    lines = [
        np.cumsum(rng.normal(0.0, 1.0, (int(rng.integers(2, 400)), 2)), axis=0) for _ in range(12)
    ]
    ang = np.linspace(0.0, 2 * np.pi, 181)
    lines.append(np.column_stack([10 * np.cos(ang), 10 * np.sin(ang)]))
    out = np.column_stack([np.linspace(0, 60, 61), np.zeros(61)])
    lines.append(np.vstack([out, out[-2::-1] + [0.0, 2.0]]))
    idx = SegmentIndex(lines)
    n = 3000
    lane = rng.integers(0, len(lines), n)
    lane[:200] = len(lines) - 2
    lane[200:400] = len(lines) - 1
    x, y = rng.uniform(-40, 70, n), rng.uniform(-40, 40, n)
    x[:50], y[:50] = 0.0, 0.0  # the loop's centre: every segment at 10 m
    y[200:300] = 1.0  # midway between the two runs of the doubled lane
    _assert_same(
        idx.onto(x, y, lane), _onto_every_segment(ReferenceSegmentIndex(lines), x, y, lane)
    )


def _fixes_near_lanes(hdmap: HDMap, n: int, seed: int) -> list[GnssFix]:
    rng = np.random.default_rng(seed)
    ids = hdmap.lane_ids
    out = []
    for _ in range(n):
        c = hdmap.lane_geometry(ids[int(rng.integers(len(ids)))]).centerline_m
        k = int(rng.integers(len(c) - 1))
        d = c[k + 1] - c[k]
        x, y = c[k] + rng.normal(0.0, 2.0, 2)
        lat, lon = hdmap.to_wgs84(float(x), float(y))
        h = float(np.degrees(np.arctan2(d[0], d[1])) + rng.normal(0.0, 5.0))
        out.append(GnssFix(lat, lon, heading_deg=h, accuracy_m=float(rng.uniform(1.0, 8.0))))
    return out


def _check_map(hdmap: HDMap, seed: int, monkeypatch) -> None:
    g = hdmap._g
    assert all(ln.turn == classify_turn(ln) for ln in g.lanes)
    fixes = _fixes_near_lanes(hdmap, 250, seed)
    # the segment search, exactly as before
    xy = np.array([hdmap.to_local(f.lat_deg, f.lon_deg) for f in fixes])
    r = np.minimum(5.0 + 3.0 * np.array([f.accuracy_m for f in fixes]), 100.0)
    got = g.segments.near(xy[:, 0], xy[:, 1], r)
    ref = ReferenceSegmentIndex([np.asarray(ln.line.coords) for ln in g.lanes])
    want = _near_before_issue_22(ref, xy[:, 0], xy[:, 1], r)
    for name in ("fix", "lane", "dist_m", "station_m", "seg", "foot_m"):
        assert np.array_equal(getattr(got, name), getattr(want, name)), name
    matches = [m for m in hdmap.match_batch(fixes) if m is not None]
    assert len(matches) > 200
    # projection onto every lane of each cross-section, as before
    pairs = [(m.fix_x_m, m.fix_y_m, g.by_id[ln.id].index) for m in matches for ln in m.lanes]
    px, py, pl = (np.array(v) for v in zip(*pairs, strict=True))
    _assert_same(g.segments.onto(px, py, pl), _onto_every_segment(ref, px, py, pl))
    # cross-sections: the cached answer is the walk at the fix
    for m in matches:
        lane = g.by_id[m.lanes[m.nearest_lane_index].id]
        cached = g.cross_section(lane, m.fix_x_m, m.fix_y_m)
        assert cached == g._walk_cross_section(lane, m.fix_x_m, m.fix_y_m)
    asks = [(k, man) for k in range(4) for man in (None, "straight", "left", "right")]
    fast = _guidance(hdmap, matches, asks)
    # the straightforward path: every cross-section walked, every turn classified again
    monkeypatch.setattr(guidance_mod, "_decision_point", _decision_point_walked)
    slow = _guidance(hdmap, matches, asks)
    assert fast == slow
    assert any(gd.action != "keep" for gd in fast) and any(gd.distance_m for gd in fast)


def _guidance(hdmap, matches, asks):
    out = []
    for m in matches:
        out += [hdmap.guidance(m, min(k, m.lane_count - 1), maneuver=man) for k, man in asks]
        out.append(hdmap.guidance(m, 0, target_lanes=[m.lane_count - 1]))
    return out


def _exits_classified(g: LaneGraph, ln) -> set[str]:
    succ = [g.by_id[s] for s in ln.successors]
    if not succ:
        return set()
    if len(succ) == 1 and succ[0].turn_direction not in ("left", "right"):
        return {"straight"}
    return {classify_turn(s) for s in succ}


def _decision_point_walked(g, match, lane_from_left, target_lanes, maneuver, lookahead_m):
    """``mapmatch.guidance._decision_point`` before issue 22: every step walked afresh."""
    import shapely

    n0 = match.lane_count
    ref = g.by_id[match.lanes[lane_from_left].id]
    ref_cur = lane_from_left
    dist = ref.length_m - ref.line.project(shapely.Point(match.fix_x_m, match.fix_y_m))
    seen: set[str] = set()
    x, y = match.fix_x_m, match.fix_y_m
    while dist <= lookahead_m and ref.id not in seen:
        seen.add(ref.id)
        xs = g._walk_cross_section(ref, x, y)
        r_k = xs.index(ref)
        shift = r_k - ref_cur
        exits = [_exits_classified(g, ln) for ln in xs]
        if all(not e for e in exits):
            break
        if any(e != {"straight"} for e in exits):
            if maneuver is None and target_lanes is None:
                ok = [i for i, e in enumerate(exits) if e]
            elif maneuver is not None and target_lanes is None:
                ok = [i for i, e in enumerate(exits) if maneuver in e]
            else:
                ok = [i for i, e in enumerate(exits) if e]
            if ok or target_lanes is not None:
                if target_lanes is not None:
                    return None, dist
                return tuple(sorted({min(max(i - shift, 0), n0 - 1) for i in ok})), dist
        cont = [i for i, e in enumerate(exits) if "straight" in e or len(e) == 1]
        if not cont:
            break
        k = min(cont, key=lambda i: (abs(i - r_k), i))
        succ = [g.by_id[s] for s in xs[k].successors]
        nxt = next((s for s in succ if classify_turn(s) == "straight" or len(succ) == 1), succ[0])
        ref_cur = k - shift
        ref = nxt
        x, y = (float(v) for v in ref.centerline[len(ref.centerline) // 2])
        dist += ref.length_m
    return None, None


def test_map_stage__prepared_structures_answer_as_before_on_demo_map(monkeypatch) -> None:
    _check_map(HDMap.load(demo_map_path()), 21, monkeypatch)


def test_map_stage__prepared_structures_answer_as_before_on_mapping_example(
    example_map, monkeypatch
) -> None:
    _check_map(example_map, 22, monkeypatch)


@pytest.mark.slow
def test_map_stage__prepared_structures_answer_as_before_on_town04(monkeypatch) -> None:
    _check_map(HDMap.load(need(TOWN04)), 23, monkeypatch)
