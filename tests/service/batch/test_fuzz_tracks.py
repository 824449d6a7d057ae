"""Property-based fuzz of the track readers (Hypothesis): whatever a file holds, reading it
either gives a track or raises :class:`TrackError` (which ``lanenav correct`` prints as one
line, exit 2), never another exception, within a time bound (Hypothesis' deadline) and a
memory bound (the peak that ``tracemalloc`` sees, numpy's arrays included)."""

from __future__ import annotations

import json
import tempfile
import tracemalloc
from pathlib import Path

from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from service.batch.errors import TrackError
from service.batch.tracks import Track, read_track
from service.limits import TrackLimits

#: Small enough to be reached by generated files, so that the refusals are exercised too.
LIMITS = TrackLimits(
    max_bytes=200_000, max_fixes=300, max_abs_time_s=4_102_444_800.0, split_gap_s=300.0
)
#: Peak memory of one read of a file of at most LIMITS.max_bytes.
MAX_PEAK_BYTES = 64 * 2**20

FUZZ = settings(
    max_examples=120,
    deadline=5000,  # ms per example, a loaded machine included; quadratic code blows it
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
)

_numbers = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True).map(repr),
    st.integers(min_value=-(10**20), max_value=10**20).map(str),
    st.sampled_from(["1e308", "-1e308", "1714564800", "0", "49.0", "8.4", "nan", "-0"]),
)
_times = st.one_of(
    _numbers,
    st.datetimes().map(lambda d: d.isoformat()),
    st.sampled_from(["9999-12-31T23:59:59Z", "0001-01-01T00:00:00+01:00", "2024-05-01 12:00"]),
)
_junk = st.text(min_size=0, max_size=30)
_field = st.one_of(_numbers, _times, _junk, st.just("x" * 140_000))
_header = st.lists(
    st.sampled_from(
        ["timestamp", "time", "timestamp_ms", "lat", "lon", "latitude", "lng", "heading",
         "course", "accuracy", "hacc", "image", "x", "y", "psi_rad", "track_id", "junk", ""]
    ),
    min_size=0,
    max_size=8,
)  # fmt: skip


def _read(name: str, content: str | bytes) -> None:
    """Write ``content`` and read it; the properties are asserted here."""
    with tempfile.TemporaryDirectory() as tmp:
        p = Path(tmp) / name
        if isinstance(content, str):
            p.write_text(content, encoding="utf-8", errors="surrogatepass")
        else:
            p.write_bytes(content)
        tracemalloc.start()
        try:
            track = read_track(p, limits=LIMITS)
        except TrackError as e:
            assert str(e) and "\n" not in str(e)  # one line for the command line
            track = None
        finally:
            _, peak = tracemalloc.get_traced_memory()
            tracemalloc.stop()
        assert peak < MAX_PEAK_BYTES, f"{peak} bytes to read {p.stat().st_size}"
        if track is not None:
            assert isinstance(track, Track) and track.usable
            assert len(track.fixes) <= LIMITS.max_fixes
            assert all(abs(f.t_s) <= LIMITS.max_abs_time_s for f in track.usable)


@FUZZ
@given(header=_header, rows=st.lists(st.lists(_field, max_size=9), max_size=40))
def test_fuzz__csv_reader(header: list[str], rows: list[list[str]]) -> None:
    import csv
    import io

    buf = io.StringIO()
    w = csv.writer(buf)
    w.writerow(header)
    w.writerows(rows)
    _read("t.csv", buf.getvalue())


@FUZZ
@given(data=st.binary(max_size=3000))
def test_fuzz__csv_reader_raw_bytes(data: bytes) -> None:
    _read("t.csv", b"timestamp,lat,lon\n" + data)


_json = st.recursive(
    st.none() | st.booleans() | st.floats() | st.integers() | _junk,
    lambda inner: st.lists(inner, max_size=5) | st.dictionaries(_junk, inner, max_size=5),
    max_leaves=40,
)
_coord = st.one_of(
    st.lists(st.one_of(st.floats(), st.integers(), _junk, st.booleans()), max_size=3),
    st.tuples(
        st.floats(min_value=8.39, max_value=8.41), st.floats(min_value=48.99, max_value=49.01)
    ).map(list),
    _json,
)
_geometry = st.fixed_dictionaries(
    {
        "type": st.sampled_from(
            ["Point", "LineString", "MultiPoint", "MultiLineString", "GeometryCollection",
             "Polygon", ""]
        ),
        "coordinates": st.one_of(_coord, st.lists(_coord, max_size=20),
                                 st.lists(st.lists(_coord, max_size=5), max_size=4)),
    },
    optional={"geometries": st.lists(_json, max_size=3)},
)  # fmt: skip
_feature = st.fixed_dictionaries(
    {"type": st.just("Feature"), "geometry": st.one_of(_geometry, _json)},
    optional={
        "properties": st.one_of(
            st.fixed_dictionaries(
                {}, optional={"coordTimes": st.lists(_times, max_size=20), "time": _times}
            ),
            _json,
        )
    },
)


@FUZZ
@given(
    doc=st.one_of(
        st.fixed_dictionaries(
            {"type": st.just("FeatureCollection"), "features": st.lists(_feature, max_size=5)}
        ),
        _feature,
        _geometry,
        st.lists(st.fixed_dictionaries({"point": _junk, "time": _times}), max_size=10),
        _json,
    ),
    depth=st.sampled_from([0, 0, 0, 50_000]),  # 100 KB: under LIMITS.max_bytes
)
def test_fuzz__geojson_reader(doc, depth: int) -> None:
    text = json.dumps(doc, allow_nan=True)
    if depth:  # nested far deeper than Python's recursion limit
        text = '{"type": "Feature", "geometry": ' + "[" * depth + "]" * depth + "}"
    _read("t.geojson", text)


_attr = st.one_of(_numbers, _junk).map(lambda s: s.replace('"', "").replace("&", ""))
_text = st.one_of(_times, _junk).map(lambda s: s.replace("<", "").replace("&", ""))


@FUZZ
@given(
    points=st.lists(
        st.tuples(st.sampled_from(["trkpt", "rtept", "wpt"]), _attr, _attr, _text, _text),
        max_size=30,
    ),
    garbage=st.sampled_from(["", "<trk>", "</gpx>", "<!DOCTYPE x [<!ENTITY a 'b'>]>"]),
)
def test_fuzz__gpx_reader(points, garbage: str) -> None:
    body = "".join(
        f'<{k} lat="{lat}" lon="{lon}"><time>{t}</time><course>{c}</course></{k}>'
        for k, lat, lon, t, c in points
    )
    _read("t.gpx", f'<?xml version="1.0"?>{garbage}<gpx><trk><trkseg>{body}</trkseg></trk></gpx>')
