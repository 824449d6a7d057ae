"""The generated demo city: deterministic, loadable by lanelet2, and usable for guidance."""

from __future__ import annotations

from pathlib import Path

import pytest

from mapmatch import GnssFix, HDMap
from mapmatch.demo_map import DEMO_ORIGIN, LANE_W, demo_map_path, generate_demo_map
from mapmatch.frame import LocalFrame

_DEMO = LocalFrame.tmerc(*DEMO_ORIGIN)


@pytest.fixture(scope="module")
def demo() -> HDMap:
    return HDMap.load(demo_map_path())


def _fix(x: float, y: float, heading: float, acc: float = 3.0) -> GnssFix:
    lat, lon = _DEMO.to_wgs84(x, y)
    return GnssFix(float(lat), float(lon), heading_deg=heading, accuracy_m=acc)


def test_demo_map__regenerates_the_committed_bytes():
    text = generate_demo_map()
    assert Path(demo_map_path()).read_bytes() == text.encode()
    assert len(text.encode()) < 2_000_000


def test_demo_map__loads_cleanly_with_1_to_5_lanes(demo):
    assert demo.warnings == ()
    assert demo.max_lane_count == 5
    counts = set()
    for x, y, h in [(300, -2, 90), (300, 2, 270), (150 - 150, 250, 180), (450, 500 + 2, 270)]:
        m = demo.match(_fix(x, y, h))
        assert m is not None
        counts.add(m.lane_count)
    assert counts == {4, 5, 1, 3}


def test_demo_map__lanelet2_loads_it():
    lanelet2 = pytest.importorskip("lanelet2")
    from lanelet2.io import Origin
    from lanelet2.projection import UtmProjector

    lmap, errors = lanelet2.io.loadRobust(demo_map_path(), UtmProjector(Origin(*DEMO_ORIGIN)))
    assert errors == []
    assert len(lmap.laneletLayer) == len(HDMap.load(demo_map_path()).lane_ids)


def test_guidance__left_turn_lane_two_to_the_left(demo):
    # Eastbound on the south side, lane 2 of 4, 140 m before the junction box.
    m = demo.match(_fix(300.0, -2.5 * LANE_W, 90.0))
    assert (m.lane_count, m.nearest_lane_index) == (4, 2)
    g = demo.guidance(m, 2, maneuver="left")
    assert (g.action, g.lanes, g.target_lanes) == ("change_left", 2, (0,))
    assert g.message == "Move 2 lanes to the left"
    assert 120.0 < g.distance_m < 160.0


def test_guidance__straight_leaves_the_left_turn_lane(demo):
    m = demo.match(_fix(300.0, -0.5 * LANE_W, 90.0))
    g = demo.guidance(m, 0, maneuver="straight")
    assert (g.action, g.lanes, g.target_lanes) == ("change_right", 1, (1, 2, 3))
    assert g.message == "Move 1 lane to the right"


def test_guidance__right_turn_from_westbound(demo):
    m = demo.match(_fix(600.0, 1.5 * LANE_W, 270.0))
    assert m.lane_count == 5
    g = demo.guidance(m, 1, maneuver="right")
    assert (g.action, g.lanes, g.target_lanes) == ("change_right", 3, (4,))


def test_guidance__caller_targets_and_keep(demo):
    m = demo.match(_fix(300.0, -2.5 * LANE_W, 90.0))
    assert demo.guidance(m, 2, target_lanes=[2, 3]).action == "keep"
    g = demo.guidance(m, 3, target_lanes=[1])
    assert (g.action, g.lanes) == ("change_left", 2)
    with pytest.raises(ValueError, match="maneuver"):
        demo.guidance(m, 0, maneuver="u-turn")
    with pytest.raises(ValueError, match="lane_from_left"):
        demo.guidance(m, 4)


def test_match__opposite_carriageway_loses_on_heading(demo):
    # On the westbound side but heading east with a poor fix: the eastbound lanes win.
    m = demo.match(_fix(300.0, 1.0, 90.0, acc=8.0))
    assert m.lane_count == 4 and abs(m.heading_deg - 90.0) < 5
    m2 = demo.match(_fix(300.0, 1.0, 270.0, acc=8.0))
    assert m2.lane_count == 5 and abs(m2.heading_deg - 270.0) < 5


def test_snap__moves_onto_chosen_lane_with_sign(demo):
    # 0.8 m left of lane 2's centre, eastbound: snapping to lane 3 moves 4.3 m right.
    y = -2.5 * LANE_W + 0.8
    m = demo.match(_fix(300.0, y, 90.0))
    assert m.lateral_offset_m == pytest.approx(0.8, abs=0.01)
    s = demo.snap(m, 3)
    assert s.lateral_correction_m == pytest.approx(-(0.8 + LANE_W), abs=0.01)
    x2, y2 = (float(v) for v in _DEMO.to_local(s.lat_deg, s.lon_deg))
    assert x2 == pytest.approx(300.0, abs=0.01)  # along-track kept
    assert y2 == pytest.approx(-3.5 * LANE_W, abs=0.01)
    s0 = demo.snap(m, 0)
    assert s0.lateral_correction_m == pytest.approx(2 * LANE_W - 0.8, abs=0.01)
    assert s0.heading_deg == pytest.approx(90.0, abs=0.5)


def test_match_batch__equals_single(demo):
    fixes = [_fix(100.0 + 7 * i, -0.3 * i, 90.0) for i in range(40)]
    batch = demo.match_batch(fixes)
    single = [demo.match(f) for f in fixes]
    assert batch == single
    snaps = demo.snap_batch(batch, [0] * len(batch))
    assert snaps == [demo.snap(m, 0) for m in batch]
    assert all(s.lateral_correction_m != 0 for s in snaps[1:])


def test_match_with_reason__far_fix(demo):
    m, why = demo.match_with_reason(_fix(300.0, -400.0, 90.0))
    assert m is None and "no lane within" in why
