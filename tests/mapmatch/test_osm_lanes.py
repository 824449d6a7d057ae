"""OpenStreetMap lanes: lane counts, widths, placement, turn lanes at a junction built in
code, and the real Helsinki extract (lane counts per way, turn:lanes target lanes)."""

from __future__ import annotations

import numpy as np
import pytest

from mapmatch import GnssFix, MapLoadError, load_map
from mapmatch.frame import LocalFrame

from .conftest import SHARED, need

HELSINKI = SHARED / "data" / "maps" / "osm" / "helsinki.osm.pbf"
LAT0, LON0 = 60.17, 24.94


def _osm(tmp_path, ways: dict[int, tuple[list[tuple[float, float]], dict[str, str]]], name="r.osm"):
    """Ways of (local x, y) points (shared points become shared nodes) and tags."""
    fr = LocalFrame.tmerc(LAT0, LON0)
    node_of: dict[tuple[float, float], int] = {}
    nodes, body = [], []
    for wid, (pts, tags) in ways.items():
        refs = []
        for p in pts:
            if p not in node_of:
                node_of[p] = len(node_of) + 1
                lat, lon = fr.to_wgs84(*p)
                nodes.append(
                    f'<node id="{node_of[p]}" lat="{float(lat):.9f}" lon="{float(lon):.9f}"/>'
                )
            refs.append(node_of[p])
        body.append(
            f'<way id="{wid}">'
            + "".join(f'<nd ref="{r}"/>' for r in refs)
            + "".join(f'<tag k="{k}" v="{v}"/>' for k, v in tags.items())
            + "</way>"
        )
    p = tmp_path / name
    p.write_text("<?xml version='1.0'?><osm version='0.6'>" + "".join(nodes + body) + "</osm>")
    return p, fr


def _fix(m, fr, x, y, heading):
    lat, lon = fr.to_wgs84(x, y)
    return GnssFix(float(lat), float(lon), heading_deg=heading, accuracy_m=1.0)


def _junction(tmp_path):
    one_way = {
        "highway": "primary",
        "lanes": "4",
        "oneway": "yes",
        "turn:lanes": "left|left|through|right",
    }
    two_way = {"highway": "secondary", "lanes": "2"}
    return _osm(
        tmp_path,
        {
            1: ([(0.0, 0.0), (100.0, 0.0), (200.0, 0.0)], one_way),
            2: ([(200.0, 0.0), (200.0, 150.0)], two_way),  # north: a left turn
            3: ([(200.0, 0.0), (350.0, 0.0)], two_way),  # east: straight on
            4: ([(200.0, 0.0), (200.0, -150.0)], two_way),  # south: a right turn
        },
    )


def test_osm__turn_lanes_give_the_target_lanes(tmp_path):
    p, fr = _junction(tmp_path)
    m = load_map(p)
    assert m.map_precision == "approximate"
    r = m.match(_fix(m, fr, 150.0, -1.0, 90.0))
    assert r.lane_count == 4 and r.map_precision == "approximate"
    assert [ln.width_m for ln in r.lanes] == [3.25] * 4
    assert m.guidance(r, 3, maneuver="left").target_lanes == (0, 1)
    g = m.guidance(r, 3, maneuver="left")
    assert (g.action, g.lanes) == ("change_left", 2)
    assert m.guidance(r, 0, maneuver="straight").target_lanes == (2,)
    assert m.guidance(r, 0, maneuver="right").target_lanes == (3,)
    # the snap is onto the synthesised lane centre
    s = m.snap(r, 0)
    assert s.map_precision == "approximate"
    x, y = (float(v) for v in fr.to_local(s.lat_deg, s.lon_deg))
    assert y == pytest.approx(1.5 * 3.25, abs=0.01)  # the way in the middle of 4 lanes


def test_osm__untagged_junction_edges_turn(tmp_path):
    p, fr = _osm(
        tmp_path,
        {
            1: ([(0.0, 0.0), (200.0, 0.0)], {"highway": "primary", "lanes": "3", "oneway": "yes"}),
            2: ([(200.0, 0.0), (200.0, 150.0)], {"highway": "residential"}),
            3: (
                [(200.0, 0.0), (350.0, 0.0)],
                {"highway": "primary", "lanes": "3", "oneway": "yes"},
            ),
            4: ([(200.0, 0.0), (200.0, -150.0)], {"highway": "residential"}),
        },
    )
    m = load_map(p)
    r = m.match(_fix(m, fr, 150.0, 0.0, 90.0))
    assert m.guidance(r, 1, maneuver="left").target_lanes == (0,)
    assert m.guidance(r, 1, maneuver="right").target_lanes == (2,)
    assert m.guidance(r, 1, maneuver="straight").target_lanes == (0, 1, 2)
    # residential without lanes: one lane each way
    r2 = m.match(_fix(m, fr, 201.5, 100.0, 0.0))
    assert r2.lane_count == 1 and r2.lanes[0].width_m == 3.0


def test_osm__counts_widths_and_placement(tmp_path):
    p, fr = _osm(
        tmp_path,
        {
            1: (
                [(0.0, 0.0), (300.0, 0.0)],
                {"highway": "primary", "lanes": "3", "lanes:forward": "2", "lanes:backward": "1"},
            ),
            2: (
                [(0.0, 100.0), (300.0, 100.0)],
                {"highway": "tertiary", "lanes": "2", "oneway": "yes", "placement": "right_of:1"},
            ),
            3: (
                [(0.0, 200.0), (300.0, 200.0)],
                {"highway": "residential", "lanes": "2", "width": "10"},
            ),
            4: (
                [(0.0, 300.0), (300.0, 300.0)],
                {"highway": "primary", "lanes": "2", "oneway": "-1", "width:lanes": "3.5|2.5"},
            ),
        },
    )
    m = load_map(p)
    fwd = m.match(_fix(m, fr, 150.0, -2.0, 90.0))
    back = m.match(_fix(m, fr, 150.0, 3.0, 270.0))
    assert (fwd.lane_count, back.lane_count) == (2, 1)
    # 3 lanes of 3.25 m, the way in the middle (edges at +-4.875 m): the backward lane is
    # the leftmost third, centred at +3.25 m
    x, y = (float(v) for v in fr.to_local(*_ll(m.snap(back, 0))))
    assert y == pytest.approx(3.25, abs=0.01)
    # placement=right_of:1: the way is the right edge of the first forward lane
    r = m.match(_fix(m, fr, 150.0, 100.0, 90.0))
    ys = [float(fr.to_local(*_ll(m.snap(r, k)))[1]) - 100.0 for k in range(r.lane_count)]
    assert ys == pytest.approx([1.5, -1.5], abs=0.01)
    # width=10 over 2 lanes
    r = m.match(_fix(m, fr, 150.0, 198.0, 90.0))
    assert r.lane_count == 1 and r.lanes[0].width_m == 5.0
    # oneway=-1 drives west; width:lanes from the left in travel direction
    r = m.match(_fix(m, fr, 150.0, 300.0, 270.0))
    assert r.lane_count == 2 and [ln.width_m for ln in r.lanes] == [3.5, 2.5]
    assert m.match(_fix(m, fr, 150.0, 300.0, 90.0)) is None
    assert all(ln.can_change_left for ln in r.lanes[1:])  # OSM: unknown marking = crossable


def _ll(s):
    return s.lat_deg, s.lon_deg


def test_osm__no_roads_lists_the_formats(tmp_path):
    p, _ = _osm(tmp_path, {1: ([(0.0, 0.0), (10.0, 0.0)], {"highway": "footway"})})
    with pytest.raises(MapLoadError, match="supported map formats: Lanelet2 OSM"):
        load_map(p)


# ---------------------------------------------------------------------------------------
# Helsinki


@pytest.fixture(scope="module")
def helsinki():
    return load_map(need(HELSINKI))


def _tagged_ways():
    import osmium

    out = {}
    for w in osmium.FileProcessor(str(HELSINKI)):
        if w.is_way() and "highway" in w.tags:
            out[w.id] = dict(w.tags)
    return out


def test_helsinki__lane_counts_match_the_tags(helsinki):
    from mapmatch.osm_lanes import DRIVABLE_HIGHWAYS

    ways = _tagged_ways()
    lanes_of: dict[int, dict[str, int]] = {}
    for lid in helsinki.lane_ids:
        if ">" in lid:
            continue
        way_piece, rest = lid.split(":")
        wid = int(way_piece[1:].split(".")[0])
        key = way_piece + ":" + rest[0]
        lanes_of.setdefault(wid, {})
        lanes_of[wid][key] = lanes_of[wid].get(key, 0) + 1
    warned = {int(w.split()[1].rstrip(":")) for w in helsinki.warnings if w.startswith("way ")}
    checked = mismatched = 0
    for wid, t in ways.items():
        if "lanes" not in t or t["highway"] not in DRIVABLE_HIGHWAYS or wid not in lanes_of:
            continue
        n = int(t["lanes"]) - int(t.get("lanes:both_ways", 0))
        # every piece of the way carries the tagged count (both directions together)
        pieces: dict[str, int] = {}
        for key, k in lanes_of[wid].items():
            piece = key.split(":")[0]
            pieces[piece] = pieces.get(piece, 0) + k
        checked += 1
        if set(pieces.values()) != {n}:
            mismatched += 1
            assert wid in warned, (wid, t, pieces)
    assert checked > 550
    assert mismatched <= 0.02 * checked


def test_helsinki__turn_lanes_targets(helsinki):
    """Way 22906936 (Mannerheimintie area, one-way, turn:lanes=left|left|through|through)."""
    lane0 = "w22906936.1:f0"
    c = helsinki.lane_geometry(lane0).centerline_m
    k = len(c) // 2
    d = c[k + 1] - c[k]
    lat, lon = helsinki.to_wgs84(*c[k])
    r = helsinki.match(
        GnssFix(lat, lon, heading_deg=float(np.degrees(np.arctan2(d[0], d[1]))), accuracy_m=1.0)
    )
    assert r.lane_count == 4 and r.lanes[0].id == lane0
    assert helsinki.guidance(r, 3, maneuver="left").target_lanes == (0, 1)
    assert helsinki.guidance(r, 0, maneuver="straight").target_lanes == (2, 3)


# ---------------------------------------------------------------------------------------
# The lane graph through junctions and split ways


def _roads_after_junction(m, lane_id: str) -> set[str]:
    """Carriageways (lane id up to the lane index) that the connectors leaving
    ``lane_id`` lead into."""
    out = set()
    for c in m.lane_info(lane_id).successors:
        for s in m.lane_info(c).successors:
            out.add(s.rstrip("0123456789"))
    return out


def test_osm__every_arm_of_a_crossing_reaches_the_other_three(tmp_path):
    """Regression: the outgoing carriageways narrowed for one arriving carriageway were
    reused for the next one at the same node, so the second arm lost the reverse
    direction of the first (here its straight-on road)."""
    two_way = {"highway": "residential"}
    p, _ = _osm(
        tmp_path,
        {
            1: ([(0.0, 0.0), (100.0, 0.0)], two_way),  # west arm
            2: ([(100.0, 0.0), (200.0, 0.0)], two_way),  # east arm
            3: ([(100.0, 0.0), (100.0, 100.0)], two_way),  # north arm
            4: ([(100.0, 0.0), (100.0, -100.0)], two_way),  # south arm
        },
    )
    m = load_map(p)
    arriving = {"w1.0:f": "w1.0:b", "w2.0:b": "w2.0:f", "w3.0:b": "w3.0:f", "w4.0:b": "w4.0:f"}
    leaving = set(arriving.values())
    for a, own_reverse in arriving.items():
        assert _roads_after_junction(m, f"{a}0") == leaving - {own_reverse}, a


def _succ(m, lane_id: str) -> tuple[str, ...]:
    return tuple(sorted(m.lane_info(lane_id).successors))


def _split(tmp_path, lanes_a: int, lanes_b: int, turn_a: str | None, turn_b: str | None):
    """One one-way road split mid-road into two ways (no junction at the node)."""
    a = {"highway": "primary", "oneway": "yes", "lanes": str(lanes_a)}
    b = {"highway": "primary", "oneway": "yes", "lanes": str(lanes_b)}
    if turn_a:
        a["turn:lanes"] = turn_a
    if turn_b:
        b["turn:lanes"] = turn_b
    p, _ = _osm(
        tmp_path, {1: ([(0.0, 0.0), (100.0, 0.0)], a), 2: ([(100.0, 0.0), (200.0, 0.0)], b)}
    )
    return load_map(p)


@pytest.mark.parametrize(
    ("lanes_a", "lanes_b", "turn_a", "turn_b", "want"),
    [
        # same count: lane k goes on as lane k
        (3, 3, None, None, [("w2.0:f0",), ("w2.0:f1",), ("w2.0:f2",)]),
        # a lane added, untagged: on the right, the right lane branches into it
        (2, 3, None, None, [("w2.0:f0",), ("w2.0:f1", "w2.0:f2")]),
        # a left-turn pocket opens (turn:lanes on the wider way): on the left
        (2, 3, None, "left|through|through", [("w2.0:f0", "w2.0:f1"), ("w2.0:f2",)]),
        # a lane ends, untagged: the right lane joins its neighbour
        (3, 2, None, None, [("w2.0:f0",), ("w2.0:f1",), ("w2.0:f1",)]),
        # the left lane merges to the right (turn:lanes on the ending way)
        (3, 2, "merge_to_right|through|through", None, [("w2.0:f0",), ("w2.0:f0",), ("w2.0:f1",)]),
    ],
)
def test_osm__split_way_continues_lane_to_lane(tmp_path, lanes_a, lanes_b, turn_a, turn_b, want):
    m = _split(tmp_path, lanes_a, lanes_b, turn_a, turn_b)
    assert [_succ(m, f"w1.0:f{i}") for i in range(lanes_a)] == want
    # every lane of the second way is reached: no lane starts out of nowhere
    assert all(m.lane_info(f"w2.0:f{j}").predecessors for j in range(lanes_b))


def test_osm__turn_connectors_span_the_carriageway_they_join(tmp_path):
    """A left turn from the one lane that serves it into a road of two lanes: the turn's
    connectors are that road's two lanes (its lane count, each continuing into its lane),
    not one connector answered as a carriageway of one lane (a certain lane inside a
    junction)."""
    one_way3 = {"highway": "primary", "oneway": "yes", "lanes": "3"}
    two_way4 = {"highway": "primary", "lanes": "4"}
    p, _ = _osm(
        tmp_path,
        {
            1: ([(0.0, 0.0), (200.0, 0.0)], one_way3),
            2: ([(200.0, 0.0), (350.0, 0.0)], one_way3),
            3: ([(200.0, 0.0), (200.0, 150.0)], two_way4),  # north: the left turn
            4: ([(200.0, 0.0), (200.0, -150.0)], two_way4),  # south: the right turn
        },
    )
    m = load_map(p)
    left = [c for c in m.lane_info("w1.0:f0").successors if ">w3.0:f" in c]
    assert sorted(left) == ["w1.0:f0>w3.0:f0", "w1.0:f0>w3.0:f1"]
    c = m.lane_geometry("w1.0:f0>w3.0:f1").centerline_m
    k = len(c) // 2
    d = c[k + 1] - c[k]
    lat, lon = m.to_wgs84(*c[k])  # the map's own local frame
    r = m.match(GnssFix(lat, lon, heading_deg=float(np.degrees(np.arctan2(d[0], d[1])))))
    assert r.road_id == "w1.0:f>w3.0:f"
    assert r.lane_count == 2
    assert [ln.successors for ln in r.lanes] == [("w3.0:f0",), ("w3.0:f1",)]
    # the right turn from the right lane likewise spans the south road's two lanes
    right = [c for c in m.lane_info("w1.0:f2").successors if ">w4.0:f" in c]
    assert sorted(right) == ["w1.0:f2>w4.0:f0", "w1.0:f2>w4.0:f1"]


def test_helsinki__every_turn_reaches_every_lane_it_joins(helsinki):
    """No connector carriageway narrower than the road it leads into: each turn at each
    junction of the extract reaches all of that road's lanes."""
    lanes_of: dict[str, set[str]] = {}
    reached: dict[tuple[str, str], set[str]] = {}
    for lid in helsinki.lane_ids:
        if ">" in lid:
            src, dst = lid.split(">")
            reached.setdefault((src.rstrip("0123456789"), dst.rstrip("0123456789")), set()).add(dst)
        else:
            lanes_of.setdefault(lid.rstrip("0123456789"), set()).add(lid)
    assert len(reached) > 1000
    assert all(dsts == lanes_of[b] for (_a, b), dsts in reached.items())
