"""Track readers and validation: CSV, GPX, GeoJSON; row-naming errors; derived headings."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from service.batch.errors import TrackError
from service.batch.geo import enu_m, headings_deg, lateral_errors_m
from service.batch.tracks import parse_time_s, read_track
from tests.service.capped import ROOT

SHARED = Path(__file__).resolve().parents[3] / ".." / "shared" / "data" / "gnss"


def _write(tmp_path: Path, name: str, text: str) -> Path:
    p = tmp_path / name
    p.write_text(text)
    return p


def test_enu__known_distances() -> None:
    # 0.001 deg of latitude at 49 N is 111.25 km/deg * 1e-3 (WGS84 meridian arc ~ 111.2 m)
    e, n = enu_m(np.array([49.001, 49.0]), np.array([8.4, 8.401]), 49.0, 8.4)
    assert n[0] == pytest.approx(111.2, abs=0.2) and abs(e[0]) < 1e-6
    assert e[1] == pytest.approx(73.1, abs=0.2) and abs(n[1]) < 0.01


def test_headings__east_then_north_and_stationary() -> None:
    e = np.array([0.0, 10.0, 20.0, 20.0, 20.0, 20.0])
    n = np.array([0.0, 0.0, 0.0, 0.1, 10.0, 20.0])
    h = headings_deg(e, n)
    assert h[0] == pytest.approx(90.0) and h[-1] == pytest.approx(0.0)
    assert np.all(np.isfinite(h))


def test_lateral_errors__sign() -> None:
    # reference heading north; a point 2 m west is 2 m to the left
    lat = lateral_errors_m(np.array([-2.0, 3.0]), np.array([5.0, 0.0]), 0.0, 0.0, 0.0)
    np.testing.assert_allclose(lat, [2.0, -3.0])


def test_parse_time__number_iso_and_offset() -> None:
    assert parse_time_s("12.5") == 12.5
    assert parse_time_s("1970-01-01T00:01:00Z") == 60.0
    assert parse_time_s("2014-09-10 06:54:07+0200") == parse_time_s("2014-09-10T04:54:07Z")
    with pytest.raises(ValueError):
        parse_time_s("yesterday")


def test_read_csv__valid_track_derives_headings(tmp_path: Path) -> None:
    rows = ["timestamp,lat,lon,accuracy"]
    for i in range(5):
        rows.append(f"{i},{49.0 + i * 1e-4},8.4,3")
    t = read_track(_write(tmp_path, "t.csv", "\n".join(rows)))
    assert len(t.fixes) == 5 and all(f.usable for f in t.fixes)
    assert all(f.heading_derived for f in t.fixes)
    assert t.fixes[2].heading_deg == pytest.approx(0.0, abs=0.01)
    assert t.fixes[0].accuracy_m == 3.0


def test_read_csv__missing_columns_names_them(tmp_path: Path) -> None:
    with pytest.raises(TrackError, match=r"missing column\(s\) lat"):
        read_track(_write(tmp_path, "t.csv", "timestamp,lon\n0,8\n"))
    with pytest.raises(TrackError, match=r"missing column\(s\) lat, lon.*need --frame map"):
        read_track(_write(tmp_path, "xy.csv", "timestamp,x,y\n0,1,2\n"))


def test_read_csv__real_trace_without_times_assumes_a_speed() -> None:
    p = SHARED / "mappymatch" / "sample_trace_1.csv"
    if not p.exists():
        pytest.skip("shared GNSS data absent")
    t = read_track(p, assumed_speed_mps=5.0)
    assert len(t.usable) == 1053
    assert any("no times" in w and "assumed 5 m/s" in w for w in t.warnings)
    # 5 m/s: the time between two fixes is their distance / 5 (at least 0.1 s)
    f0, f1 = t.fixes[0], t.fixes[1]
    e, n = enu_m(np.array([f1.lat_deg]), np.array([f1.lon_deg]), f0.lat_deg, f0.lon_deg)
    assert f1.t_s - f0.t_s == pytest.approx(max(float(np.hypot(e[0], n[0])) / 5.0, 0.1), rel=1e-6)


def test_read_csv__bad_rows_kept_marked_and_named(tmp_path: Path) -> None:
    text = "\n".join(
        [
            "timestamp,lat,lon,heading,accuracy,image",
            "0,49.0000,8.4,10,3,a.jpg",
            "1,49.0001,8.4,xx,-1,b.jpg",  # bad heading and accuracy: repaired
            "soon,49.0002,8.4,,,c.jpg",  # unparseable time
            "3,95.0,8.4,,,d.jpg",  # latitude out of range
            "3,49.0003,8.4,,,e.jpg",
            "3,49.0003,8.4,,,f.jpg",  # duplicate time
            "2.5,49.00025,8.4,,,g.jpg",  # out of order: sorted
        ]
    )
    t = read_track(_write(tmp_path, "drive.csv", text))
    assert len(t.fixes) == 7
    by_image = {f.image: f for f in t.fixes}
    assert by_image["b.jpg"].usable and by_image["b.jpg"].accuracy_m == 5.0
    assert by_image["b.jpg"].heading_derived
    assert (
        "drive.csv line 4" in by_image["c.jpg"].problem and "timestamp" in by_image["c.jpg"].problem
    )
    assert (
        "drive.csv line 5" in by_image["d.jpg"].problem and "latitude" in by_image["d.jpg"].problem
    )
    assert (
        "duplicate timestamp" in by_image["f.jpg"].problem and "row 5" in by_image["f.jpg"].problem
    )
    times = [f.t_s for f in t.fixes if f.usable]
    assert times == sorted(times) and times == [0, 1, 2.5, 3]
    assert any("line 3" in w and "heading" in w for w in t.warnings)
    assert any("sorted by time" in w for w in t.warnings)


def test_read_gpx__times_course_and_missing_time(tmp_path: Path) -> None:
    gpx = """<?xml version="1.0"?>
<gpx version="1.1" xmlns="http://www.topografix.com/GPX/1/1"><trk><trkseg>
<trkpt lat="49.0" lon="8.4"><time>2024-05-01T12:00:00Z</time></trkpt>
<trkpt lat="49.0001" lon="8.4"><time>2024-05-01T12:00:01Z</time></trkpt>
<trkpt lat="49.0002" lon="8.4"></trkpt>
</trkseg></trk></gpx>"""
    t = read_track(_write(tmp_path, "t.gpx", gpx))
    assert [f.usable for f in t.fixes] == [True, True, False]
    assert "t.gpx point 3" in t.fixes[2].problem
    assert t.fixes[1].t_s - t.fixes[0].t_s == 1.0


def test_read_gpx__real_route_without_times_says_what_it_used() -> None:
    p = SHARED / "leuvenmapmatching" / "route.gpx"
    if not p.exists():
        pytest.skip("shared GNSS data absent")
    t = read_track(p)
    assert len(t.usable) == 65
    assert any("65 trkpt" in w and "1 wpt not used" in w for w in t.warnings)
    assert any("no times" in w for w in t.warnings)
    ts = [f.t_s for f in t.fixes]
    assert ts == sorted(ts) and len(set(ts)) == 65


def test_read_gpx__track_beside_route_points(tmp_path: Path) -> None:
    gpx = """<gpx xmlns="http://www.topografix.com/GPX/1/1">
<rte><rtept lat="1" lon="1"/><rtept lat="1.1" lon="1"/></rte>
<trk><trkseg><trkpt lat="49.0" lon="8.4"><time>2024-05-01T12:00:00Z</time></trkpt>
<trkpt lat="49.0001" lon="8.4"><time>2024-05-01T12:00:01Z</time></trkpt></trkseg></trk></gpx>"""
    t = read_track(_write(tmp_path, "both.gpx", gpx))
    assert [f.lat_deg for f in t.fixes] == [49.0, 49.0001]
    assert any("2 trkpt" in w and "2 rtept not used" in w for w in t.warnings)
    gpx = '<gpx><rte><rtept lat="49" lon="8"/><rtept lat="49.001" lon="8"/></rte></gpx>'
    t = read_track(_write(tmp_path, "route.gpx", gpx))
    assert len(t.usable) == 2 and any("no times" in w for w in t.warnings)


def test_read_barefoot__wkt_points_and_times() -> None:
    p = SHARED / "barefoot" / "x0001-015.json"
    if not p.exists():
        pytest.skip("shared GNSS data absent")
    t = read_track(p)
    assert len(t.usable) == len(t.fixes) > 50
    assert t.fixes[0].lon_deg == pytest.approx(11.56, abs=0.05)
    assert t.fixes[0].lat_deg == pytest.approx(48.16, abs=0.05)
    assert not any("no times" in w for w in t.warnings)
    assert t.fixes[1].t_s - t.fixes[0].t_s > 0


@pytest.mark.parametrize(
    ("doc", "match"),
    [
        ('{"type":"FeatureCollection","features":[5]}', "feature 1: a feature must be an object"),
        (
            '{"type":"FeatureCollection","features":[[5]]}',
            "feature 1: a feature must be an object, got a list",
        ),
        ('{"type":"FeatureCollection","features":5}', "'features' must be a list"),
        (
            '{"type":"Feature","properties":[],"geometry":{"type":"Point","coordinates":[8,49]}}',
            "feature 1: 'properties' must be an object, got a list",
        ),
        (
            '{"type":"Feature","properties":{},"geometry":[1,2]}',
            "feature 1: 'geometry' must be an object, got a list",
        ),
        (
            '{"type":"Feature","properties":{"coordTimes":5},"geometry":{"type":"LineString","coordinates":[[8,49],[8,49.1]]}}',
            "'coordTimes' must be a list",
        ),
        (
            '{"type":"Feature","properties":{},"geometry":{"type":"Polygon","coordinates":[]}}',
            "feature 1: a Polygon is not a track",
        ),
        (
            '{"type":"Feature","properties":{},"geometry":{"type":"LineString","coordinates":5}}',
            "LineString coordinates must be a list",
        ),
        ("[1, 2]", "expected a GeoJSON object, got a list"),
    ],
)
def test_read_geojson__malformed_is_one_line(tmp_path: Path, doc: str, match: str) -> None:
    with pytest.raises(TrackError, match=match) as ei:
        read_track(_write(tmp_path, "bad.geojson", doc))
    assert "bad.geojson" in str(ei.value) and "\n" not in str(ei.value)


def test_read_geojson__short_coordinates_are_marked(tmp_path: Path) -> None:
    doc = (
        '{"type":"Feature","properties":{"coordTimes":[0,1,2]},"geometry":{"type":"LineString",'
        '"coordinates":[[8.4,49.0],[8.4],[8.4,49.0002]]}}'
    )
    t = read_track(_write(tmp_path, "s.geojson", doc))
    assert [f.usable for f in t.fixes] == [True, False, True]
    assert "s.geojson feature 1 point 2: a position needs [lon, lat]" in t.fixes[1].problem


def test_read_geojson__multi_geometries_are_read(tmp_path: Path) -> None:
    ml = (
        '{"type":"Feature","properties":{"coordTimes":[[0,1],[2,3]]},"geometry":'
        '{"type":"MultiLineString","coordinates":[[[8.4,49.0],[8.4,49.0001]],[[8.4,49.0002],[8.4,49.0003]]]}}'
    )
    t = read_track(_write(tmp_path, "ml.geojson", ml))
    assert [f.t_s for f in t.fixes] == [0, 1, 2, 3]
    assert any("parts of Multi" in w for w in t.warnings)
    mp = '{"type":"MultiPoint","coordinates":[[8.4,49.0],[8.4,49.0001]]}'
    t = read_track(_write(tmp_path, "mp.geojson", mp))
    assert len(t.usable) == 2
    gc = (
        '{"type":"Feature","properties":{},"geometry":{"type":"GeometryCollection","geometries":'
        '[{"type":"Point","coordinates":[8.4,49.0]},{"type":"LineString","coordinates":[[8.4,49.0001],[8.4,49.0002]]}]}}'
    )
    t = read_track(_write(tmp_path, "gc.geojson", gc))
    assert len(t.usable) == 3


def test_read_csv__map_frame_vehicle_tracks(tmp_path: Path) -> None:
    text = "track_id,frame_id,timestamp_ms,agent_type,x,y,vx,vy,psi_rad\n" + "\n".join(
        f"{v},{k},{100 * k},car,{10.0 * k},{5.0 * v},1,0,{0.0 if v == 1 else 1.5707963}"
        for v in (1, 2)
        for k in range(1, 6)
    )
    p = _write(tmp_path, "veh.csv", text)
    with pytest.raises(
        TrackError, match="holds 2 vehicles \\(track_id 1, 2\\); choose one with --track-id"
    ):
        read_track(p, frame="map", to_wgs84=lambda x, y: (49.0 + y * 1e-5, 8.4 + x * 1e-5))
    with pytest.raises(TrackError, match="needs the map"):
        read_track(p, frame="map", track_id="1")
    t = read_track(
        p, frame="map", to_wgs84=lambda x, y: (49.0 + y * 1e-5, 8.4 + x * 1e-5), track_id="2"
    )
    assert len(t.usable) == 5
    assert t.fixes[1].t_s - t.fixes[0].t_s == pytest.approx(0.1)
    assert t.fixes[0].lat_deg == pytest.approx(49.0 + 10.0 * 1e-5)
    assert t.fixes[0].heading_deg == pytest.approx(0.0, abs=1e-4)  # psi = pi/2: north
    assert not t.fixes[0].heading_derived
    with pytest.raises(TrackError, match="no vehicle with track_id 7"):
        read_track(p, frame="map", to_wgs84=lambda x, y: (0.0, 0.0), track_id="7")


def test_check_on_map__off_map_track_names_bounds(tmp_path: Path) -> None:
    from mapmatch import load_map
    from mapmatch.demo_map import demo_map_path
    from service.batch.tracks import OffMapError, check_on_map

    m = load_map(demo_map_path())
    lat, lon = m.to_wgs84(0.0, 0.0)
    far = "timestamp,lat,lon\n0,10.0,10.0\n1,10.0001,10.0\n"
    t = read_track(_write(tmp_path, "far.csv", far))
    with pytest.raises(
        OffMapError,
        match="far.csv: the track lies outside the map .*track lat 10.000000..10.000100.*map lat",
    ):
        check_on_map(t, m)
    half = f"timestamp,lat,lon\n0,{lat},{lon}\n1,10.0,10.0\n"
    t = read_track(_write(tmp_path, "half.csv", half))
    assert check_on_map(t, m) == [f"1 of 2 fixes lie outside the map {m.name} ({m.bounds_text()})"]


def test_read_geojson__points_with_time(tmp_path: Path) -> None:
    doc = (
        '{"type":"FeatureCollection","features":['
        '{"type":"Feature","properties":{"time":0},"geometry":{"type":"Point","coordinates":[8.4,49.0]}},'
        '{"type":"Feature","properties":{"time":1},"geometry":{"type":"Point","coordinates":[8.4001,49.0]}}]}'
    )
    t = read_track(_write(tmp_path, "t.geojson", doc))
    assert len(t.usable) == 2 and t.fixes[0].heading_deg == pytest.approx(90.0, abs=0.1)


def test_read_track__unusable_files(tmp_path: Path) -> None:
    with pytest.raises(TrackError, match="not found"):
        read_track(tmp_path / "nope.csv")
    with pytest.raises(TrackError, match="empty"):
        read_track(_write(tmp_path, "e.csv", ""))
    with pytest.raises(TrackError, match="not a readable GPX"):
        read_track(_write(tmp_path, "b.gpx", "<gpx><trk>"))


def _headings_by_scan(e: np.ndarray, n: np.ndarray, min_step_m: float = 0.5) -> np.ndarray:
    """The definition of ``headings_deg``, point by point (the old, quadratic code)."""
    count = e.size
    out = np.full(count, np.nan)
    for i in range(count):
        j = i + 1
        while j < count and np.hypot(e[j] - e[i], n[j] - n[i]) < min_step_m:
            j += 1
        k = i - 1
        while k >= 0 and np.hypot(e[k] - e[i], n[k] - n[i]) < min_step_m:
            k -= 1
        a, b = (k if k >= 0 else i), (j if j < count else i)
        if np.hypot(e[b] - e[a], n[b] - n[a]) >= min_step_m:
            out[i] = np.degrees(np.arctan2(e[b] - e[a], n[b] - n[a])) % 360.0
    known = np.flatnonzero(np.isfinite(out))
    if known.size:
        prev = np.maximum.accumulate(np.where(np.isfinite(out), np.arange(count), -1))
        fill = np.where(prev >= 0, out[np.maximum(prev, 0)], out[known[0]])
        out = np.where(np.isfinite(out), out, fill)
    return out


@pytest.mark.parametrize("seed", range(6))
def test_headings__vectorised_equals_the_pointwise_definition(seed: int) -> None:
    # drives with noise, stops (repeated points) and turns; a 0.3 m random walk
    rng = np.random.default_rng(seed)
    m = 400
    speed = np.where(rng.random(m) < 0.3, 0.0, rng.uniform(0.2, 3.0, m))
    turn = np.cumsum(rng.normal(0.0, 0.1, m))
    steps = np.c_[speed * np.sin(turn), speed * np.cos(turn)] + rng.normal(0, 0.05, (m, 2)) * (
        speed[:, None] > 0
    )
    if seed % 3 == 2:
        steps = rng.normal(0.0, 0.3, (m, 2))
    p = np.cumsum(steps, axis=0)
    got, want = headings_deg(p[:, 0], p[:, 1]), _headings_by_scan(p[:, 0], p[:, 1])
    np.testing.assert_array_equal(np.isnan(got), np.isnan(want))
    np.testing.assert_allclose(got[~np.isnan(got)], want[~np.isnan(want)], atol=1e-9)


def test_read_csv__standing_car_of_200k_rows_reads_in_bounded_time(tmp_path: Path) -> None:
    # 200 000 fixes of one point: the old heading scan was quadratic (10 000 rows > 120 s)
    rows = ["timestamp,lat,lon"] + [f"{i * 0.1:.1f},50.93748,6.96186" for i in range(200_000)]
    p = _write(tmp_path, "standing.csv", "\n".join(rows) + "\n")
    code = (
        "import sys; from service.batch.tracks import read_track; "
        f"t = read_track({str(p)!r}); print(len(t.fixes), t.fixes[-1].heading_deg)"
    )
    r = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=60, cwd=ROOT
    )
    assert r.returncode == 0, r.stderr[-2000:]
    assert r.stdout.split() == ["200000", "None"]  # no movement: no heading to derive


def test_read_csv__speed_column_kept_bad_one_warned_missing_derived(tmp_path: Path) -> None:
    rows = ["timestamp,lat,lon,speed"]
    speeds = ["8.5", "", "-3", "9"]
    for i, v in enumerate(speeds):
        rows.append(f"{i},{49.0 + i * 1e-4},8.4,{v}")
    t = read_track(_write(tmp_path, "t.csv", "\n".join(rows)))
    f = t.fixes
    assert f[0].speed_mps == 8.5 and not f[0].speed_derived
    assert f[3].speed_mps == 9.0
    # 1e-4 deg of latitude a second: 11.1 m/s, derived from the neighbours
    assert f[1].speed_derived and f[1].speed_mps == pytest.approx(11.12, abs=0.05)
    assert f[2].speed_derived and any("line 4" in w and "speed" in w for w in t.warnings)


def test_read_gpx__speed_element_and_extension(tmp_path: Path) -> None:
    gpx = """<?xml version="1.0"?>
<gpx version="1.1" xmlns="http://www.topografix.com/GPX/1/1"
 xmlns:gpxtpx="http://www.garmin.com/xmlschemas/TrackPointExtension/v2"><trk><trkseg>
<trkpt lat="49.0" lon="8.4"><time>2024-05-01T12:00:00Z</time><speed>4.25</speed></trkpt>
<trkpt lat="49.0001" lon="8.4"><time>2024-05-01T12:00:01Z</time><extensions>
<gpxtpx:TrackPointExtension><gpxtpx:speed>7.5</gpxtpx:speed></gpxtpx:TrackPointExtension>
</extensions></trkpt>
<trkpt lat="49.0002" lon="8.4"><time>2024-05-01T12:00:02Z</time></trkpt>
</trkseg></trk></gpx>"""
    t = read_track(_write(tmp_path, "t.gpx", gpx))
    assert [f.speed_mps for f in t.fixes[:2]] == [4.25, 7.5]
    assert t.fixes[2].speed_derived and t.fixes[2].speed_mps == pytest.approx(11.12, abs=0.05)
