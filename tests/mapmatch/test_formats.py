"""The format dispatcher: every refusal lists the formats; plain OSM, .osm_xy and .xodr are
told apart by content; HDMap.contains; parse_origin."""

from __future__ import annotations

import numpy as np
import pytest

from mapmatch import HDMap, MapLoadError, load_map, parse_origin
from mapmatch.demo_map import demo_map_path

from .conftest import MAPS, need

LIST = "supported map formats: Lanelet2 OSM (.osm); INTERACTION Lanelet2 in metres (.osm_xy); ASAM OpenDRIVE"


@pytest.mark.parametrize(
    ("name", "content"),
    [
        ("x.shp", b"\x00\x00\x27\x0a binary"),
        ("x.xml", b"<kml><Document/></kml>"),
        ("x.osm", b""),
        ("x.osm", b"<osm version='0.6'><node id='1' lat='1' lon='1'/></osm>"),
        ("x", b"<svg/>"),
        ("x.geojson", b"[1, 2]"),
        ("x.osm_xy", b"<osm_xy><node id='1' x='1' y='2'/></osm_xy>"),
    ],
)
def test_load_map__refusals_list_the_formats(tmp_path, name, content):
    p = tmp_path / name
    p.write_bytes(content)
    with pytest.raises(MapLoadError) as ei:
        load_map(p)
    assert LIST in str(ei.value) and str(p) in str(ei.value)


def test_load_map__plain_osm_with_lanes_is_read_as_roads(tmp_path):
    from mapmatch.frame import LocalFrame

    fr = LocalFrame.tmerc(48.0, 11.0)
    nodes = []
    for k, x in enumerate((0.0, 100.0, 200.0), start=1):
        lat, lon = fr.to_wgs84(x, 0.0)
        nodes.append(f"<node id='{k}' lat='{float(lat):.9f}' lon='{float(lon):.9f}'/>")
    p = tmp_path / "street.osm"
    p.write_text(
        "<osm version='0.6'>" + "".join(nodes) + "<way id='5'><nd ref='1'/><nd ref='2'/>"
        "<nd ref='3'/><tag k='highway' v='primary'/><tag k='lanes' v='3'/>"
        "<tag k='oneway' v='yes'/></way></osm>"
    )
    m = load_map(p)
    assert m.map_precision == "approximate" and m.max_lane_count == 3


def test_load_map__osm_xy_equals_its_osm_twin():
    base = MAPS / "interaction" / "maps" / "DR_USA_Intersection_EP0"
    a = load_map(need(base.with_suffix(".osm")))
    b = load_map(need(base.with_suffix(".osm_xy")))
    assert a.lane_ids == b.lane_ids and a.frame_kind == b.frame_kind == "utm31-origin"
    for lid in a.lane_ids[:20]:
        ca, cb = a.lane_geometry(lid).centerline_m, b.lane_geometry(lid).centerline_m
        # the .osm's pseudo lat/lon carry 1e-9 deg (~0.1 mm); the .osm_xy 1e-5 m
        np.testing.assert_allclose(ca, cb, atol=0.01)


def test_hdmap__contains_and_bounds():
    m = HDMap.load(demo_map_path())
    x0, y0, x1, y1 = m.bounds_m
    assert x1 - x0 > 100 and y1 - y0 > 100
    lat, lon = m.to_wgs84(0.5 * (x0 + x1), 0.5 * (y0 + y1))
    far_lat, far_lon = m.to_wgs84(x1 + 150.0, y1)
    near_lat, near_lon = m.to_wgs84(x1 + 50.0, y1)
    assert m.contains(lat, lon) and m.contains(near_lat, near_lon)
    assert not m.contains(far_lat, far_lon)
    got = m.contains(np.array([lat, far_lat]), np.array([lon, far_lon]))
    assert got.tolist() == [True, False]
    assert "lat " in m.bounds_text() and " m x " in m.bounds_text()
    assert HDMap.load(m) is m


def test_parse_origin__forms_and_errors():
    assert parse_origin("57.7, 11.97") == (57.7, 11.97)
    for bad in ("57.7", "a,b", "91,0", "1,2,3"):
        with pytest.raises(ValueError, match="map origin"):
            parse_origin(bad)
