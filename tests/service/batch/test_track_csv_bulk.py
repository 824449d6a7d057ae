"""The bulk CSV reader equals the row-by-row one: every field of every fix, every warning.

The references below are ``read_csv`` as it was before the columns were parsed in bulk (one
``_make_fix`` per row) and ``read_track``'s repair of the whole track as it was before it
worked on columns (one ``TrackFix`` per row, rebuilt by ``dataclasses.replace`` for each
repair), kept here verbatim so that any difference in a field, a problem text, a warning or
its order fails a test.
"""

from __future__ import annotations

import csv
import math
from dataclasses import astuple, replace
from datetime import UTC, datetime, timedelta
from pathlib import Path

import numpy as np
import pytest

from service.batch import track_formats as tf
from service.batch import tracks
from service.batch.errors import TrackError
from service.batch.geo import enu_m, headings_deg
from service.limits import TrackLimits

LIMITS = TrackLimits(max_bytes=10**9, max_fixes=10**6, max_abs_time_s=1e10, split_gap_s=30.0)


def _read_by_row(path: Path, warnings: list[str], opt: tf.ReadOptions) -> list[tf.TrackFix]:
    """The row-by-row reader (``read_csv`` of commit f21d481)."""
    header, rows = _csv_rows(path, opt)
    names = [h.strip().lower() for h in header]
    col = tf.csv_columns(path, names, opt.frame, warnings)
    if opt.frame == "map" and opt.to_wgs84 is None:
        raise TrackError(f"{path}: a track in map metres needs the map to place it")

    def get(values: list[str], field: str) -> str | None:
        i = col.get(field)
        return values[i] if i is not None and i < len(values) else None

    rows = _pick_vehicle(path, rows, col, get, opt, warnings)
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


def _csv_rows(path: Path, opt: tf.ReadOptions) -> tuple[list[str], list[tuple[int, list[str]]]]:
    """``_csv_rows`` of commit d4cc4cc: the header and the non-blank rows ``(line number,
    values)``, through the csv module row by row;
    every failure (encoding, an over-long field, too many rows) is a :class:`TrackError`."""
    rows: list[tuple[int, list[str]]] = []
    line_no = 1
    try:
        with path.open(encoding="utf-8-sig", newline="") as f:
            reader = csv.reader(f)
            try:
                header = next(reader)
            except StopIteration:
                raise TrackError(
                    f"{path}: empty file, expected a header with timestamp, lat, lon"
                ) from None
            for line_no, values in enumerate(reader, start=2):
                if "".join(values).strip():  # any(x.strip() ...), in C
                    rows.append((line_no, values))
                    opt.check_count(path, len(rows), "rows")
    except csv.Error as e:  # a field over csv.field_size_limit(), a NUL byte
        raise TrackError(f"{path}: line {line_no + 1}: not readable as CSV ({e})") from e
    except (OSError, UnicodeDecodeError) as e:
        raise TrackError(f"{path}: cannot read track ({e})") from e
    return header, rows


def _pick_vehicle(path, rows, col, get, opt: tf.ReadOptions, warnings: list[str]):
    """``_pick_vehicle`` of commit d4cc4cc: rows of one vehicle when the file holds several (``track_id``, ``case_id``)."""
    if "track_id" not in col:
        if opt.track_id is not None:
            raise TrackError(f"{path}: --track-id given but the file has no track_id column")
        return rows

    def key(values) -> str:
        t = (get(values, "track_id") or "").strip()
        c = (get(values, "case_id") or "").strip() if "case_id" in col else ""
        return f"{tf._num_text(c)}:{tf._num_text(t)}" if c else tf._num_text(t)

    keys = [key(v) for _, v in rows]
    distinct = list(dict.fromkeys(keys))
    if opt.track_id is None:
        if len(distinct) == 1:
            return rows
        raise TrackError(
            f"{path}: holds {len(distinct)} vehicles ({tf._ids_text(distinct)}); "
            "choose one with --track-id"
        )
    want = opt.track_id.strip()
    hit = [k for k in distinct if k == want or k.split(":")[-1] == tf._num_text(want)]
    if not hit:
        raise TrackError(f"{path}: no vehicle with track_id {want} ({tf._ids_text(distinct)})")
    if len(set(hit)) > 1:
        raise TrackError(
            f"{path}: track_id {want} occurs in several cases ({tf._ids_text(hit)}); "
            "give --track-id CASE:TRACK"
        )
    kinds = {
        (get(v, "agent_type") or "") for (_, v), k in zip(rows, keys, strict=True) if k == hit[0]
    }
    warnings.append(
        f"vehicle {hit[0]} of {len(distinct)} in the file"
        + (f" (agent type {', '.join(sorted(kinds))})" if kinds - {""} else "")
    )
    return [r for r, k in zip(rows, keys, strict=True) if k == hit[0]]


def _read_track_by_row(path: Path) -> tracks.Track:
    """``read_track`` of a CSV before it worked on columns (commit d50acce; headings and
    speeds derived with ``dataclasses.replace``, which ``_evolve`` was tested to equal)."""
    opt = tf.ReadOptions("wgs84", None, None, LIMITS)
    warnings: list[str] = []
    fixes = _read_by_row(path, warnings, opt)
    if not fixes:
        raise TrackError(f"{path}: no fixes in the track")
    if all(f.t_s is None for f in fixes):
        fixes = _assume_times(fixes, tf.DEFAULT_ASSUMED_SPEED_MPS, warnings, path.name)
    fixes = _order(fixes, warnings)
    usable = [f for f in fixes if f.usable]
    if not usable:
        raise TrackError(
            f"{path}: none of the {len(fixes)} fixes is usable; first: {fixes[0].problem}"
        )
    bad = len(fixes) - len(usable)
    if bad:
        warnings.append(
            f"{bad} of {len(fixes)} fixes unusable (kept and marked); first: "
            f"{next(f.problem for f in fixes if not f.usable)}"
        )
    fixes = _derive_speeds(_derive_headings(fixes))
    return tracks.Track(path=str(path), fixes=tuple(fixes), warnings=tuple(warnings))


def _assume_times(fixes, speed_mps, warnings, name):
    ok = [i for i, f in enumerate(fixes) if f.usable]
    if not ok:
        return fixes
    lat = np.array([fixes[i].lat_deg for i in ok])
    lon = np.array([fixes[i].lon_deg for i in ok])
    e, n = enu_m(lat, lon, float(lat[0]), float(lon[0]))
    s = np.r_[0.0, np.cumsum(np.hypot(np.diff(e), np.diff(n)))]
    t = np.cumsum(np.r_[0.0, np.maximum(np.diff(s) / speed_mps, 0.1)])
    out = list(fixes)
    for k, i in enumerate(ok):
        out[i] = replace(out[i], t_s=float(t[k]))
    warnings.append(
        f"{name} has no times: its {len(ok)} points are taken in file order at an assumed "
        f"{speed_mps:g} m/s (--assume-speed to change it; add a timestamp column, GPX <time> "
        "or GeoJSON coordTimes for real times)"
    )
    return out


def _order(fixes, warnings):
    keys = []
    last = -math.inf
    for f in fixes:
        if f.t_s is not None:
            last = f.t_s
        keys.append(last)
    first_unsorted = next(
        (fixes[i].row for i in range(1, len(fixes)) if keys[i] < keys[i - 1]), None
    )
    if first_unsorted is not None:
        warnings.append(f"rows not in time order (first at row {first_unsorted}); sorted by time")
    order = sorted(range(len(fixes)), key=lambda i: keys[i])
    out = []
    seen: dict[float, int] = {}
    for i in order:
        f = fixes[i]
        if f.t_s is not None and f.usable:
            if f.t_s in seen:
                f = replace(
                    f,
                    problem=f"row {f.row}: duplicate timestamp {f.t_s} (first at row {seen[f.t_s]})",
                )
            else:
                seen[f.t_s] = f.row
        out.append(f)
    return out


def _derive_headings(fixes):
    idx = [i for i, f in enumerate(fixes) if f.usable]
    if not idx or all(fixes[i].heading_deg is not None for i in idx):
        return fixes
    lat = np.array([fixes[i].lat_deg for i in idx])
    lon = np.array([fixes[i].lon_deg for i in idx])
    e, n = enu_m(lat, lon, float(lat[0]), float(lon[0]))
    h = headings_deg(e, n)
    out = list(fixes)
    for k, i in enumerate(idx):
        if out[i].heading_deg is None and np.isfinite(h[k]):
            out[i] = replace(out[i], heading_deg=float(h[k]), heading_derived=True)
    return out


def _derive_speeds(fixes):
    idx = [i for i, f in enumerate(fixes) if f.usable and f.t_s is not None]
    if len(idx) < 2 or all(fixes[i].speed_mps is not None for i in idx):
        return fixes
    lat = np.array([fixes[i].lat_deg for i in idx])
    lon = np.array([fixes[i].lon_deg for i in idx])
    t = np.array([fixes[i].t_s for i in idx], dtype=np.float64)
    e, n = enu_m(lat, lon, float(lat[0]), float(lon[0]))
    lo = np.maximum(np.arange(len(idx)) - 1, 0)
    hi = np.minimum(np.arange(len(idx)) + 1, len(idx) - 1)
    dist = np.hypot(e[hi] - e[lo], n[hi] - n[lo])
    dt = t[hi] - t[lo]
    out = list(fixes)
    for k, i in enumerate(idx):
        if out[i].speed_mps is None and dt[k] > 0:
            v = float(dist[k] / dt[k])
            if math.isfinite(v):
                out[i] = replace(out[i], speed_mps=v, speed_derived=True)
    return out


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
    new = tf.read_csv(path, w_new, opt).fixes()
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
    # ISO forms read in bulk, and near misses that go row by row (or are refused)
    "2024-05-01T12:00:00Z",
    "2024-05-01 12:00:00.123456-05:30",
    "2024-05-01T12:00:00.1234567Z",
    "2024-02-29T23:59:59.999+23:59",
    "2023-02-29T00:00:00",
    "2024-05-01T24:00:00",
    "2024-05-01T12:00:60Z",
    "2024-05-01T12:00:00+24:00",
    "2024-05-01T12:00:00z",
    "2024-05-01T12:00:00,5",
    "2024-05-01T12:00",
    "2024-05-01",
    "2024-05-01x12:00:00",
    "1969-12-31T23:59:59.9Z",
    "2255-06-01T00:00:00Z",
    "9999-12-31T23:59:59.999999-23:59",
]
_LATS = ["49.0", " 49.00001 ", "", "x", "90", "-90", "90.0001", "nan", "inf", "1e-320", "-0"]
_LONS = ["8.4", "8.40001", "", "y", "180", "-180.5", "nan", "-inf", "0x10", "8_4"]
_HEADINGS = ["", "0", "359.9", "360", "-10", "725.5", "-0.0", "north", "nan", "inf", "1e300"]
_ACCURACIES = ["", "3", "0.5", "0", "-1", "big", "inf", "nan", "1e-300"]
_SPEEDS = ["", "0", "8.5", "150", "150.1", "-3", "fast", "nan", "inf"]
_IMAGES = ["", "a.jpg", "  b.png ", "   "]


#: The zones and fractions of the good ISO times the random tracks are written with.
_ZONES = ["", "Z", "+02:00", "-0530", "+00:00", "-23:59", "+23:59", "+1400"]
_FRACTIONS = ["", ".5", ".25", ".123456", ".000001", ".1234567"]


def _iso_time(rng: np.random.Generator, t_s: float) -> str:
    """``t_s`` (Unix seconds, whole tenths) as an ISO text in a random zone and form."""
    zone = _ZONES[int(rng.integers(len(_ZONES)))]
    sign = -1 if zone.startswith("-") else 1
    digits = zone.replace(":", "")[1:]
    offset_s = sign * (int(digits[:2]) * 3600 + int(digits[2:]) * 60) if digits else 0
    local = datetime.fromtimestamp(t_s, UTC) + timedelta(seconds=offset_s)
    fraction = _FRACTIONS[int(rng.integers(len(_FRACTIONS)))]
    sep = "T" if rng.random() < 0.8 else " "
    return local.strftime(f"%Y-%m-%d{sep}%H:%M:%S") + fraction + zone


def _random_csv(
    rng: np.random.Generator, header: list[str], n: int, messy: float, *, iso: bool = False
) -> str:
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
            elif pool is _TIMES and iso:
                cells.append(_iso_time(rng, 1714564800.0 + 0.1 * k))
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


def _assert_same_track(path: Path) -> tracks.Track:
    ref = _read_track_by_row(path)
    new = tracks.read_track(path, limits=LIMITS)
    assert new.warnings == ref.warnings
    assert len(new.fixes) == len(ref.fixes)
    for a, b in zip(new.fixes, ref.fixes, strict=True):
        assert _same_type_and_value(a, b), (a, b)
    return new


@pytest.mark.parametrize("iso", [False, True])
@pytest.mark.parametrize("messy", [0.0, 0.05, 0.5])
@pytest.mark.parametrize("h", range(len(_HEADERS)))
def test_read_track__equals_row_by_row(tmp_path: Path, h: int, messy: float, iso: bool) -> None:
    # order, duplicates, assumed times and derived headings and speeds, on the same rows
    rng = np.random.default_rng(1000 + 100 * h + int(messy * 10) + iso)
    p = tmp_path / "track.csv"
    p.write_text(_random_csv(rng, _HEADERS[h], 300, messy, iso=iso))
    try:
        ref = _read_track_by_row(p)
    except TrackError as e:
        with pytest.raises(TrackError) as got:
            tracks.read_track(p, limits=LIMITS)
        assert str(got.value) == str(e)
        return
    _assert_same_track(p)
    if iso and messy == 0.0 and _HEADERS[h][0] in ("timestamp", "Time"):
        assert ref.fixes[0].time_text is not None  # the ISO texts are read in bulk


def test_read_track__equals_row_by_row_when_unsorted_with_duplicates(tmp_path: Path) -> None:
    rng = np.random.default_rng(7)
    lines = _random_csv(rng, ["timestamp", "lat", "lon", "speed"], 300, 0.0, iso=True)
    head, *rows = lines.strip().split("\n")
    rows += rows[10:40]  # duplicates of times, after the others
    order = rng.permutation(len(rows))
    p = tmp_path / "shuffled.csv"
    p.write_text("\n".join([head] + [rows[k] for k in order]) + "\n")
    t = _assert_same_track(p)
    assert any("not in time order" in w for w in t.warnings)
    assert sum(bool(f.problem and "duplicate timestamp" in f.problem) for f in t.fixes) >= 20


def test_read_track__equals_row_by_row_without_times(tmp_path: Path) -> None:
    p = tmp_path / "route.csv"
    p.write_text("lat,lon\n" + "\n".join(f"{49.0 + 1e-5 * k},8.4" for k in range(50)) + "\nx,8.4\n")
    t = _assert_same_track(p)
    assert any("has no times" in w for w in t.warnings)


#: year, month, day, hour, minute, second: from below to beyond each range
_ISO_FIELD_RANGES = [(0, 10000), (0, 14), (0, 33), (0, 25), (0, 61), (0, 61)]


def test_iso_times_s__equals_parse_time_s(tmp_path: Path) -> None:
    rng = np.random.default_rng(3)
    texts = [_iso_time(rng, float(t)) for t in rng.uniform(-2e9, 4e9, 2000).round(1)]
    texts += _TIMES + [None, "", " 2024-05-01T12:00:00Z "]
    # every field near and beyond its range, in every form: read exactly or left to parse_time_s
    for _ in range(3000):
        y, mo, d, h, mi, s = (int(rng.integers(lo, hi)) for lo, hi in _ISO_FIELD_RANGES)
        sep = "T T x"[int(rng.integers(5))]
        frac = ["", ".5", ",5", "." + "7" * int(rng.integers(8))][int(rng.integers(4))]
        zone = _ZONES + [
            "z",
            "+24:00",
            "+02",
            f"+{int(rng.integers(30)):02d}:{int(rng.integers(70)):02d}",
        ]
        texts.append(
            f"{y:04d}-{mo:02d}-{d:02d}{sep}{h:02d}:{mi:02d}:{s:02d}{frac}"
            + zone[int(rng.integers(len(zone)))]
        )
    got = tf.iso_times_s(texts)
    read = 0
    for text, v in zip(texts, got.tolist(), strict=True):
        if math.isnan(v):
            continue
        read += 1
        assert v == tf.parse_time_s(text), text
    assert read > 1500  # the common forms are read here, not one by one


def test_bench_map__read_rows_reports_both_readers_and_refuses_bad_counts(capsys) -> None:
    from service.cli import main

    assert main(["bench", "map", "--read-rows", "50"]) == 0
    lines = capsys.readouterr().out.strip().splitlines()
    assert lines[0].split()[:2] == ["times", "rows"]
    assert [ln.split()[:2] for ln in lines[1:]] == [["numeric", "50"], ["iso", "50"]]
    assert main(["bench", "map", "--read-rows", "0"]) == 2
    assert capsys.readouterr().err == "lanenav bench map: --read-rows must be in 1..800000\n"


def test_remainder__is_python_float_modulo() -> None:
    # the bulk reader wraps headings with np.remainder where _make_fix uses %
    rng = np.random.default_rng(5)
    edge = [0.0, -0.0, 360.0, -360.0, 720.0, -1e-300, 1e300, -1e300, 5e-324, -5e-324]
    edge += [359.99999999999994, -359.99999999999994, -1e-14, 1e-14]
    x = np.concatenate([rng.normal(0, 1e3, 20000), rng.normal(0, 1e-12, 2000), edge])
    for v, got in zip(x.tolist(), np.remainder(x, 360.0).tolist(), strict=True):
        want = v % 360.0
        assert (got, math.copysign(1.0, got)) == (want, math.copysign(1.0, want)), v


def test_fix_columns__fixes_are_track_fixes_equal_to_constructed_ones() -> None:
    values = (7, 1.5, 49.0, 8.4, 90.0, 3.0, "a.jpg", True, None, "t", 2.0, False)
    cols = tf.FixColumns(*([v] for v in values))
    (fix,) = cols.fixes()
    want = tf.TrackFix(*values)
    assert type(fix) is tf.TrackFix
    assert fix == want and hash(fix) == hash(want) and repr(fix) == repr(want)
    with pytest.raises(AttributeError):  # still frozen (FrozenInstanceError)
        fix.row = 8


def test_bench_map__read_rows_against_a_baseline_tree_and_refusals(capsys) -> None:
    from service.cli import main

    here = Path(__file__).resolve().parents[3]
    assert (
        main(["bench", "map", "--read-rows", "30", "--baseline", str(here), "--rounds", "1"]) == 0
    )
    lines = capsys.readouterr().out.strip().splitlines()
    assert lines[0].split()[:4] == ["times", "rows", "baseline", "s"]
    assert [ln.split()[:2] for ln in lines[1:]] == [["numeric", "30"], ["iso", "30"]]
    assert all(float(x) > 0 for ln in lines[1:] for x in ln.split()[2:])
    assert main(["bench", "map", "--read-rows", "30", "--baseline", str(here / "docs")]) == 2
    assert "not a lanenav source tree" in capsys.readouterr().err


def test_bench_map__read_rows_profile_goes_to_stderr(capsys) -> None:
    from service.cli import main

    assert main(["bench", "map", "--read-rows", "30", "--profile"]) == 0
    out = capsys.readouterr()
    assert len(out.out.strip().splitlines()) == 3
    assert out.err.count("read_track, ") == 2 and "tottime" in out.err


def test_bench_map__read_rows_profiles_both_trees(capfd) -> None:
    from service.cli import main

    here = str(Path(__file__).resolve().parents[3])
    args = ["bench", "map", "--read-rows", "30", "--baseline", here, "--rounds", "1"]
    assert main([*args, "--profile"]) == 0
    err = capfd.readouterr().err  # the workers' stderr
    for label in ("numeric times, baseline tree", "iso times, this tree"):
        assert f"read_track, {label}:" in err
