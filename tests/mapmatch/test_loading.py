"""Loading: errors for bad files, every problem listed, GeoJSON schema, real maps, GnssFix."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from mapmatch import GnssFix, HDMap, MapLoadError
from mapmatch.frame import LocalFrame

from .conftest import MAPS, need

LAT0, LON0 = 48.7758, 9.1829  # a tiny map near Stuttgart, built in code


def _osm(lanelets: list[str], ways: list[str], nodes: list[str]) -> str:
    return (
        "<?xml version='1.0'?>\n<osm version='0.6'>\n"
        + "\n".join(nodes + ways + lanelets)
        + "\n</osm>\n"
    )


def _two_lane_osm(tmp_path, extra_lanelets=(), length=100.0, sub_mid="dashed"):
    """Two same-direction lanes heading east sharing a dashed way; local y = 0, -3.5, -7."""
    fr = LocalFrame.tmerc(LAT0, LON0)
    nodes, ways = [], []
    nid = 1
    for j, y in enumerate((0.0, -3.5, -7.0)):
        refs = []
        for x in np.linspace(0, length, 6):
            lat, lon = fr.to_wgs84(x, y)
            nodes.append(f"<node id='{nid}' lat='{float(lat):.10f}' lon='{float(lon):.10f}' />")
            refs.append(nid)
            nid += 1
        sub = "solid" if j != 1 else sub_mid
        ways.append(
            f"<way id='{100 + j}'>"
            + "".join(f"<nd ref='{r}' />" for r in refs)
            + f"<tag k='type' v='line_thin' /><tag k='subtype' v='{sub}' /></way>"
        )
    rel = (
        "<relation id='{id}'><member type='way' ref='{l}' role='left' />"
        "<member type='way' ref='{r}' role='right' /><tag k='type' v='lanelet' />"
        "<tag k='subtype' v='road' /></relation>"
    )
    lanelets = [
        rel.format(id=1000, l=100, r=101),
        rel.format(id=1001, l=101, r=102),
        *extra_lanelets,
    ]
    p = tmp_path / "two.osm"
    p.write_text(_osm(lanelets, ways, nodes))
    return p, fr


def test_gnssfix__rejects_bad_values_naming_the_field():
    with pytest.raises(ValueError, match="lat_deg"):
        GnssFix(91.0, 0.0)
    with pytest.raises(ValueError, match="lon_deg"):
        GnssFix(0.0, math.nan)
    with pytest.raises(ValueError, match="accuracy_m"):
        GnssFix(0.0, 0.0, accuracy_m=0.0)
    with pytest.raises(ValueError, match="heading_deg"):
        GnssFix(0.0, 0.0, heading_deg=math.inf)
    with pytest.raises(ValueError, match="speed_mps"):
        GnssFix(0.0, 0.0, speed_mps=-1.0)
    assert GnssFix(0.0, 0.0, heading_deg=-90.0).heading_deg == 270.0


def test_load__one_line_errors(tmp_path):
    with pytest.raises(MapLoadError, match="no such file"):
        HDMap.load(tmp_path / "missing-2GB-map.osm")
    (tmp_path / "empty.osm").write_text("")
    with pytest.raises(MapLoadError, match="empty file"):
        HDMap.load(tmp_path / "empty.osm")
    (tmp_path / "x.osm").write_text("hello, not xml")
    with pytest.raises(MapLoadError, match="not an OSM XML file"):
        HDMap.load(tmp_path / "x.osm")
    (tmp_path / "x.txt").write_bytes(b"\x89PNG....")
    with pytest.raises(MapLoadError, match="unknown map format"):
        HDMap.load(tmp_path / "x.txt")
    (tmp_path / "x.geojson").write_text("[1, 2]")
    with pytest.raises(MapLoadError, match="FeatureCollection"):
        HDMap.load(tmp_path / "x.geojson")


def test_load__lists_every_problem(tmp_path):
    bad = [
        "<relation id='2000'><member type='way' ref='999' role='left' /><member type='way' ref='101' role='right' /><tag k='type' v='lanelet' /><tag k='subtype' v='road' /></relation>",
        "<relation id='2001'><member type='way' ref='100' role='left' /><tag k='type' v='lanelet' /><tag k='subtype' v='road' /></relation>",
        "<relation id='2002'><member type='way' ref='100' role='left' /><member type='way' ref='100' role='right' /><tag k='type' v='lanelet' /></relation>",
    ]
    p, _ = _two_lane_osm(tmp_path, bad)
    with pytest.raises(MapLoadError) as ei:
        HDMap.load(p, strict=True)
    probs = ei.value.problems
    assert len(probs) == 3
    assert any("2000" in s and "999 missing" in s for s in probs)
    assert any("2001" in s and "'right'" in s for s in probs)
    m = HDMap.load(p)  # lenient: the two good lanes load, three warnings
    assert len(m.warnings) == 3 and m.lane_ids == ("1000", "1001")


def test_load__neighbours_and_changes_from_shared_marking(tmp_path):
    p, fr = _two_lane_osm(tmp_path)
    m = HDMap.load(p)
    lat, lon = fr.to_wgs84(50.0, -5.0)
    r = m.match(GnssFix(float(lat), float(lon), heading_deg=90.0, accuracy_m=2.0))
    assert [x.id for x in r.lanes] == ["1000", "1001"]
    assert r.nearest_lane_index == 1
    assert r.lateral_offset_m == pytest.approx(0.25, abs=0.01)
    assert r.station_m == pytest.approx(50.0, abs=0.01)
    assert r.lanes[0].width_m == pytest.approx(3.5, abs=0.01)
    assert (r.lanes[0].can_change_left, r.lanes[0].can_change_right) == (False, True)
    assert (r.lanes[1].can_change_left, r.lanes[1].can_change_right) == (True, False)
    # The local frame is metric: 100 m of lane is 100 m, not degrees or Web Mercator.
    g = m.lane_geometry("1000")
    assert np.linalg.norm(np.diff(g.centerline_m, axis=0), axis=1).sum() == pytest.approx(
        100.0, abs=0.01
    )
    assert g.left_marking == "line_thin:solid" and g.right_marking == "line_thin:dashed"
    p2, _ = _two_lane_osm(tmp_path, sub_mid="solid")
    r2 = HDMap.load(p2).match(GnssFix(float(lat), float(lon), heading_deg=90.0))
    assert not r2.lanes[0].can_change_right and not r2.lanes[1].can_change_left


def _geojson(tmp_path, fr):
    feats = []
    for k in range(3):
        y = -1.75 - 3.5 * k
        lat, lon = fr.to_wgs84(np.array([0.0, 60.0, 120.0]), np.full(3, y))
        feats.append(
            {
                "type": "Feature",
                "geometry": {
                    "type": "LineString",
                    "coordinates": np.column_stack([lon, lat]).tolist(),
                },
                "properties": {
                    "lane_id": f"L{k}",
                    "road_id": "main",
                    "lane_index": k,
                    "width_m": 3.5,
                    "left_marking": "solid" if k == 0 else "dashed",
                    "right_marking": "solid" if k == 2 else "dashed",
                },
            }
        )
    p = tmp_path / "lanes.geojson"
    p.write_text(json.dumps({"type": "FeatureCollection", "name": "three", "features": feats}))
    return p


def test_geojson__three_lanes_ordered_and_snapped(tmp_path):
    fr = LocalFrame.tmerc(LAT0, LON0)
    m = HDMap.load(_geojson(tmp_path, fr))
    assert m.name == "three" and m.max_lane_count == 3
    lat, lon = fr.to_wgs84(70.0, -8.0)  # 1.0 m right of L1's centreline (y = -5.25... -8 is in L2)
    r = m.match(GnssFix(float(lat), float(lon), heading_deg=90.0, accuracy_m=2.0))
    assert r.road_id == "main" and [x.id for x in r.lanes] == ["L0", "L1", "L2"]
    assert r.nearest_lane_index == 2
    s = m.snap(r, 0)
    assert s.lateral_correction_m == pytest.approx(8.0 - 1.75, abs=0.02)


def test_geojson__problems_listed(tmp_path):
    p = tmp_path / "bad.geojson"
    p.write_text(
        json.dumps(
            {
                "type": "FeatureCollection",
                "features": [
                    {
                        "type": "Feature",
                        "geometry": {"type": "Point", "coordinates": [0, 0]},
                        "properties": {"lane_id": "a"},
                    },
                    {
                        "type": "Feature",
                        "geometry": {"type": "LineString", "coordinates": [[9, 48], [9.001, 48]]},
                        "properties": {},
                    },
                ],
            }
        )
    )
    with pytest.raises(MapLoadError) as ei:
        HDMap.load(p)
    assert len(ei.value.problems) == 2


def test_frame__round_trip_and_metric_scale():
    fr = LocalFrame.tmerc(LAT0, LON0)
    x, y = fr.to_local(LAT0 + 0.001, LON0 + 0.001)
    # 0.001 deg of latitude is ~111.2 m; of longitude ~111.3 * cos(lat) = 73.3 m.
    assert float(y) == pytest.approx(111.2, abs=0.3)
    assert float(x) == pytest.approx(73.4, abs=0.3)
    lat, lon = fr.to_wgs84(x, y)
    assert float(lat) == pytest.approx(LAT0 + 0.001, abs=1e-9)
    u = LocalFrame.utm31_origin()
    ux, uy = u.to_local(0.0, 0.0)
    assert abs(float(ux)) < 1e-6 and abs(float(uy)) < 1e-6
    ux, uy = u.to_local(0.001, 0.001)
    assert 100 < float(ux) < 120 and 100 < float(uy) < 120


@pytest.mark.parametrize(
    "rel",
    [
        "tactics2d_levelx/H_1_highD_DEU.osm",
        "tactics2d_levelx/I_0_inD_DEU.osm",
        "tactics2d_levelx/R_0_rounD_DEU.osm",
        "interaction/maps/DR_LaneChange_ET0.osm",
        "interaction/maps/DR_USA_Roundabout_FT.osm",
        "interaction/maps/DR_Merging_TR0.osm",
        "jkk_research/GyorUni_lanelet2_map.osm",
        "jkk_research/ZalaZone_SmartCityZone_lanelet2_map_2025_05_21.osm",
        "jkk_research/ZalaZone_Uni_track_full_early.osm",
    ],
)
def test_real_maps__load_and_match_centerline_points(rel):
    m = HDMap.load(need(MAPS / rel))
    ids = m.lane_ids
    assert len(ids) > 3
    hits = 0
    for lid in ids[:: max(1, len(ids) // 10)]:
        g = m.lane_geometry(lid)
        x, y = g.centerline_m[len(g.centerline_m) // 2]
        d = (
            g.centerline_m[len(g.centerline_m) // 2 + 1]
            - g.centerline_m[len(g.centerline_m) // 2 - 1]
        )
        lat, lon = m.to_wgs84(float(x), float(y))
        r = m.match(
            GnssFix(lat, lon, heading_deg=float(np.degrees(np.arctan2(d[0], d[1]))), accuracy_m=2.0)
        )
        hits += r is not None and lid in [x.id for x in r.lanes]
    assert hits >= 0.8 * len(ids[:: max(1, len(ids) // 10)])


def test_real_maps__interaction_frame_matches_osm_xy():
    """INTERACTION pseudo lat/lon -> our frame equals the ``*.osm_xy`` metres."""
    import xml.etree.ElementTree as ET

    osm = need(MAPS / "interaction/maps/DR_DEU_Merging_MT.osm")
    m = HDMap.load(osm)
    assert m.frame_kind == "utm31-origin"
    xy = {n.get("id"): n for n in ET.parse(str(osm) + "_xy").getroot().iter("node")}
    ll = list(ET.parse(osm).getroot().iter("node"))[:20]
    for n in ll:
        x, y = m.to_local(float(n.get("lat")), float(n.get("lon")))
        ref = xy[n.get("id")]
        assert x == pytest.approx(float(ref.get("x")), abs=0.01)
        assert y == pytest.approx(float(ref.get("y")), abs=0.01)
        assert x > 100  # a real distance, not degrees


def test_load__json_that_is_not_geojson_says_what_it_is(tmp_path):
    (tmp_path / "x.json").write_text('{"name": "my road", "lanes": []}')
    with pytest.raises(MapLoadError) as ei:
        HDMap.load(tmp_path / "x.json")
    msg = str(ei.value)
    assert "keys 'name', 'lanes'" in msg and "supported map formats" in msg
    (tmp_path / "y.json").write_text('{"type": "Feature", "geometry": null}')
    with pytest.raises(MapLoadError, match="\"type\": 'Feature'"):
        HDMap.load(tmp_path / "y.json")


def test_load__warnings_are_shown_not_only_counted(tmp_path, caplog):
    import logging

    bad = [
        "<relation id='2000'><member type='way' ref='999' role='left' /><member type='way' ref='101' role='right' /><tag k='type' v='lanelet' /><tag k='subtype' v='road' /></relation>",
        "<relation id='2001'><member type='way' ref='100' role='left' /><tag k='type' v='lanelet' /><tag k='subtype' v='road' /></relation>",
        "<relation id='2002'><member type='way' ref='100' role='left' /><member type='way' ref='100' role='right' /><tag k='type' v='lanelet' /></relation>",
        "<relation id='2003'><member type='way' ref='100' role='left' /><tag k='type' v='lanelet' /><tag k='subtype' v='road' /></relation>",
    ]
    p, _ = _two_lane_osm(tmp_path, bad)
    with caplog.at_level(logging.WARNING, logger="mapmatch.hdmap"):
        m = HDMap.load(p)
    shown = [r.getMessage() for r in caplog.records if r.name == "mapmatch.hdmap"]
    assert len(m.warnings) == 4 and len(shown) == 1
    assert m.warnings[0] in shown[0] and m.warnings[2] in shown[0]
    assert m.warnings[3] not in shown[0] and "1 more: `lanenav map-info" in shown[0]


def test_load__each_warning_is_logged_once(tmp_path, caplog):
    """The readers' problems reach the log once, through HDMap.load, not once more from
    the format reader (a map of 27 problems printed its first one twice)."""
    import logging

    bad = [
        "<relation id='2000'><member type='way' ref='999' role='left' /><member type='way' ref='101' role='right' /><tag k='type' v='lanelet' /><tag k='subtype' v='road' /></relation>",
    ]
    p, _ = _two_lane_osm(tmp_path, bad)
    with caplog.at_level(logging.WARNING, logger="mapmatch"):
        m = HDMap.load(p)
    assert len(m.warnings) == 1
    logged = [r for r in caplog.records if r.levelno >= logging.WARNING]
    assert len(logged) == 1 and m.warnings[0] in logged[0].getMessage()
