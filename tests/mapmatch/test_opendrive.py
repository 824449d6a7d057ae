"""OpenDRIVE: closed-form geometry per type, lanes/marks/links on maps built in code, and the
closed-form esmini roads (straight, r = 100 m curve, circle) checked exactly."""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET

import mpmath
import numpy as np
import pytest

from mapmatch import HDMap, MapLoadError, load_map
from mapmatch.opendrive import Geometry, parse_geometry

from .conftest import SHARED, need

ODR = SHARED / "data" / "maps" / "opendrive"


def _geom(xml: str) -> Geometry:
    return parse_geometry(ET.fromstring(xml))


# ---------------------------------------------------------------------------------------
# geometry types


def test_geometry__line_closed_form():
    g = _geom('<geometry s="0" x="10" y="-5" hdg="0.5" length="100"><line/></geometry>')
    ds = np.array([0.0, 12.5, 100.0])
    x, y, h = g.evaluate(ds)
    np.testing.assert_allclose(x, 10 + ds * math.cos(0.5), atol=1e-12)
    np.testing.assert_allclose(y, -5 + ds * math.sin(0.5), atol=1e-12)
    np.testing.assert_allclose(h, 0.5)


def test_geometry__arc_lies_on_its_circle():
    k = 1 / 40.0
    g = _geom(f'<geometry s="0" x="0" y="0" hdg="0" length="200"><arc curvature="{k}"/></geometry>')
    ds = np.linspace(0, 200, 17)
    x, y, h = g.evaluate(ds)
    # left turn from the origin heading east: centre (0, 40)
    np.testing.assert_allclose(np.hypot(x, y - 40.0), 40.0, atol=1e-9)
    np.testing.assert_allclose(h, ds * k, atol=1e-12)
    # quarter circle after pi/2 * r
    x, y, _ = g.evaluate(np.array([math.pi / 2 * 40.0]))
    np.testing.assert_allclose([x[0], y[0]], [40.0, 40.0], atol=1e-9)


def test_geometry__spiral_matches_fresnel_integrals():
    """A clothoid from curvature 0: x = sqrt(pi/c) C(s sqrt(c/pi)), y likewise with S."""
    L, k1 = 120.0, 1 / 30.0
    c = k1 / L
    g = _geom(
        f'<geometry s="0" x="0" y="0" hdg="0" length="{L}">'
        f'<spiral curvStart="0" curvEnd="{k1}"/></geometry>'
    )
    ds = np.array([0.0, 7.3, 50.0, 99.9, 120.0])
    x, y, h = g.evaluate(ds)
    a = math.sqrt(math.pi / c)
    xr = [float(a * mpmath.fresnelc(s * math.sqrt(c / math.pi))) for s in ds]
    yr = [float(a * mpmath.fresnels(s * math.sqrt(c / math.pi))) for s in ds]
    np.testing.assert_allclose(x, xr, atol=1e-9)
    np.testing.assert_allclose(y, yr, atol=1e-9)
    np.testing.assert_allclose(h, 0.5 * c * ds**2, atol=1e-12)


def test_geometry__spiral_with_start_curvature_and_constant_curvature():
    # constant curvature: the spiral is an arc
    sp = _geom(
        '<geometry s="0" x="3" y="4" hdg="1" length="80">'
        '<spiral curvStart="0.02" curvEnd="0.02"/></geometry>'
    )
    arc = _geom(
        '<geometry s="0" x="3" y="4" hdg="1" length="80"><arc curvature="0.02"/></geometry>'
    )
    ds = np.linspace(0, 80, 9)
    for a, b in zip(sp.evaluate(ds), arc.evaluate(ds), strict=True):
        np.testing.assert_allclose(a, b, atol=1e-9)
    # decreasing curvature from k0 to k1: heading = k0 s + (k1 - k0) s^2 / (2 L)
    g = _geom(
        '<geometry s="0" x="0" y="0" hdg="0" length="50">'
        '<spiral curvStart="-0.04" curvEnd="0.01"/></geometry>'
    )
    _, _, h = g.evaluate(np.array([50.0]))
    assert h[0] == pytest.approx(-0.04 * 50 + 0.05 * 50 / 2, abs=1e-12)


def test_geometry__poly3_maps_s_by_arc_length():
    # v = 0.5 u: a straight line at atan(0.5); s along it is u * sqrt(1.25)
    g = _geom(
        '<geometry s="0" x="0" y="0" hdg="0" length="100"><poly3 a="0" b="0.5" c="0" d="0"/></geometry>'
    )
    ds = np.array([0.0, 40.0, 100.0])
    x, y, h = g.evaluate(ds)
    u = ds / math.sqrt(1.25)
    np.testing.assert_allclose(x, u, atol=1e-9)
    np.testing.assert_allclose(y, 0.5 * u, atol=1e-9)
    np.testing.assert_allclose(h, math.atan(0.5), atol=1e-12)
    # curved: consecutive points are the requested arc length apart
    g = _geom(
        '<geometry s="0" x="0" y="0" hdg="0.3" length="60"><poly3 a="0" b="0" c="0.01" d="-1e-4"/></geometry>'
    )
    ds = np.linspace(0, 60, 2401)
    x, y, _ = g.evaluate(ds)
    assert np.hypot(np.diff(x), np.diff(y)).sum() == pytest.approx(60.0, abs=1e-3)


def test_geometry__parampoly3_both_ranges():
    # u = p, v = 0 over arcLength: a line; normalized: u = L p
    g = _geom(
        '<geometry s="0" x="1" y="2" hdg="0" length="30"><paramPoly3 aU="0" bU="1" cU="0" dU="0" '
        'aV="0" bV="0" cV="0" dV="0" pRange="arcLength"/></geometry>'
    )
    x, y, _ = g.evaluate(np.array([0.0, 30.0]))
    np.testing.assert_allclose(x, [1.0, 31.0], atol=1e-12)
    g = _geom(
        '<geometry s="0" x="0" y="0" hdg="1.5707963267948966" length="30"><paramPoly3 aU="0" '
        'bU="30" cU="0" dU="0" aV="0" bV="0" cV="6" dV="0" pRange="normalized"/></geometry>'
    )
    x, y, h = g.evaluate(np.array([30.0]))
    # end point (u, v) = (30, 6) rotated by 90 deg: (-6, 30); tangent (30, 12) rotated
    np.testing.assert_allclose([x[0], y[0]], [-6.0, 30.0], atol=1e-9)
    assert h[0] == pytest.approx(math.pi / 2 + math.atan2(12, 30), abs=1e-12)


def test_geometry__bad_element_is_named():
    with pytest.raises(ValueError, match="unknown geometry"):
        _geom('<geometry s="0" x="0" y="0" hdg="0" length="1"><clothoid/></geometry>')
    with pytest.raises(ValueError, match="lacks 'length'"):
        _geom('<geometry s="0" x="0" y="0" hdg="0"><line/></geometry>')


# ---------------------------------------------------------------------------------------
# maps built in code


def _lane(
    lid: int,
    typ: str = "driving",
    w: str = 'a="3.5" b="0" c="0" d="0"',
    mark: str = "",
    link: str = "",
) -> str:
    rm = f'<roadMark sOffset="0" type="{mark}"/>' if mark else ""
    return f'<lane id="{lid}" type="{typ}"><link>{link}</link><width sOffset="0" {w}/>{rm}</lane>'


def _road(
    rid,
    x,
    y,
    hdg,
    length,
    left,
    right,
    center_mark="solid",
    rule="",
    link="",
    junction="-1",
    offset="",
):
    rule_attr = f' rule="{rule}"' if rule else ""
    return (
        f'<road id="{rid}" length="{length}" junction="{junction}"{rule_attr}><link>{link}</link>'
        f'<planView><geometry s="0" x="{x}" y="{y}" hdg="{hdg}" length="{length}"><line/>'
        f'</geometry></planView><lanes>{offset}<laneSection s="0"><left>{"".join(left)}</left>'
        f'<center><lane id="0" type="none"><roadMark sOffset="0" type="{center_mark}"/></lane>'
        f"</center><right>{''.join(right)}</right></laneSection></lanes></road>"
    )


def _xodr(tmp_path, roads: list[str], junctions: str = "", geo: str = "", name="t.xodr"):
    g = f"<geoReference><![CDATA[{geo}]]></geoReference>" if geo else ""
    p = tmp_path / name
    p.write_text(
        '<?xml version="1.0"?><OpenDRIVE><header revMajor="1" revMinor="6">'
        f"{g}</header>{''.join(roads)}{junctions}</OpenDRIVE>"
    )
    return p


GEO = "+proj=tmerc +lat_0=48.0 +lon_0=11.0 +k=1 +x_0=0 +y_0=0 +ellps=WGS84 +units=m"


def test_opendrive__lanes_offsets_widths_and_marks(tmp_path):
    """2 + 3 lanes, a lane offset of 1 m, a widening lane; marks decide lane changes."""
    right = [
        _lane(-1, mark="broken"),
        _lane(-2, w='a="3.0" b="0.01" c="0" d="0"', mark="solid broken"),
        _lane(-3, mark="solid"),
        _lane(-4, "shoulder"),
    ]
    left = [_lane(1, mark="broken"), _lane(2, mark="solid")]
    offset = '<laneOffset s="0" a="1.0" b="0" c="0" d="0"/>'
    p = _xodr(tmp_path, [_road("7", 0, 0, 0, 100, left, right, "solid", offset=offset)], geo=GEO)
    m = HDMap.load(p)
    assert not any("placement assumed" in w for w in m.warnings)
    assert sorted(m.lane_ids) == sorted(f"7:0:{i}" for i in (2, 1, -1, -2, -3))
    # lane -1 spans t in [1 - 3.5, 1]: centre at y = -0.75; drives east (right-hand traffic)
    g = m.lane_geometry("7:0:-1")
    np.testing.assert_allclose(g.centerline_m[:, 1], -0.75, atol=1e-9)
    assert g.centerline_m[-1, 0] > g.centerline_m[0, 0]
    # lane -2 widens from 3.0 to 4.0 m; inner border at t = -2.5
    g2 = m.lane_geometry("7:0:-2")
    np.testing.assert_allclose(g2.width_m[[0, -1]], [3.0, 4.0], atol=1e-6)
    np.testing.assert_allclose(g2.left_m[:, 1], -2.5, atol=1e-9)
    # lane 1 drives west: its left (south) border is the inner one at t = 1
    g1 = m.lane_geometry("7:0:1")
    assert g1.centerline_m[-1, 0] < g1.centerline_m[0, 0]
    np.testing.assert_allclose(g1.left_m[:, 1], 1.0, atol=1e-9)
    np.testing.assert_allclose(g1.right_m[:, 1], 4.5, atol=1e-9)
    info = {i: m.lane_info(f"7:0:{i}") for i in (2, 1, -1, -2, -3)}
    # -1 | -2 broken (owned by -1): both ways; -2 | -3 "solid broken": solid on -2's side
    assert info[-1].can_change_right and info[-2].can_change_left
    assert not info[-2].can_change_right and info[-3].can_change_left
    assert not info[-1].can_change_left  # opposite direction beyond the centre line
    # lane 1 drives west: lane 2 (north) is on its right, across lane 1's broken mark
    assert info[1].can_change_right and info[1].right_ids == ("7:0:2",)
    assert not info[1].can_change_left  # the solid centre line, and no lane there
    assert info[2].can_change_left and not info[2].can_change_right
    assert g2.left_marking == "line_thin:dashed" and g2.right_marking == "line_thin:solid_dashed"
    # cross-section left to right in travel direction
    lat, lon = m.to_wgs84(50.0, -4.0)
    r = m.match(__import__("mapmatch").GnssFix(lat, lon, heading_deg=90.0, accuracy_m=1.0))
    assert [ln.id for ln in r.lanes] == ["7:0:-1", "7:0:-2", "7:0:-3"]
    assert r.nearest_lane_index == 1
    assert r.heading_deg == pytest.approx(90.0 + math.degrees(math.atan(0.005)), abs=1e-6)


def test_opendrive__left_hand_traffic_and_explicit_lane_change(tmp_path):
    right = [_lane(-1), _lane(-2)]
    left = [
        _lane(1)
        .replace("<roadMark", "<roadMark")
        .replace("</lane>", '<roadMark sOffset="0" type="solid" laneChange="increase"/></lane>'),
        _lane(2),
    ]
    p = _xodr(tmp_path, [_road("1", 0, 0, 0, 60, left, right, rule="LHT")], geo=GEO)
    m = HDMap.load(p)
    g1, gm1 = m.lane_geometry("1:0:1"), m.lane_geometry("1:0:-1")
    assert g1.centerline_m[-1, 0] > g1.centerline_m[0, 0]  # left lanes drive along s
    assert gm1.centerline_m[-1, 0] < gm1.centerline_m[0, 0]
    # LHT, driving east on the north side: lane 2 (outer, north) is the left lane
    np.testing.assert_allclose(g1.left_m[:, 1], 3.5, atol=1e-9)
    assert m.lane_info("1:0:1").left_ids == ("1:0:2",)
    # solid, but laneChange="increase": from lane 1 towards lane 2 only
    assert m.lane_info("1:0:1").can_change_left
    assert not m.lane_info("1:0:2").can_change_right


def test_opendrive__links_through_a_junction(tmp_path):
    """Road 1 (east) -> junction 100 (connecting road 10) -> road 2; travel-direction links
    for both directions."""
    r1 = _road(
        "1",
        0,
        0,
        0,
        50,
        [_lane(1, link='<predecessor id="1"/>')],
        [_lane(-1)],
        link='<successor elementType="junction" elementId="100"/>',
    )
    r10 = _road(
        "10",
        50,
        0,
        0,
        10,
        [_lane(1, link='<predecessor id="1"/><successor id="1"/>')],
        [_lane(-1, link='<predecessor id="-1"/><successor id="-1"/>')],
        link='<predecessor elementType="road" elementId="1" contactPoint="end"/>'
        '<successor elementType="road" elementId="2" contactPoint="start"/>',
        junction="100",
    )
    r2 = _road(
        "2",
        60,
        0,
        0,
        50,
        [_lane(1, link='<predecessor id="1"/>')],
        [_lane(-1, link='<predecessor id="-1"/>')],
        link='<predecessor elementType="junction" elementId="100"/>',
    )
    j = (
        '<junction id="100"><connection id="0" incomingRoad="1" connectingRoad="10" '
        'contactPoint="start"><laneLink from="-1" to="-1"/><laneLink from="1" to="1"/>'
        "</connection></junction>"
    )
    m = HDMap.load(_xodr(tmp_path, [r1, r10, r2], j, geo=GEO))
    assert m.lane_info("1:0:-1").successors == ("10:0:-1",)
    assert m.lane_info("10:0:-1").successors == ("2:0:-1",)
    assert m.lane_info("2:0:-1").predecessors == ("10:0:-1",)
    # the other direction runs 2 -> 10 -> 1
    assert m.lane_info("2:0:1").successors == ("10:0:1",)
    assert m.lane_info("10:0:1").successors == ("1:0:1",)
    assert m.lane_info("1:0:1").successors == ()


def test_opendrive__placeholder_georeference_uses_the_given_origin(tmp_path):
    carla = "+proj=tmerc +lat_0=0 +lon_0=0 +k=1 +x_0=0 +y_0=0 +datum=WGS84 +units=m"
    p = _xodr(tmp_path, [_road("1", 0, 0, 0, 50, [_lane(1)], [_lane(-1)])], geo=carla)
    m = load_map(p, origin=(52.52, 13.405))
    assert any("placement assumed" in w for w in m.warnings)
    lat, lon = m.to_wgs84(0.0, 0.0)
    assert (lat, lon) == pytest.approx((52.52, 13.405), abs=1e-9)
    # x east: 100 m east is 100 m in the local frame
    x, y = m.to_local(52.52, 13.405 + 100 / (111_320 * math.cos(math.radians(52.52))))
    assert x == pytest.approx(100.0, abs=0.5) and abs(y) < 0.01
    m0 = load_map(p)
    assert any("--map-origin" in w for w in m0.warnings)
    # a real projection is used as is
    m1 = load_map(
        _xodr(tmp_path, [_road("1", 0, 0, 0, 50, [_lane(1)], [_lane(-1)])], geo=GEO, name="g.xodr")
    )
    assert m1.to_wgs84(0.0, 0.0) == pytest.approx((48.0, 11.0), abs=1e-9)


def test_opendrive__errors_name_the_road(tmp_path):
    p = tmp_path / "bad.xodr"
    p.write_text('<OpenDRIVE><header/><road id="5" length="10"><planView/></road></OpenDRIVE>')
    with pytest.raises(MapLoadError, match="road 5: no planView geometry"):
        HDMap.load(p)
    p.write_text("<OpenDRIVE><header/></OpenDRIVE>")
    with pytest.raises(MapLoadError, match="no <road>"):
        HDMap.load(p)


# ---------------------------------------------------------------------------------------
# closed-form esmini roads


def test_esmini__straight_500m_exact():
    m = load_map(need(ODR / "esmini" / "straight_500m.xodr"))
    assert sorted(m.lane_ids) == ["1:0:-1", "1:0:1"]
    g = m.lane_geometry("1:0:-1")
    np.testing.assert_allclose(g.centerline_m[:, 1], -3.07 / 2, atol=1e-9)
    assert g.centerline_m[0, 0] == pytest.approx(0.0) and g.centerline_m[-1, 0] == pytest.approx(
        500.0
    )
    np.testing.assert_allclose(g.width_m, 3.07, atol=1e-9)
    g = m.lane_geometry("1:0:1")
    np.testing.assert_allclose(g.centerline_m[:, 1], 3.07 / 2, atol=1e-9)
    assert g.centerline_m[0, 0] == pytest.approx(500.0)  # drives west
    assert not m.lane_info("1:0:-1").can_change_right  # solid edge line


def _raw_centres(path):
    from mapmatch.loading import read_raw_map

    return {ln.id: ln.centerline_m for ln in read_raw_map(str(need(path))).lanes}


def test_esmini__curve_r100_exact():
    """Sampled centre points lie exactly on the offset curves; the map's densified
    centerline is within the chord error (1 m chords: 1.3 mm) of them."""
    path = ODR / "esmini" / "curve_r100.xodr"
    raw = _raw_centres(path)
    m = load_map(path)
    for lid, r in (("0:0:-1", 100 + 3.07 / 2), ("0:0:1", 100 - 3.07 / 2)):
        for c, tol in ((raw[lid], 1e-6), (m.lane_geometry(lid).centerline_m, 2e-3)):
            on_arc = (c[:, 0] > 500 + 1e-6) & (c[:, 1] < 100 - 1e-6)
            assert on_arc.sum() > 100
            d = np.hypot(c[on_arc, 0] - 500, c[on_arc, 1] - 100)
            np.testing.assert_allclose(d, r, atol=tol)
            straight = c[:, 0] < 500 - 1e-6
            np.testing.assert_allclose(np.abs(c[straight, 1]), 3.07 / 2, atol=1e-9)
            # final straight heads north along x = 600 +- half a lane
            north = c[:, 1] > 100 + 1e-6
            np.testing.assert_allclose(np.abs(c[north, 0] - 600), 3.07 / 2, atol=1e-6)


def test_esmini__circle_300m_exact():
    path = ODR / "esmini" / "circle_300m.xodr"
    raw = _raw_centres(path)
    k = 20.9439510000000001e-03
    r0 = 1 / k  # reference line: circle through (0, 63) heading east, centre (0, 63 + r0)
    for lid, r in (("1:0:-1", r0 + 3.07 / 2), ("1:0:1", r0 - 3.07 / 2)):
        c = raw[lid]
        np.testing.assert_allclose(np.hypot(c[:, 0], c[:, 1] - 63 - r0), r, atol=1e-6)
        # the full circle: 300 m of reference line, 2 pi r of lane
        length = np.hypot(*np.diff(c, axis=0).T).sum()
        assert length == pytest.approx(300.0 * r / r0, rel=1e-4)
