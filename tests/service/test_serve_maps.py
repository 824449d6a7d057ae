"""POST /localize on the new map formats: an OpenDRIVE map placed with an origin and a
plain OpenStreetMap road map, both built in code; a fix off the map."""

from __future__ import annotations

import pytest

from mapmatch import load_map
from mapmatch.frame import LocalFrame

from .conftest import make_client

ORIGIN = (52.52, 13.405)


def _xodr(tmp_path):
    lane = (
        '<lane id="{i}" type="driving"><link/><width sOffset="0" a="3.5" b="0" c="0" d="0"/>'
        '<roadMark sOffset="0" type="broken"/></lane>'
    )
    p = tmp_path / "carla_like.xodr"
    p.write_text(
        '<OpenDRIVE><header revMajor="1" revMinor="4"><geoReference><![CDATA[+proj=tmerc '
        "+lat_0=0 +lon_0=0 +k=1 +x_0=0 +y_0=0 +datum=WGS84 +units=m]]></geoReference></header>"
        '<road id="1" length="300" junction="-1"><link/><planView><geometry s="0" x="0" y="0" '
        'hdg="0" length="300"><line/></geometry></planView><lanes><laneSection s="0"><left>'
        + lane.format(i=1)
        + '</left><center><lane id="0" type="none"><roadMark sOffset="0" type="solid"/></lane>'
        "</center><right>"
        + lane.format(i=-1)
        + lane.format(i=-2)
        + "</right></laneSection></lanes></road></OpenDRIVE>"
    )
    return p


def _osm(tmp_path):
    fr = LocalFrame.tmerc(*ORIGIN)
    nodes = []
    for k, x in enumerate((0.0, 150.0, 300.0), start=1):
        lat, lon = fr.to_wgs84(x, 0.0)
        nodes.append(f"<node id='{k}' lat='{float(lat):.9f}' lon='{float(lon):.9f}'/>")
    p = tmp_path / "street.osm"
    p.write_text(
        "<osm version='0.6'>" + "".join(nodes) + "<way id='9'><nd ref='1'/><nd ref='2'/>"
        "<nd ref='3'/><tag k='highway' v='primary'/><tag k='lanes' v='2'/>"
        "<tag k='oneway' v='yes'/></way></osm>"
    )
    return p, fr


def _post(c, jpeg, lat, lon, heading=90.0):
    return c.post(
        "/localize",
        files={"image": ("f.jpg", jpeg, "image/jpeg")},
        data={"lat": str(lat), "lon": str(lon), "heading": str(heading), "accuracy": "2"},
    )


def test_localize__opendrive_map_placed_at_an_origin(tmp_path, predictor, jpeg_bytes):
    m = load_map(_xodr(tmp_path), origin=ORIGIN)
    lat, lon = m.to_wgs84(150.0, -5.25)  # centre of lane -2, driving east
    with make_client(predictor, m) as c:
        r = _post(c, jpeg_bytes, lat, lon)
        assert r.status_code == 200, r.text
        body = r.json()
        assert body["position"] is not None
        assert body["position"]["road_id"] == "1:0:R"
        assert body["position"]["lane_id"] in ("1:0:-1", "1:0:-2")
        assert body["lane"]["lane_count"] == 2
        assert body["position"]["map_precision"] == "surveyed"
        # 5 km away: no position, and the answer says the fix is off the map
        far = m.to_wgs84(5000.0, 0.0)
        r = _post(c, jpeg_bytes, *far)
        assert r.status_code == 200
        b = r.json()
        assert b["position"] is None
        assert any("outside the map" in w for w in b["warnings"]), b["warnings"]


def test_localize__openstreetmap_roads(tmp_path, predictor, jpeg_bytes):
    p, fr = _osm(tmp_path)
    m = load_map(p)
    lat, lon = fr.to_wgs84(150.0, -1.6)
    with make_client(predictor, m) as c:
        r = _post(c, jpeg_bytes, float(lat), float(lon))
        assert r.status_code == 200, r.text
        body = r.json()
        assert body["position"]["road_id"].startswith("w9.")
        assert body["lane"]["lane_count"] == 2
        assert body["position"]["map_precision"] == "approximate"


@pytest.mark.parametrize("name", ["x.xodr", "x.osm"])
def test_localize__map_errors_do_not_reach_clients(tmp_path, name):
    from mapmatch import MapLoadError

    (tmp_path / name).write_text("<nonsense/>")
    with pytest.raises(MapLoadError, match="supported map formats"):
        load_map(tmp_path / name)


def test_app_loads_an_opendrive_map_with_its_origin_itself(tmp_path, predictor, jpeg_bytes):
    """Each ``serve --workers N`` process builds its app from the environment and loads the
    map there: OpenDRIVE (not only Lanelet2) and the origin must reach it."""
    from fastapi.testclient import TestClient

    from service.http.app import create_app
    from service.http.server import child_environment
    from service.settings import Settings

    xodr = _xodr(tmp_path)
    parent = Settings(map_path=xodr, map_origin=ORIGIN, workers=2, secret="s" * 32)
    env = child_environment(parent, None)
    assert env["LANENAV_MAP_ORIGIN"]
    child = Settings(
        map_path=env["LANENAV_MAP_PATH"],
        map_origin=env["LANENAV_MAP_ORIGIN"],
        model_threads=1,
        secret="s" * 32,
    )
    assert child.map_origin == ORIGIN
    m = load_map(xodr, origin=ORIGIN)
    lat, lon = m.to_wgs84(150.0, -5.25)
    with TestClient(create_app(child, predictor=predictor), raise_server_exceptions=False) as c:
        r = _post(c, jpeg_bytes, lat, lon)
        assert r.status_code == 200, r.text
        assert r.json()["position"]["road_id"] == "1:0:R"
