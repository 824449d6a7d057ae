"""Track readers and validation: CSV, GPX, GeoJSON; row-naming errors; derived headings."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from service.batch.errors import TrackError
from service.batch.geo import enu_m, headings_deg, lateral_errors_m
from service.batch.tracks import parse_time_s, read_track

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
    with pytest.raises(TrackError, match=r"missing column\(s\) timestamp"):
        read_track(_write(tmp_path, "t.csv", "lat,lon\n49,8\n"))


def test_read_csv__real_trace_without_times_is_refused() -> None:
    p = SHARED / "mappymatch" / "sample_trace_1.csv"
    if not p.exists():
        pytest.skip("shared GNSS data absent")
    with pytest.raises(TrackError, match="missing column.*timestamp.*latitude, longitude"):
        read_track(p)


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


def test_read_gpx__real_file_without_times_is_refused() -> None:
    p = SHARED / "leuvenmapmatching" / "route.gpx"
    if not p.exists():
        pytest.skip("shared GNSS data absent")
    with pytest.raises(TrackError, match="none of the 65 fixes.*point 1.*timestamp"):
        read_track(p)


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
