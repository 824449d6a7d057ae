"""The bulk CSV reader equals the row-by-row one: every field of every fix, every warning.

The reference below is ``read_csv`` as it was before the columns were parsed in bulk (one
``_make_fix`` per row), kept here verbatim so that any difference in a field, a problem
text, a warning or its order fails a test.
"""

from __future__ import annotations

import math
from dataclasses import astuple, replace
from pathlib import Path

import numpy as np
import pytest

from service.batch import track_formats as tf
from service.batch import tracks
from service.batch.errors import TrackError
from service.limits import TrackLimits

LIMITS = TrackLimits(max_bytes=10**9, max_fixes=10**6, max_abs_time_s=1e10, split_gap_s=30.0)


def _read_by_row(path: Path, warnings: list[str], opt: tf.ReadOptions) -> list[tf.TrackFix]:
    """The row-by-row reader (``read_csv`` of commit f21d481)."""
    header, rows = tf._csv_rows(path, opt)
    names = [h.strip().lower() for h in header]
    col = tf.csv_columns(path, names, opt.frame, warnings)
    if opt.frame == "map" and opt.to_wgs84 is None:
        raise TrackError(f"{path}: a track in map metres needs the map to place it")

    def get(values: list[str], field: str) -> str | None:
        i = col.get(field)
        return values[i] if i is not None and i < len(values) else None

    rows = tf._pick_vehicle(path, rows, col, get, opt, warnings)
    has_time = "timestamp" in col and any((get(v, "timestamp") or "").strip() for _, v in rows)
    t_scale = 1e-3 if "timestamp" in col and names[col["timestamp"]] == "timestamp_ms" else 1.0
    fixes = []
    for line_no, values in rows:
        where = f"{path.name} line {line_no}"
        lat, lon = get(values, "lat"), get(values, "lon")
        if opt.frame == "map":
            lat, lon = tf._map_to_wgs84(get(values, "x"), get(values, "y"), opt)
        heading = get(values, "heading")
        if heading is None and "psi" in col:
            heading = tf._psi_to_heading(get(values, "psi"))
        fixes.append(
            tf._make_fix(
                line_no - 1,
                where,
                get(values, "timestamp"),
                lat,
                lon,
                heading,
                get(values, "accuracy"),
                get(values, "image"),
                warnings,
                need_time=has_time,
                t_scale=t_scale,
                max_abs_time_s=opt.limits.max_abs_time_s,
                speed=get(values, "speed"),
            )
        )
    return fixes


def _same_type_and_value(a: tf.TrackFix, b: tf.TrackFix) -> bool:
    """Equal fields of equal types (a NumPy float would compare equal to a float but print
    and serialise differently), NaN equal to NaN."""
    for x, y in zip(astuple(a), astuple(b), strict=True):
        if type(x) is not type(y):
            return False
        if isinstance(x, float) and math.isnan(x) and math.isnan(y):
            continue
        if x != y:
            return False
    return True


def _assert_same(path: Path, **kw) -> list[tf.TrackFix]:
    opt = tf.ReadOptions(kw.pop("frame", "wgs84"), kw.pop("to_wgs84", None), None, LIMITS)
    w_ref: list[str] = []
    w_new: list[str] = []
    ref = _read_by_row(path, w_ref, opt)
    new = tf.read_csv(path, w_new, opt)
    assert w_new == w_ref
    assert len(new) == len(ref)
    for a, b in zip(new, ref, strict=True):
        assert _same_type_and_value(a, b), (a, b)
    return new


# the values a column of each field may hold: good, blank, bad, out of range, odd spellings
_TIMES = [
    "0",
    "1.5",
    " 2 ",
    "",
    "  ",
    "abc",
    "nan",
    "inf",
    "-inf",
    "1e400",
    "2e10",
    "-2e10",
    "1_000",
    "2024-05-01T12:00:00.5Z",
    " 2024-05-01T12:00:01 ",
    "2014-09-10 06:54:07+0200",
    "2024-13-01T00:00:00",
    "0001-01-01T00:00:00+01:00",
]
_LATS = ["49.0", " 49.00001 ", "", "x", "90", "-90", "90.0001", "nan", "inf", "1e-320", "-0"]
_LONS = ["8.4", "8.40001", "", "y", "180", "-180.5", "nan", "-inf", "0x10", "8_4"]
_HEADINGS = ["", "0", "359.9", "360", "-10", "725.5", "-0.0", "north", "nan", "inf", "1e300"]
_ACCURACIES = ["", "3", "0.5", "0", "-1", "big", "inf", "nan", "1e-300"]
_SPEEDS = ["", "0", "8.5", "150", "150.1", "-3", "fast", "nan", "inf"]
_IMAGES = ["", "a.jpg", "  b.png ", "   "]


def _random_csv(rng: np.random.Generator, header: list[str], n: int, messy: float) -> str:
    pools = {
        "time": _TIMES,
        "timestamp": _TIMES,
        "timestamp_ms": _TIMES,
        "lat": _LATS,
        "latitude": _LATS,
        "lon": _LONS,
        "lng": _LONS,
        "heading": _HEADINGS,
        "course": _HEADINGS,
        "accuracy": _ACCURACIES,
        "hacc": _ACCURACIES,
        "speed": _SPEEDS,
        "velocity": _SPEEDS,
        "image": _IMAGES,
        "file": _IMAGES,
    }
    lines = [",".join(header)]
    for k in range(n):
        cells = []
        for name in header:
            pool = pools.get(name.strip().lower())
            if pool is None:  # an extra column
                cells.append(str(int(rng.integers(100))))
            elif rng.random() < messy:
                cells.append(pool[int(rng.integers(len(pool)))])
            elif pool is _TIMES:
                cells.append(repr(100.0 + 0.1 * k) if rng.random() < 0.8 else f"{k}.25")
            elif pool is _IMAGES:
                cells.append(f"f{k}.jpg")
            else:
                cells.append(pool[int(rng.integers(2))] if pool[0] else pool[1])
        if rng.random() < 0.05:
            cells = cells[: int(rng.integers(len(cells)))]  # a short row
        lines.append(",".join(cells))
        if rng.random() < 0.03:
            lines.append(",,," if rng.random() < 0.5 else "")  # blank rows are skipped
    return "\n".join(lines) + "\n"


_HEADERS = [
    ["timestamp", "lat", "lon"],
    ["Time", "Latitude", "Lng", "Course", "HAcc", "Speed", "File"],
    ["timestamp_ms", "lat", "lon", "heading", "accuracy", "velocity", "Accuracy (m)", "alt"],
    ["lat", "lon", "image"],
    ["t", "lat", "lon", "heading", "speed", "extra", "image"],
]


@pytest.mark.parametrize("messy", [0.0, 0.05, 0.5, 1.0])
@pytest.mark.parametrize("h", range(len(_HEADERS)))
def test_read_csv__bulk_equals_row_by_row(tmp_path: Path, h: int, messy: float) -> None:
    rng = np.random.default_rng(100 * h + int(messy * 10))
    p = tmp_path / "track.csv"
    p.write_text(_random_csv(rng, _HEADERS[h], 400, messy))
    _assert_same(p)


def test_read_csv__bulk_equals_row_by_row_on_every_value(tmp_path: Path) -> None:
    # each listed value once in every field, beside good values in the others
    lines = ["timestamp,lat,lon,heading,accuracy,speed,image"]
    good = ["5", "49.0", "8.4", "", "", "", ""]
    for j, pool in enumerate([_TIMES, _LATS, _LONS, _HEADINGS, _ACCURACIES, _SPEEDS, _IMAGES]):
        for v in pool:
            cells = list(good)
            cells[j] = v
            lines.append(",".join(cells))
    p = tmp_path / "values.csv"
    p.write_text("\n".join(lines) + "\n")
    fixes = _assert_same(p)
    assert any(f.time_text == "2024-05-01T12:00:00.5Z" for f in fixes)  # ISO read in bulk
    assert any(f.problem and "out of range" in f.problem for f in fixes)


def test_read_csv__bulk_equals_row_by_row_in_map_metres(tmp_path: Path) -> None:
    text = "track_id,frame_id,timestamp_ms,agent_type,x,y,vx,vy,psi_rad\n" + "\n".join(
        f"1,{k},{100 * k},car,{10.0 * k},{'' if k == 3 else 5.0},1,0,{'' if k == 4 else 0.3 * k}"
        for k in range(1, 9)
    )
    p = tmp_path / "veh.csv"
    p.write_text(text)
    fixes = _assert_same(p, frame="map", to_wgs84=lambda x, y: (49.0 + y * 1e-5, 8.4 + x * 1e-5))
    assert sum(f.usable for f in fixes) == 7


def test_read_track__derived_fields_equal_dataclasses_replace(tmp_path: Path) -> None:
    p = tmp_path / "drive.csv"
    p.write_text(
        "timestamp,lat,lon,speed\n"
        + "\n".join(f"{k},{49.0 + 1e-5 * k},8.4,{'' if k % 2 else 7.5}" for k in range(20))
    )
    t = tracks.read_track(p, limits=LIMITS)
    assert any(f.speed_derived for f in t.fixes) and any(f.heading_derived for f in t.fixes)
    f = t.fixes[3]
    changes = {"heading_deg": 12.5, "heading_derived": False, "speed_mps": 1.0, "problem": "x"}
    assert astuple(tracks._evolve(f, **changes)) == astuple(replace(f, **changes))


def test_bench_map__read_rows_reports_both_readers_and_refuses_bad_counts(capsys) -> None:
    from service.cli import main

    assert main(["bench", "map", "--read-rows", "50"]) == 0
    lines = capsys.readouterr().out.strip().splitlines()
    assert lines[0].split()[:2] == ["times", "rows"]
    assert [ln.split()[:2] for ln in lines[1:]] == [["numeric", "50"], ["iso", "50"]]
    assert main(["bench", "map", "--read-rows", "0"]) == 2
    assert capsys.readouterr().err == "lanenav bench map: --read-rows must be in 1..800000\n"
