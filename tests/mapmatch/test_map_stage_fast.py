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

TOWN04 = SHARED / "data" / "maps" / "opendrive" / "carla" / "Town04.xodr"


def _near_before_issue_22(idx: SegmentIndex, x, y, radius_m) -> Projections:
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
    want = _near_before_issue_22(g.segments, xy[:, 0], xy[:, 1], r)
    for name in ("fix", "lane", "dist_m", "station_m", "seg", "foot_m"):
        assert np.array_equal(getattr(got, name), getattr(want, name)), name
    matches = [m for m in hdmap.match_batch(fixes) if m is not None]
    assert len(matches) > 200
    # cross-sections: the cached answer is the walk at the fix
    for m in matches:
        lane = g.by_id[m.lanes[m.nearest_lane_index].id]
        cached = g.cross_section(lane, m.fix_x_m, m.fix_y_m)
        assert cached == g._walk_cross_section(lane, m.fix_x_m, m.fix_y_m)
    asks = [(k, man) for k in range(3) for man in (None, "straight", "left", "right")]
    fast = [
        hdmap.guidance(m, min(k, m.lane_count - 1), maneuver=man)
        for m in matches
        for k, man in asks
    ]
    # the straightforward path: every cross-section walked, every turn classified again
    monkeypatch.setattr(LaneGraph, "cross_section", LaneGraph._walk_cross_section)
    monkeypatch.setattr(
        guidance_mod, "_exits", lambda g_, ln: _exits_classified(g_, ln), raising=True
    )
    slow = [
        hdmap.guidance(m, min(k, m.lane_count - 1), maneuver=man)
        for m in matches
        for k, man in asks
    ]
    assert fast == slow
    assert any(gd.action != "keep" for gd in fast) and any(gd.distance_m for gd in fast)


def _exits_classified(g: LaneGraph, ln) -> set[str]:
    succ = [g.by_id[s] for s in ln.successors]
    if not succ:
        return set()
    if len(succ) == 1 and succ[0].turn_direction not in ("left", "right"):
        return {"straight"}
    return {classify_turn(s) for s in succ}


def test_map_stage__prepared_structures_answer_as_before_on_demo_map(monkeypatch) -> None:
    _check_map(HDMap.load(demo_map_path()), 21, monkeypatch)


def test_map_stage__prepared_structures_answer_as_before_on_mapping_example(
    example_map, monkeypatch
) -> None:
    _check_map(example_map, 22, monkeypatch)


@pytest.mark.slow
def test_map_stage__prepared_structures_answer_as_before_on_town04(monkeypatch) -> None:
    _check_map(HDMap.load(need(TOWN04)), 23, monkeypatch)
