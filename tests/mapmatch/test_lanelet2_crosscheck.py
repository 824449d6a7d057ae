"""Cross-checks against the independent ``lanelet2`` implementation on the real Karlsruhe map."""

from __future__ import annotations

import numpy as np
import pytest
import shapely

from mapmatch import GnssFix

from .conftest import MAPPING_EXAMPLE, need

lanelet2 = pytest.importorskip("lanelet2")


@pytest.fixture(scope="module")
def l2(example_map):
    from lanelet2.io import Origin
    from lanelet2.projection import LocalCartesianProjector

    lat0, lon0 = example_map.origin_latlon
    proj = LocalCartesianProjector(Origin(lat0, lon0))
    lmap, errors = lanelet2.io.loadRobust(str(need(MAPPING_EXAMPLE)), proj)
    rules = lanelet2.traffic_rules.create(
        lanelet2.traffic_rules.Locations.Germany, lanelet2.traffic_rules.Participants.Vehicle
    )
    graph = lanelet2.routing.RoutingGraph(lmap, rules)
    return lmap, proj, rules, graph


def _l2_xy(proj, example_map, pts_local: np.ndarray) -> np.ndarray:
    """Our local points -> lanelet2's metric frame, through WGS84 (a common frame)."""
    lat, lon = example_map._frame.to_wgs84(pts_local[:, 0], pts_local[:, 1])
    out = []
    for a, b in zip(np.atleast_1d(lat), np.atleast_1d(lon), strict=True):
        p = proj.forward(lanelet2.core.GPSPoint(float(a), float(b), 0.0))
        out.append((p.x, p.y))
    return np.array(out)


def _l2_road_lanelets(lmap, rules):
    return {
        ll.id: ll for ll in lmap.laneletLayer if rules.canPass(ll) or rules.canPass(ll.invert())
    }


def _centerline(ll) -> np.ndarray:
    return np.array([[p.x, p.y] for p in ll.centerline])


def test_crosscheck__same_road_lanelet_set(example_map, l2):
    lmap, _, rules, _ = l2
    ours = {lid.split(":")[0] for lid in example_map.lane_ids}
    theirs = {str(i) for i in _l2_road_lanelets(lmap, rules)}
    assert len(theirs) > 300
    assert ours == theirs


def _centerline_deviation(example_map, lmap, proj, ids) -> dict[int, float]:
    """Per lanelet: the largest distance (m) of our centerline points from Lanelet2's."""
    out = {}
    for lid in ids:
        geom = example_map.lane_geometry(str(lid))
        mine = _l2_xy(proj, example_map, geom.centerline_m[:: max(1, len(geom.centerline_m) // 20)])
        ref = shapely.LineString(_centerline(lmap.laneletLayer[lid]))
        out[lid] = float(shapely.distance(shapely.points(mine), ref).max())
    return out


def test_crosscheck__centerlines_within_10cm(example_map, l2):
    lmap, proj, rules, _ = l2
    worst = np.array(
        list(
            _centerline_deviation(example_map, lmap, proj, _l2_road_lanelets(lmap, rules)).values()
        )
    )
    # Two lanelets (45032: 0.42 m, 45398: 0.18 m) differ: there Lanelet2's choice hangs on
    # whether rounding puts a midpoint that lies exactly on the exit line or a bound a
    # femtometre to one side, and its own centerline moves by as much with the projection
    # origin (see the next test). Every other lanelet agrees within 10 cm.
    assert (worst < 0.1).mean() >= 0.99
    assert (worst >= 0.1).sum() <= 2
    assert 0.0 < worst.max() < 0.5


def test_crosscheck__centerlines_within_10cm_of_lanelet2_at_some_origin(example_map, l2):
    # Lanelet2's centerline of a few degenerate lanelets depends on its projection origin
    # (45566 moves 0.94 m, 45096 1.14 m between these origins): each of our centerlines
    # must be within the issue's 10 cm of Lanelet2's in at least one of three frames.
    from lanelet2.io import Origin
    from lanelet2.projection import LocalCartesianProjector

    lmap, proj, rules, _ = l2
    ids = list(_l2_road_lanelets(lmap, rules))
    best = _centerline_deviation(example_map, lmap, proj, ids)
    for origin in ((49.0, 8.4), (49.01, 8.42)):
        p2 = LocalCartesianProjector(Origin(*origin))
        m2, _ = lanelet2.io.loadRobust(str(need(MAPPING_EXAMPLE)), p2)
        for lid, d in _centerline_deviation(example_map, m2, p2, ids).items():
            best[lid] = min(best[lid], d)
    worst = max(best.values())
    assert 0.0 < worst < 0.1, sorted(best.items(), key=lambda kv: -kv[1])[:3]


def _samples(l2, example_map):
    """(lanelet id, lat, lon, heading_deg) at 5 stations on each forward road lanelet."""
    lmap, proj, rules, _ = l2
    out = []
    for lid, ll in _l2_road_lanelets(lmap, rules).items():
        if not rules.canPass(ll):
            continue
        c = shapely.LineString(_centerline(ll))
        for f in (0.1, 0.3, 0.5, 0.7, 0.9):
            p = c.interpolate(f, normalized=True)
            q = c.interpolate(min(c.length, f * c.length + 0.5))
            r = c.interpolate(max(0.0, f * c.length - 0.5))
            h = float(np.degrees(np.arctan2(q.x - r.x, q.y - r.y)) % 360)
            g = proj.reverse(lanelet2.core.BasicPoint3d(p.x, p.y, 0.0))
            out.append((str(lid), g.lat, g.lon, h))
    return out


def test_crosscheck__nearest_lane_index_names_the_lanelet(example_map, l2):
    samples = _samples(l2, example_map)
    fixes = [GnssFix(lat, lon, heading_deg=h, accuracy_m=3.0) for _, lat, lon, h in samples]
    matches = example_map.match_batch(fixes)
    hits = sum(
        m is not None and m.lanes[m.nearest_lane_index].id == lid
        for (lid, *_), m in zip(samples, matches, strict=True)
    )
    assert len(samples) > 1000
    assert hits / len(samples) >= 0.99, hits / len(samples)


def _walk(graph, ll, side: str) -> int:
    n, cur, seen = 0, ll, {ll.id}
    while True:
        nxt = getattr(graph, side)(cur) or getattr(graph, "adjacent" + side.capitalize())(cur)
        if nxt is None or nxt.id in seen:
            return n
        seen.add(nxt.id)
        n += 1
        cur = nxt


def test_crosscheck__neighbour_counts_match_routing_graph(example_map, l2):
    lmap, proj, rules, graph = l2
    total = agree = 0
    for lid, ll in _l2_road_lanelets(lmap, rules).items():
        if not rules.canPass(ll):
            continue
        c = _centerline(ll)
        mid = shapely.LineString(c).interpolate(0.5, normalized=True)
        g = proj.reverse(lanelet2.core.BasicPoint3d(mid.x, mid.y, 0.0))
        lane = example_map._lane(str(lid))
        h = lane.heading_at(lane.length_m / 2)
        m = example_map.match(GnssFix(g.lat, g.lon, heading_deg=h, accuracy_m=2.0))
        assert m is not None
        i = [x.id for x in m.lanes].index(str(lid))
        total += 1
        agree += (i, m.lane_count - 1 - i) == (_walk(graph, ll, "left"), _walk(graph, ll, "right"))
    assert total > 300
    assert agree == total, f"{total - agree} of {total} disagree"


def test_crosscheck__sideways_point_snaps_back(example_map, l2):
    lmap, proj, rules, _ = l2
    errs, corr, missed = [], [], 0
    for lid, ll in list(_l2_road_lanelets(lmap, rules).items())[::5]:
        if not rules.canPass(ll):
            continue
        c = _centerline(ll)
        seg = np.linalg.norm(np.diff(c, axis=0), axis=1)
        k = int(np.argmax(seg))
        if seg[k] < 3:
            continue
        # Mid-point of the longest centerline segment: the sideways shift is exactly normal.
        p = shapely.Point(*(0.5 * (c[k] + c[k + 1])))
        t = (c[k + 1] - c[k]) / seg[k]
        left = np.array([-t[1], t[0]])
        moved = np.array([p.x, p.y]) + 1.2 * left
        g = proj.reverse(lanelet2.core.BasicPoint3d(moved[0], moved[1], 0.0))
        h = float(np.degrees(np.arctan2(t[0], t[1])) % 360)
        m = example_map.match(GnssFix(g.lat, g.lon, heading_deg=h, accuracy_m=2.0))
        ids = [x.id for x in m.lanes]
        if str(lid) not in ids:  # matched onto an overlapping junction lanelet
            missed += 1
            continue
        sp = example_map.snap(m, ids.index(str(lid)))
        back = _l2_xy(proj, example_map, np.array([example_map.to_local(sp.lat_deg, sp.lon_deg)]))[
            0
        ]
        errs.append(np.linalg.norm(back - np.array([p.x, p.y])))
        corr.append(sp.lateral_correction_m)
    # One sample (42440) lies inside an overlapping junction lanelet that wins the match.
    assert len(errs) > 30 and missed <= 0.05 * len(errs)
    assert max(errs) < 0.05
    assert np.abs(np.array(corr) + 1.2).max() < 0.05
