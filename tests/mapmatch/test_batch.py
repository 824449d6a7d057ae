"""The vectorised projection (``mapmatch.segments``) and the batch matcher against references."""

from __future__ import annotations

import numpy as np
import pytest
import shapely

from mapmatch import GnssFix, HDMap, MapMatchError
from mapmatch.demo_map import DEMO_ORIGIN, LANE_W, demo_map_path
from mapmatch.frame import LocalFrame
from mapmatch.segments import SegmentIndex


def _random_polylines(rng: np.random.Generator, n: int) -> list[np.ndarray]:
    out = []
    for _ in range(n):
        k = int(rng.integers(2, 12))
        steps = rng.normal(0.0, 4.0, (k - 1, 2)) + rng.normal(0.0, 3.0, 2)
        p = np.cumsum(np.vstack([rng.uniform(-30, 30, 2), steps]), axis=0)
        out.append(p)
    return out


def test_segment_index__near_agrees_with_shapely():
    rng = np.random.default_rng(3)
    lines = _random_polylines(rng, 40)
    idx = SegmentIndex(lines)
    geoms = np.array([shapely.LineString(p) for p in lines], dtype=object)
    x, y = rng.uniform(-50, 50, 300), rng.uniform(-50, 50, 300)
    r = rng.uniform(1.0, 20.0, 300)
    got = idx.near(x, y, r)
    pts = shapely.points(x, y)
    qi, lj = shapely.STRtree(list(geoms)).query(pts, predicate="dwithin", distance=r)
    ref = sorted(zip(qi.tolist(), lj.tolist(), strict=True))
    assert len(ref) > 300
    assert list(zip(got.fix.tolist(), got.lane.tolist(), strict=True)) == ref
    d_ref = shapely.distance(pts[got.fix], geoms[got.lane])
    s_ref = shapely.line_locate_point(geoms[got.lane], pts[got.fix])
    np.testing.assert_allclose(got.dist_m, d_ref, atol=1e-9)
    np.testing.assert_allclose(got.station_m, s_ref, atol=1e-9)
    foot_ref = shapely.get_coordinates(shapely.line_interpolate_point(geoms[got.lane], s_ref))
    np.testing.assert_allclose(got.foot_m, foot_ref, atol=1e-9)
    assert (got.dist_m > 0).all() and (got.station_m > 0).any()


def test_segment_index__onto_projects_on_every_segment():
    rng = np.random.default_rng(4)
    lines = _random_polylines(rng, 10)
    idx = SegmentIndex(lines)
    lane = rng.integers(0, 10, 200)
    x, y = rng.uniform(-80, 80, 200), rng.uniform(-80, 80, 200)
    got = idx.onto(x, y, lane)
    geoms = np.array([shapely.LineString(p) for p in lines], dtype=object)
    pts = shapely.points(x, y)
    assert got.fix.tolist() == list(range(200)) and got.lane.tolist() == lane.tolist()
    np.testing.assert_allclose(got.dist_m, shapely.distance(pts, geoms[lane]), atol=1e-9)
    np.testing.assert_allclose(
        got.station_m, shapely.line_locate_point(geoms[lane], pts), atol=1e-9
    )


def test_segment_index__vertex_foot_takes_the_leaving_segment():
    # An L-shaped lane: east 10 m, then north 10 m. A point beyond the outer corner projects
    # onto the corner; its tangent is the northbound segment that starts there.
    idx = SegmentIndex([np.array([[0.0, 0.0], [10.0, 0.0], [10.0, 10.0]])])
    got = idx.onto(np.array([12.0]), np.array([-2.0]), np.array([0]))
    assert got.station_m[0] == pytest.approx(10.0)
    assert got.dist_m[0] == pytest.approx(np.hypot(2.0, 2.0))
    np.testing.assert_allclose(idx.tan[got.seg[0]], [0.0, 1.0])
    # ... and at the lane's end the last segment is kept.
    end = idx.onto(np.array([11.0]), np.array([13.0]), np.array([0]))
    assert end.station_m[0] == pytest.approx(20.0)
    np.testing.assert_allclose(idx.tan[end.seg[0]], [0.0, 1.0])


def _random_fixes(hdmap: HDMap, n: int, rng: np.random.Generator) -> list[GnssFix]:
    ids = hdmap.lane_ids
    out = []
    for i in range(n):
        c = hdmap.lane_geometry(ids[int(rng.integers(len(ids)))]).centerline_m
        k = int(rng.integers(len(c) - 1))
        d = c[k + 1] - c[k]
        x, y = c[k] + rng.normal(0.0, 2.0, 2)
        lat, lon = hdmap.to_wgs84(float(x), float(y))
        h = float(np.degrees(np.arctan2(d[0], d[1])) + rng.normal(0.0, 10.0))
        acc = float(rng.uniform(0.3, 6.0))
        out.append(GnssFix(lat, lon, heading_deg=h if i % 4 else None, accuracy_m=acc))
    # A fix far from every lane, which must come back unmatched in both forms.
    lat, lon = hdmap.to_wgs84(1e4, 1e4)
    out.append(GnssFix(lat, lon, accuracy_m=3.0))
    return out


def _check_batch_equals_single(hdmap: HDMap, n: int, seed: int) -> None:
    fixes = _random_fixes(hdmap, n, np.random.default_rng(seed))
    batch, why = hdmap.match_batch_with_reasons(fixes)
    assert batch[-1] is None and "no lane within" in why[-1]
    matched = normal = 0
    for f, b in zip(fixes, batch, strict=True):
        s = hdmap.match(f)
        assert (s is None) == (b is None)
        if s is None:
            continue
        matched += 1
        assert b.road_id == s.road_id
        assert [x.id for x in b.lanes] == [x.id for x in s.lanes]
        assert b.lanes == s.lanes
        assert b.nearest_lane_index == s.nearest_lane_index
        assert b.station_m == pytest.approx(s.station_m, abs=1e-6)
        assert b.lateral_offset_m == pytest.approx(s.lateral_offset_m, abs=1e-6)
        assert b.heading_deg == pytest.approx(s.heading_deg, abs=1e-9)
        # Against GEOS: station and |offset| of the raw fix on the nearest lane's centerline.
        ln = hdmap._lane(b.lanes[b.nearest_lane_index].id)
        p = shapely.Point(b.fix_x_m, b.fix_y_m)
        assert b.station_m == pytest.approx(ln.line.project(p), abs=1e-6)
        # The offset is the normal component: the whole distance unless the foot point is a
        # vertex the fix lies beyond (outside a bend, past the lane's ends).
        d = ln.line.distance(p)
        assert abs(b.lateral_offset_m) <= d + 1e-6
        normal += abs(abs(b.lateral_offset_m) - d) < 1e-6
    assert matched >= 0.95 * n
    assert normal >= 0.8 * matched
    good = [b for b in batch if b is not None]
    last = [b.lane_count - 1 for b in good]
    assert hdmap.snap_batch(good, last) == [
        hdmap.snap(b, k) for b, k in zip(good, last, strict=True)
    ]


def test_match_batch__equals_single_on_demo_map():
    _check_batch_equals_single(HDMap.load(demo_map_path()), 300, seed=11)


def test_match_batch__equals_single_on_mapping_example(example_map):
    _check_batch_equals_single(example_map, 300, seed=12)


def test_snap_batch__moves_across_by_the_lane_offset():
    # Demo map (generator frame): the eastbound 4-lane carriageway along y < 0; a fix 0.8 m left of the rightmost lane's centerline at x = 300.
    hdmap = HDMap.load(demo_map_path())
    lat, lon = LocalFrame.tmerc(*DEMO_ORIGIN).to_wgs84(300.0, -3.5 * LANE_W + 0.8)
    m = hdmap.match(GnssFix(float(lat), float(lon), heading_deg=90.0))
    assert m is not None and m.lane_count == 4 and m.nearest_lane_index == 3
    snaps = hdmap.snap_batch([m] * 4, [0, 1, 2, 3])
    corr = [s.lateral_correction_m for s in snaps]
    np.testing.assert_allclose(
        corr, [3 * LANE_W - 0.8, 2 * LANE_W - 0.8, LANE_W - 0.8, -0.8], atol=0.01
    )
    assert len({s.lane_id for s in snaps}) == 4


def test_match_batch__chunks_give_the_same_answer(monkeypatch):
    import mapmatch.hdmap as hdmap_mod

    hdmap = HDMap.load(demo_map_path())
    fixes = _random_fixes(hdmap, 200, np.random.default_rng(13))
    whole = hdmap.match_batch_with_reasons(fixes)
    monkeypatch.setattr(hdmap_mod, "BATCH_CHUNK", 7)
    chunked = hdmap.match_batch_with_reasons(fixes)
    assert chunked == whole
    good = [m for m in whole[0] if m is not None]
    assert hdmap.snap_batch(good, [0] * len(good)) == [hdmap.snap(m, 0) for m in good]


def test_snap_batch__rejects_bad_lanes_and_says_the_first():
    import dataclasses

    hdmap = HDMap.load(demo_map_path())
    lat, lon = LocalFrame.tmerc(*DEMO_ORIGIN).to_wgs84(300.0, -3.5 * LANE_W + 0.8)
    m = hdmap.match(GnssFix(float(lat), float(lon), heading_deg=90.0))
    assert m is not None and m.lane_count == 4
    ms = [m] * 12
    # numpy integers are lane numbers; a batch of them snaps as ints do.
    assert hdmap.snap_batch(ms, np.arange(12) % 4) == hdmap.snap_batch(
        ms, [k % 4 for k in range(12)]
    )
    for bad in (True, 4, -1, 1.0, "1", 2**70, np.bool_(True)):
        with pytest.raises(ValueError, match=r"lane_from_left must be an int in \[0, 4\)") as e:
            hdmap.snap_batch(ms, [0] * 5 + [bad] + [0] * 6)
        assert repr(bad) in str(e.value)
    # The first problem in order is the one raised: a lane the map does not hold comes first.
    stranger = dataclasses.replace(
        m, lanes=(dataclasses.replace(m.lanes[0], id="nope"), *m.lanes[1:])
    )
    with pytest.raises(MapMatchError, match="unknown lane id 'nope'"):
        hdmap.snap_batch([m] * 3 + [stranger] + [m] * 8, [0] * 3 + [0] + [9] * 8)
    with pytest.raises(ValueError, match="got 9"):
        hdmap.snap_batch([m] * 3 + [stranger] + [m] * 8, [9] * 3 + [0] + [0] * 8)
