"""The track file formats: CSV, GPX, GeoJSON and barefoot JSON rows into :class:`TrackFix`.

Each reader turns every input row into a :class:`TrackFix` (a row that cannot be used
carries a ``problem`` naming it, never dropped) and adds a warning per repair it made on a
row (a heading out of range wrapped, a bad heading or accuracy replaced).
:mod:`service.batch.tracks` puts the rows together into a :class:`~service.batch.tracks.Track`
and repairs the track as a whole; read a track through its ``read_track``.

Times: a number is seconds (Unix time or any other origin, the track's own clock); a
``timestamp_ms`` column is milliseconds; a text is ISO 8601 (``2024-05-01T12:00:00.5Z``;
without a zone it is read as UTC).
Headings are degrees clockwise from north (``psi_rad``, INTERACTION's yaw counter-clockwise
from x east, is converted); accuracy is the 68 % horizontal radius in metres (as phones report it; docs/TRACKS.md).

Positions: ``lat``/``lon`` columns (WGS84), or with ``frame="map"`` ``x``/``y`` columns in a
map's local metres (INTERACTION vehicle tracks), turned into WGS84 by that map's
``to_wgs84``. A CSV holding several vehicles (a ``track_id`` column, and ``case_id`` in
INTERACTION's prediction files) needs ``track_id`` to pick one.

Bounds (:class:`service.limits.TrackLimits`): a time beyond ``max_abs_time_s`` marks its
row unusable, a track of more than ``max_fixes`` rows or points is refused, and a CSV
field over the csv module's field limit (128 KiB) or a JSON document nested deeper than
Python's recursion limit is a :class:`TrackError` naming the place, never a traceback.
"""

from __future__ import annotations

import json
import logging
import math
import re
import xml.etree.ElementTree as ET
from collections.abc import Callable
from dataclasses import dataclass, fields, replace
from datetime import UTC, datetime
from itertools import repeat
from operator import attrgetter
from pathlib import Path

import numpy as np

from service.batch.csv_table import CsvTable, read_table
from service.batch.errors import TrackError
from service.limits import TrackLimits

log = logging.getLogger(__name__)

DEFAULT_ACCURACY_M = 5.0
#: Speed assumed for tracks without any time (m/s): a city drive.
DEFAULT_ASSUMED_SPEED_MPS = 10.0

# accepted column names (lower case) for each field
_ALIASES: dict[str, tuple[str, ...]] = {
    "timestamp": ("timestamp", "time", "t", "t_s", "timestamp_s", "timestamp_ms"),
    "lat": ("lat", "latitude", "lat_deg"),
    "lon": ("lon", "lng", "long", "longitude", "lon_deg"),
    "heading": ("heading", "heading_deg", "course", "bearing"),
    "accuracy": ("accuracy", "accuracy_m", "acc", "hacc", "horizontal_accuracy"),
    "speed": ("speed", "speed_mps", "speed_m_s", "velocity"),
    "image": ("image", "frame", "file", "filename"),
    "x": ("x", "x_m", "local_x"),
    "y": ("y", "y_m", "local_y"),
    "psi": ("psi_rad", "yaw_rad"),
    "track_id": ("track_id",),
    "case_id": ("case_id",),
}
FRAMES = ("wgs84", "map")
#: Columns known and deliberately not read (INTERACTION's extras, what loggers add): no
#: warning for these. Any other column that no field reads gets one, named.
_KNOWN_UNUSED: frozenset[str] = frozenset(
    (
        "frame_id",
        "agent_type",
        "vx",
        "vy",
        "length",
        "width",
        "speed",
        "speed_mps",
        "altitude",
        "alt",
        "elevation",
        "ele",
        "satellites",
        "provider",
        "hdop",
        "vdop",
        "pdop",
        "id",
    )
)


@dataclass(frozen=True, slots=True)
class TrackFix:
    """One row of the input track.

    ``row``: 1-based data row in the source (CSV: line number minus the header; GPX and
    GeoJSON: point number). ``t_s``: seconds on the track's clock; ``time_text``: the time
    as the source wrote it (outputs write it back in the same format), None where the
    time was assumed or given as a number. ``heading_deg``:
    clockwise from north, ``heading_derived`` True when it was computed from the track.
    ``speed_mps``: speed over ground (m/s, the row's ``speed``, GPX ``<speed>`` or a
    ``speed`` extension), ``speed_derived`` True when it was computed from the track.
    ``image``: the frame named by the row (path as written), if any. ``problem``: why the
    fix cannot be used (None when it can).
    """

    row: int
    t_s: float | None
    lat_deg: float | None
    lon_deg: float | None
    heading_deg: float | None = None
    accuracy_m: float = DEFAULT_ACCURACY_M
    image: str | None = None
    heading_derived: bool = False
    problem: str | None = None
    time_text: str | None = None
    speed_mps: float | None = None
    speed_derived: bool = False

    @property
    def usable(self) -> bool:
        return self.problem is None

    def gnss_fix(self):
        """The row as the lane model's :class:`mapmatch.types.GnssFix` (raises
        ``ValueError``/``TypeError`` on values the fix refuses)."""
        from mapmatch.types import GnssFix

        return GnssFix(
            lat_deg=self.lat_deg,
            lon_deg=self.lon_deg,
            heading_deg=self.heading_deg,
            accuracy_m=self.accuracy_m,
            speed_mps=self.speed_mps,
            t_s=self.t_s,
        )


_FIX_FIELDS = tuple(f.name for f in fields(TrackFix))
_fix_values = attrgetter(*_FIX_FIELDS)


class _UnfrozenFix:
    """:class:`TrackFix`'s layout (the same slots, in the same order) without its frozen
    ``__setattr__``, so that its ``__init__`` stores each field directly. A frozen
    dataclass's ``__init__`` calls ``object.__setattr__`` once a field, in Python: two
    thirds of making 200 000 fixes. :meth:`FixColumns.fixes` makes these and turns each
    into a TrackFix by assigning ``__class__`` (allowed between classes of one layout),
    so no ``_UnfrozenFix`` outlives it. TrackFix has no ``__post_init__`` to skip."""

    __slots__ = _FIX_FIELDS

    def __init__(
        self,
        row,
        t_s,
        lat_deg,
        lon_deg,
        heading_deg,
        accuracy_m,
        image,
        heading_derived,
        problem,
        time_text,
        speed_mps,
        speed_derived,
    ) -> None:
        self.row = row
        self.t_s = t_s
        self.lat_deg = lat_deg
        self.lon_deg = lon_deg
        self.heading_deg = heading_deg
        self.accuracy_m = accuracy_m
        self.image = image
        self.heading_derived = heading_derived
        self.problem = problem
        self.time_text = time_text
        self.speed_mps = speed_mps
        self.speed_derived = speed_derived


# a field added to TrackFix and not here would be left unset, or set under another name
if _UnfrozenFix.__init__.__code__.co_varnames[1:13] != _FIX_FIELDS or hasattr(
    TrackFix, "__post_init__"
):
    raise TypeError("_UnfrozenFix must take TrackFix's fields, in order")


class FixColumns:
    """A track's fixes as columns, one list per :class:`TrackFix` field and named as it:
    what the CSV reader fills and :mod:`service.batch.tracks` orders and completes
    (derived headings and speeds) before each row becomes a :class:`TrackFix`, once.
    Building each fix twice, read and then derived, was a third of a 200 000-row read.
    A working table of one read, so mutable; never kept or passed beyond it."""

    __slots__ = _FIX_FIELDS

    def __init__(self, *columns: list) -> None:
        if len(columns) != len(_FIX_FIELDS) or len({len(c) for c in columns}) > 1:
            raise ValueError(f"expected {len(_FIX_FIELDS)} columns of one length")
        for name, column in zip(_FIX_FIELDS, columns, strict=True):
            setattr(self, name, column)

    @classmethod
    def of(cls, fixes: list[TrackFix]) -> FixColumns:
        if not fixes:
            return cls(*([] for _ in _FIX_FIELDS))
        return cls(*map(list, zip(*map(_fix_values, fixes), strict=True)))

    def __len__(self) -> int:
        return len(self.row)

    def floats(self, name: str) -> np.ndarray:
        """The column ``name`` (floats and None) as float64 (N,), None as NaN."""
        column = getattr(self, name)
        n = len(column)
        if n and column[0] is None and column.count(None) == n:  # a field no row has
            return np.full(n, np.nan)
        return np.fromiter(column, dtype=np.float64, count=n)  # faster than np.array

    def columns(self) -> tuple[list, ...]:
        return tuple(getattr(self, name) for name in _FIX_FIELDS)

    def put(self, k: int, fix: TrackFix) -> None:
        """Row ``k`` becomes ``fix``."""
        for column, value in zip(self.columns(), _fix_values(fix), strict=True):
            column[k] = value

    def take(self, order: list[int]) -> FixColumns:
        """The rows in ``order``."""
        return FixColumns(*(list(map(column.__getitem__, order)) for column in self.columns()))

    def fixes(self) -> list[TrackFix]:
        """The rows as :class:`TrackFix` (made as :class:`_UnfrozenFix`, then turned)."""
        out = list(map(_UnfrozenFix, *self.columns()))
        any(map(setattr, out, repeat("__class__"), repeat(TrackFix)))  # setattr: None
        return out


def parse_time_s(text: str) -> float:
    """Seconds from a number or an ISO 8601 text; raises ``ValueError`` otherwise."""
    s = text.strip()
    if not s:
        raise ValueError("empty")
    try:
        v = float(s)
    except ValueError:
        pass
    else:
        if not math.isfinite(v):
            raise ValueError(f"not finite: {s!r:.60}")
        return v
    # "2014-09-10 06:54:07+0200" -> fromisoformat wants +02:00
    s2 = re.sub(r"([+-]\d\d)(\d\d)$", r"\1:\2", s)
    try:
        dt = datetime.fromisoformat(s2)
        if dt.tzinfo is None:
            dt = dt.replace(tzinfo=UTC)
        return dt.timestamp()
    except (ValueError, OverflowError) as e:  # year 1 minus a zone offset overflows
        raise ValueError(f"not a number or ISO 8601 time: {s!r:.60}") from e


#: The longest ISO text :func:`iso_times_s` reads ("2024-05-01T12:00:00.123456+02:00").
_ISO_MAX_CHARS = 32
#: Rows parsed at a time by :func:`iso_times_s` (a chunk takes 8 MiB).
_ISO_CHUNK_ROWS = 1 << 16
_DAYS_IN_MONTH = np.array([0, 31, 28, 31, 30, 31, 30, 31, 31, 30, 31, 30, 31])


def iso_times_s(texts: list[str | None]) -> np.ndarray:
    """:func:`parse_time_s` of ISO 8601 texts, in bulk: seconds (N,), the same float as
    ``parse_time_s`` gives, where the stripped text has the strict common form
    ``YYYY-MM-DD[T ]HH:MM:SS[.f]`` (1 to 6 fraction digits) with no zone (UTC), ``Z``,
    ``+HH:MM`` or ``+HHMM`` and every field is in range; NaN for every other text, which
    ``parse_time_s`` reads one by one (its other forms, and the ones it refuses).

    Exact, not close: the time is counted in integer microseconds (the proleptic Gregorian
    calendar, as :mod:`datetime`) and divided by 1e6 once, which is what
    ``datetime.timestamp()`` does for an aware time; only counts below 2**53 µs (the year
    2255), where that division is the same in floats, are read here.
    """
    if texts.count(None):
        texts = ["" if t is None else t for t in texts]
    return _iso_stripped_s(list(map(str.strip, texts)))


def _iso_stripped_s(stripped: list[str]) -> np.ndarray:
    """:func:`iso_times_s` of stripped texts."""
    out = np.full(len(stripped), np.nan)
    length = np.fromiter(map(len, stripped), dtype=np.int64, count=len(stripped))
    fits = (length >= 19) & (length <= _ISO_MAX_CHARS)
    rows = np.flatnonzero(fits)
    for start in range(0, rows.size, _ISO_CHUNK_ROWS):
        k = rows[start : start + _ISO_CHUNK_ROWS]
        chunk = stripped[start : start + k.size] if fits.all() else [stripped[i] for i in k]
        try:  # a byte a character, a quarter of the memory the code points take
            chars = np.array(chunk, dtype=f"S{_ISO_MAX_CHARS}").view(np.uint8)
        except UnicodeEncodeError:  # a text that is not ASCII (then not ISO: refused below)
            chars = np.array(chunk, dtype=f"U{_ISO_MAX_CHARS}").view(np.uint32)
        out[k] = _iso_chunk_s(chars.reshape(k.size, _ISO_MAX_CHARS), length[k])
    return out


def _iso_chunk_s(code: np.ndarray, length: np.ndarray) -> np.ndarray:
    """:func:`iso_times_s` of one chunk: ``code`` (N, 32) the texts' code points, zero
    after each text's ``length`` (19 to 32) characters: bytes (uint8) of ASCII texts, or
    code points (uint32)."""
    ok = (code < 128).all(axis=1) if code.dtype != np.uint8 else np.ones(len(code), dtype=bool)
    # the date, the time and the fraction are in the first 26 characters; the zone is
    # read from the end (``tail``)
    c = code[:, :26].astype(np.int16)
    d = c - ord("0")
    digit = (d >= 0) & (d <= 9)
    n = np.arange(c.shape[0])

    def number(*cols: int) -> np.ndarray:
        v = np.zeros(c.shape[0], dtype=np.int64)
        for j in cols:
            v = v * 10 + d[:, j]
        return v

    ok &= digit[:, [0, 1, 2, 3, 5, 6, 8, 9, 11, 12, 14, 15, 17, 18]].all(axis=1)
    for j, sep in ((4, "-"), (7, "-"), (13, ":"), (16, ":")):
        ok &= c[:, j] == ord(sep)
    ok &= (c[:, 10] == ord("T")) | (c[:, 10] == ord(" "))
    # the zone, from the end: none (a digit last), "Z", "+HH:MM" or "+HHMM"
    if length.size and (length == length[0]).all():  # the usual chunk: a slice, no gather
        tail = code[:, length[0] - 6 : length[0]].astype(np.int16)
    else:
        tail = code[n[:, None], length[:, None] + np.arange(-6, 0)].astype(np.int16)
    tail_d = tail.astype(np.int64) - ord("0")
    tail_digit = (tail_d >= 0) & (tail_d <= 9)
    plus, minus = tail == ord("+"), tail == ord("-")
    utc = tail[:, 5] == ord("Z")
    colon = (plus[:, 0] | minus[:, 0]) & (tail[:, 3] == ord(":"))
    colon &= tail_digit[:, [1, 2, 4, 5]].all(axis=1)
    compact = (plus[:, 1] | minus[:, 1]) & tail_digit[:, 2:].all(axis=1)
    zone_len = np.select([utc, colon, compact], [1, 6, 5], 0)
    ok &= utc | colon | compact | tail_digit[:, 5]
    sign = np.where(colon, np.where(plus[:, 0], 1, -1), np.where(plus[:, 1], 1, -1))
    zone_h = np.where(colon, tail_d[:, 1] * 10 + tail_d[:, 2], tail_d[:, 2] * 10 + tail_d[:, 3])
    zone_m = tail_d[:, 4] * 10 + tail_d[:, 5]
    ok &= ~(colon | compact) | ((zone_h <= 23) & (zone_m <= 59))
    offset_s = np.where(colon | compact, sign * (zone_h * 3600 + zone_m * 60), 0)
    # the fraction: "." and 1 to 6 digits before the zone (datetime truncates a 7th)
    end = length - zone_len
    ok &= (end == 19) | ((c[:, 19] == ord(".")) & (end >= 21) & (end <= 26))
    fraction_us = np.zeros(c.shape[0], dtype=np.int64)
    for j in range(20, 26):  # digit j is worth 10**(25 - j) us where the text has it
        used = j < end
        ok &= digit[:, j] | ~used
        fraction_us = fraction_us * 10 + np.where(used, d[:, j], 0)

    year, month, day = number(0, 1, 2, 3), number(5, 6), number(8, 9)
    hour, minute, second = number(11, 12), number(14, 15), number(17, 18)
    ok &= (year >= 1) & (month >= 1) & (month <= 12) & (day >= 1)
    leap = (year % 4 == 0) & ((year % 100 != 0) | (year % 400 == 0))
    month_days = _DAYS_IN_MONTH[np.clip(month, 0, 12)] + (leap & (month == 2))
    ok &= (day <= month_days) & (hour <= 23) & (minute <= 59) & (second <= 59)
    # days from 1970-01-01 of a proleptic Gregorian date (H. Hinnant, days_from_civil)
    y = year - (month <= 2)
    era = y // 400
    yoe = y - era * 400
    doy = (153 * ((month + 9) % 12) + 2) // 5 + day - 1
    days = era * 146097 + yoe * 365 + yoe // 4 - yoe // 100 + doy - 719468
    seconds = days * 86400 + hour * 3600 + minute * 60 + second - offset_s
    us = seconds * 1_000_000 + fraction_us
    ok &= np.abs(us) < 2**53
    return np.where(ok, us.astype(np.float64) / 1e6, np.nan)


def _is_text_time(text: str) -> bool:
    """A time written as text (ISO 8601), not as a number of seconds."""
    try:
        float(text)
    except ValueError:
        return True
    return False


def _float(text: str | None) -> float | None:
    if text is None or not str(text).strip():
        return None
    v = float(text)
    if not math.isfinite(v):
        raise ValueError("not finite")
    return v


def _coordinate(value, limit: float, name: str, problems: list[str]) -> float | None:
    """A latitude/longitude in ``[-limit, limit]`` degrees, or None with a problem noted."""
    try:
        deg = _float(value)
        if deg is None:
            raise ValueError("missing")
        if not -limit <= deg <= limit:
            raise ValueError(f"{deg} out of [{-limit:g}, {limit:g}]")
    except ValueError as e:
        problems.append(f"bad {name} ({e})")
        return None
    return deg


def _make_fix(
    row: int,
    where: str,
    t: str | None,
    lat: str | None,
    lon: str | None,
    heading: str | None,
    accuracy: str | None,
    image: str | None,
    warnings: list[str],
    *,
    need_time: bool = True,
    t_scale: float = 1.0,
    max_abs_time_s: float = math.inf,
    speed: str | None = None,
) -> TrackFix:
    problems: list[str] = []
    t_s = lat_deg = lon_deg = heading_deg = None
    acc = DEFAULT_ACCURACY_M
    if need_time or (t is not None and str(t).strip()):
        try:
            if t is None:
                raise ValueError("missing")
            t_s = parse_time_s(t) * t_scale
        except ValueError as e:
            problems.append(f"unparseable timestamp ({e})")
        if t_s is not None and not abs(t_s) <= max_abs_time_s:
            problems.append(
                f"timestamp {t_s:.6g} s out of range (beyond +-{max_abs_time_s:.6g} s, "
                "LANENAV_TRACK_MAX_ABS_TIME_S)"
            )
            t_s = None
    lat_deg = _coordinate(lat, 90.0, "latitude", problems)
    lon_deg = _coordinate(lon, 180.0, "longitude", problems)
    try:
        heading_deg = _float(heading)
        if heading_deg is not None:
            heading_deg %= 360.0
    except ValueError:
        warnings.append(f"{where}: unparseable heading {heading!r}; derived from the track")
        heading_deg = None
    try:
        a = _float(accuracy)
        if a is not None:
            if a <= 0:
                raise ValueError
            acc = a
    except ValueError:
        warnings.append(f"{where}: bad accuracy {accuracy!r}; using {DEFAULT_ACCURACY_M} m")
    speed_mps = None
    try:
        v = _float(speed)
        if v is not None:
            if not 0.0 <= v <= 150.0:
                raise ValueError
            speed_mps = v
    except ValueError:
        warnings.append(f"{where}: bad speed {speed!r} (m/s, 0..150); derived from the track")
    image = image.strip() if image and image.strip() else None
    time_text = None
    if t_s is not None and isinstance(t, str) and t_scale == 1.0 and _is_text_time(t):
        time_text = t.strip()
    return TrackFix(
        time_text=time_text,
        row=row,
        t_s=t_s,
        lat_deg=lat_deg,
        lon_deg=lon_deg,
        heading_deg=heading_deg,
        accuracy_m=acc,
        image=image,
        problem=f"{where}: " + "; ".join(problems) if problems else None,
        speed_mps=speed_mps,
    )


@dataclass(frozen=True, slots=True)
class ReadOptions:
    frame: str
    to_wgs84: Callable[[float, float], tuple[float, float]] | None
    track_id: str | None
    limits: TrackLimits

    def check_count(self, path: Path, count: int, what: str) -> None:
        """Refuse a track of more than ``limits.max_fixes`` rows or points."""
        if count > self.limits.max_fixes:
            raise TrackError(
                f"{path}: more than {self.limits.max_fixes} {what} in the track "
                "(LANENAV_TRACK_MAX_FIXES); split the file"
            )


def _psi_to_heading(text: str | None) -> str | None:
    """INTERACTION's yaw (rad, counter-clockwise from x east) -> degrees clockwise from north."""
    try:
        v = _float(text)
    except ValueError:
        return None
    return None if v is None else str((90.0 - math.degrees(v)) % 360.0)


def read_csv(path: Path, warnings: list[str], opt: ReadOptions, *, bulk: bool = True) -> FixColumns:
    """The rows of a CSV track, as columns (``.fixes()`` makes them :class:`TrackFix`).
    ``bulk=False`` reads every row through :func:`_make_fix` (the same fixes and warnings,
    slower: the reference for benchmarks)."""
    table = read_table(path, lambda count: opt.check_count(path, count, "rows"))
    names = [h.strip().lower() for h in table.header]
    col = csv_columns(path, names, opt.frame, warnings)
    if opt.frame == "map" and opt.to_wgs84 is None:
        raise TrackError(f"{path}: a track in map metres needs the map to place it")
    table = _pick_vehicle(path, table, col, opt, warnings)

    def column(field: str) -> list[str | None]:
        i = col.get(field)
        return [None] * len(table) if i is None else table.columns[i]

    times = column("timestamp")
    has_time = "timestamp" in col and any(t and t.strip() for t in times)
    t_scale = 1e-3 if "timestamp" in col and names[col["timestamp"]] == "timestamp_ms" else 1.0
    if opt.frame == "map":
        placed = [_map_to_wgs84(x, y, opt) for x, y in zip(column("x"), column("y"), strict=True)]
        lat = [la for la, _ in placed]
        lon = [lo for _, lo in placed]
    else:
        lat, lon = column("lat"), column("lon")
    heading = column("heading")
    if "psi" in col:
        heading = [
            _psi_to_heading(p) if h is None else h
            for h, p in zip(heading, column("psi"), strict=True)
        ]
    line_no = table.line_no
    return _make_fixes(
        list(map((-1).__add__, line_no)),
        lambda k: f"{path.name} line {line_no[k]}",
        _FixTexts(times, lat, lon, heading, column("accuracy"), column("image"), column("speed")),
        warnings,
        need_time=has_time,
        t_scale=t_scale,
        max_abs_time_s=opt.limits.max_abs_time_s,
        bulk=bulk,
    )


@dataclass(frozen=True, slots=True)
class _FixTexts:
    """The fields of a track's rows as the source wrote them, one list per field (None
    where the row has no such field): what :func:`_make_fix` takes row by row."""

    t: list[str | None]
    lat: list[str | None]
    lon: list[str | None]
    heading: list[str | None]
    accuracy: list[str | None]
    image: list[str | None]
    speed: list[str | None]


def _make_fixes(
    rows: list[int],
    where: Callable[[int], str],
    texts: _FixTexts,
    warnings: list[str],
    *,
    need_time: bool,
    t_scale: float,
    max_abs_time_s: float,
    bulk: bool = True,
) -> FixColumns:
    """:func:`_make_fix` for every row, in bulk: the rows that need no repair and no
    problem (a number or ISO time in range, both coordinates, the optional fields blank or
    valid) are parsed column by column; every other row goes through :func:`_make_fix`
    itself, in row order, so that its problem and warnings are exactly the row-by-row
    ones. ISO times of the strict common forms are parsed in bulk too
    (:func:`iso_times_s`), the others one by one. ``where(k)``: the place of row ``k``
    for messages (built only for the rows that need it). ``bulk=False``: every row
    through :func:`_make_fix`."""
    n = len(rows)
    t_val, t_blank, t_iso = _time_column(texts.t)
    lat, _ = _column_floats(texts.lat)  # blank or not a number: NaN, never in range
    lon, _ = _column_floats(texts.lon)
    hdg, hdg_blank = _column_floats(texts.heading)
    acc, acc_blank = _column_floats(texts.accuracy)
    spd, spd_blank = _column_floats(texts.speed)
    with np.errstate(invalid="ignore"):
        clean = np.abs(lat) <= 90.0
        clean &= np.abs(lon) <= 180.0
        clean &= hdg_blank | np.isfinite(hdg)
        clean &= acc_blank | (np.isfinite(acc) & (acc > 0.0))
        clean &= spd_blank | ((spd >= 0.0) & (spd <= 150.0))
        t_number = np.isfinite(t_val)
        t_s = np.where(t_number, t_val, t_iso) * t_scale
        clean &= ~(t_blank & need_time)
        clean &= t_blank | (np.abs(t_s) <= max_abs_time_s) | ~(t_number | np.isfinite(t_iso))
    clean &= bulk
    t_list = _or_default(t_s, t_blank, None)
    time_text: list[str | None] = [None] * n
    if t_scale == 1.0:  # a time in milliseconds is written back as a number
        iso_rows = np.flatnonzero(clean & np.isfinite(t_iso))
        if iso_rows.size == n:  # the usual ISO track
            time_text = list(map(str.strip, texts.t))
        else:
            for k in iso_rows.tolist():
                time_text[k] = texts.t[k].strip()
    # The other texts that are no finite numbers, one by one as _make_fix reads them
    for k in np.flatnonzero(clean & ~t_blank & ~t_number & ~np.isfinite(t_iso)).tolist():
        t = texts.t[k]
        try:
            v = parse_time_s(t) * t_scale
        except ValueError:
            v = math.nan
        if not abs(v) <= max_abs_time_s:
            clean[k] = False
            continue
        t_list[k] = v
        if t_scale == 1.0 and _is_text_time(t):
            time_text[k] = t.strip()
    with np.errstate(invalid="ignore"):  # inf: not clean, its row read by _make_fix
        # np.remainder is Python's float %: fmod, then the divisor's sign (0.0 for -0.0)
        wrapped = hdg if hdg_blank.all() else np.remainder(hdg, 360.0)
        hdg_list = _or_default(wrapped, hdg_blank, None)
    out = FixColumns(
        rows,
        t_list,
        lat.tolist(),
        lon.tolist(),
        hdg_list,
        _or_default(acc, acc_blank, DEFAULT_ACCURACY_M),
        [None] * n
        if texts.image.count(None) == n
        else [i.strip() if i and i.strip() else None for i in texts.image],
        [False] * n,
        [None] * n,
        time_text,
        _or_default(spd, spd_blank, None),
        [False] * n,
    )
    # Only these rows warn, in row order: the warnings' order is the row-by-row one.
    for k in np.flatnonzero(~clean).tolist():
        out.put(
            k,
            _make_fix(
                rows[k],
                where(k),
                texts.t[k],
                texts.lat[k],
                texts.lon[k],
                texts.heading[k],
                texts.accuracy[k],
                texts.image[k],
                warnings,
                need_time=need_time,
                t_scale=t_scale,
                max_abs_time_s=max_abs_time_s,
                speed=texts.speed[k],
            ),
        )
    return out


def _column_floats(texts: list[str | None]) -> tuple[np.ndarray, np.ndarray]:
    """``(values, blank)`` of a column: the numbers (NaN where blank or not a number; a
    text ``inf`` or ``nan`` stays non-finite) and where the text is missing or blank."""
    n = len(texts)
    if n and texts[0] is None and texts.count(None) == n:  # a column the file does not have
        return np.full(len(texts), np.nan), np.ones(len(texts), dtype=bool)
    try:
        values = list(map(float, texts))  # the usual column: a number in every row
    except (ValueError, TypeError):
        values = [_float_or_nan(t) for t in texts]
        blank = np.array([t is None or not t.strip() for t in texts], dtype=bool)
    else:
        blank = np.zeros(len(texts), dtype=bool)  # float() refuses a blank text
    return np.fromiter(values, dtype=np.float64, count=len(values)), blank


def _time_column(texts: list[str | None]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(numbers, blank, iso)`` of the time column: :func:`_column_floats`, and the
    seconds of the texts :func:`iso_times_s` reads (NaN elsewhere). A text it reads is
    no number, so ``float()`` is not tried on it (an exception a row costs)."""
    n = len(texts)
    try:
        values = np.fromiter(list(map(float, texts)), dtype=np.float64, count=n)
    except (ValueError, TypeError):
        pass
    else:  # every row a number (float() refuses a blank text)
        return values, np.zeros(n, dtype=bool), np.full(n, np.nan)
    if texts.count(None) == n:
        return np.full(n, np.nan), np.ones(n, dtype=bool), np.full(n, np.nan)
    iso = iso_times_s(texts)
    values = np.full(n, np.nan)
    blank = np.zeros(n, dtype=bool)
    for k in np.flatnonzero(np.isnan(iso)).tolist():  # the texts not read as ISO
        t = texts[k]
        values[k] = _float_or_nan(t)
        blank[k] = t is None or not t.strip()
    return values, blank, iso


def _or_default(values: np.ndarray, blank: np.ndarray, default: float | None) -> list:
    """``values`` as Python floats, ``default`` where ``blank``."""
    if not blank.any():
        return values.tolist()
    if blank.all():  # a column the file does not have, or leaves blank
        return [default] * blank.size
    return [default if b else v for v, b in zip(values.tolist(), blank.tolist(), strict=True)]


def _float_or_nan(text: str | None) -> float:
    try:
        return float(text)
    except (ValueError, TypeError):
        return math.nan


def csv_columns(path: Path, names: list[str], frame: str, warnings: list[str]) -> dict[str, int]:
    """Field -> column index of a CSV header (lower-cased names). Raises
    :class:`TrackError` naming the accepted aliases when a position column is missing;
    warns once, naming them, about columns that no field reads (``Accuracy (m)`` is not
    ``accuracy``: silently dropping it would change the answer)."""
    col: dict[str, int] = {}
    for field, aliases in _ALIASES.items():
        for alias in aliases:  # the first alias present wins (timestamp before timestamp_ms)
            if alias in names:
                col[field] = names.index(alias)
                break
    pos = ("x", "y") if frame == "map" else ("lat", "lon")
    missing = [f for f in pos if f not in col]
    if missing:
        hint = (
            "; tracks in a map's local metres (x, y) need --frame map"
            if frame != "map" and "x" in col and "y" in col
            else ""
        )
        accepted = "; ".join(f"{f}: {', '.join(_ALIASES[f])}" for f in missing)
        raise TrackError(
            f"{path}: missing column(s) {', '.join(missing)} "
            f"(header is {', '.join(names) or 'empty'}; accepted names: {accepted}){hint}"
        )
    used = set(col.values())
    unused = [
        (i, n)
        for i, n in enumerate(names)
        if i not in used and n not in _KNOWN_UNUSED and not any(n in a for a in _ALIASES.values())
    ]
    if unused:
        parts = []
        for _, n in unused:
            field = next((f for f, a in _ALIASES.items() if n.startswith(a[0])), None)
            hint = f" (rename it to {_ALIASES[field][0]}?)" if field and field not in col else ""
            parts.append(f"{n!r}{hint}")
        warnings.append(
            f"{path.name}: column(s) {', '.join(parts)} not used (not a known name; "
            "docs/TRACKS.md lists the accepted ones)"
        )
    return col


def _map_to_wgs84(x: str | None, y: str | None, opt: ReadOptions) -> tuple[str | None, str | None]:
    """Map metres -> lat/lon texts (None where x or y is not a number: the row is marked)."""
    try:
        xf, yf = _float(x), _float(y)
    except ValueError:
        return None, None
    if xf is None or yf is None:
        return None, None
    lat, lon = opt.to_wgs84(xf, yf)
    return repr(float(lat)), repr(float(lon))


def _pick_vehicle(
    path: Path, table: CsvTable, col: dict[str, int], opt: ReadOptions, warnings: list[str]
) -> CsvTable:
    """Rows of one vehicle when the file holds several (``track_id``, ``case_id``)."""
    if "track_id" not in col:
        if opt.track_id is not None:
            raise TrackError(f"{path}: --track-id given but the file has no track_id column")
        return table

    def column(field: str) -> list[str | None]:
        return table.columns[col[field]] if field in col else [None] * len(table)

    def key(track: str | None, case: str | None) -> str:
        t = (track or "").strip()
        c = (case or "").strip() if "case_id" in col else ""
        return f"{_num_text(c)}:{_num_text(t)}" if c else _num_text(t)

    keys = list(map(key, column("track_id"), column("case_id")))
    distinct = list(dict.fromkeys(keys))
    if opt.track_id is None:
        if len(distinct) == 1:
            return table
        raise TrackError(
            f"{path}: holds {len(distinct)} vehicles ({_ids_text(distinct)}); "
            "choose one with --track-id"
        )
    want = opt.track_id.strip()
    hit = [k for k in distinct if k == want or k.split(":")[-1] == _num_text(want)]
    if not hit:
        raise TrackError(f"{path}: no vehicle with track_id {want} ({_ids_text(distinct)})")
    if len(set(hit)) > 1:
        raise TrackError(
            f"{path}: track_id {want} occurs in several cases ({_ids_text(hit)}); "
            "give --track-id CASE:TRACK"
        )
    keep = [k for k, key_k in enumerate(keys) if key_k == hit[0]]
    kinds = {(a or "") for a in map(column("agent_type").__getitem__, keep)}
    warnings.append(
        f"vehicle {hit[0]} of {len(distinct)} in the file"
        + (f" (agent type {', '.join(sorted(kinds))})" if kinds - {""} else "")
    )
    return table.take(keep)


def _num_text(s: str) -> str:
    """'1.0' -> '1' so that case ids written as floats compare with typed ones."""
    try:
        v = float(s)
    except ValueError:
        return s
    return str(int(v)) if v.is_integer() else s


def _ids_text(ids: list[str]) -> str:
    head = ", ".join(ids[:5])
    return f"track_id {head}" + (f", ... ({len(ids) - 5} more)" if len(ids) > 5 else "")


def _local(tag: str) -> str:
    return tag.rsplit("}", 1)[-1]


def _accuracy_from_hdop(hdop: str | None) -> str | None:
    """GPX carries no accuracy in metres; HDOP times a typical 5 m user range error is
    the usual stand-in."""
    try:
        return None if hdop is None else str(float(hdop) * 5.0)
    except ValueError:
        return None


_GPX_POINTS = ("trkpt", "rtept", "wpt")


def _gpx_points(path: Path, opt: ReadOptions) -> dict[str, list[tuple[dict, dict]]]:
    """``(attributes, {child tag: text})`` of every trkpt, rtept and wpt, in file order.

    Streamed (``iterparse``, each point cleared once read), so that memory follows the
    points kept, not the document's tree, and a file of too many points stops early.
    """
    by_kind: dict[str, list[tuple[dict, dict]]] = {k: [] for k in _GPX_POINTS}
    count = 0
    try:
        events = ET.iterparse(path, events=("start", "end"))
        _, root = next(events)
        if _local(root.tag) != "gpx":
            raise TrackError(f"{path}: root element is <{_local(root.tag)}>, not <gpx>")
        for event, el in events:
            kind = _local(el.tag)
            if event != "end" or kind not in by_kind:
                continue
            child = {_local(c.tag): (c.text or "") for c in el.iter() if c is not el}
            by_kind[kind].append((dict(el.attrib), child))
            count += 1
            opt.check_count(path, count, "points")
            el.clear()
    except (OSError, ET.ParseError) as e:
        raise TrackError(f"{path}: not a readable GPX file ({e})") from e
    return by_kind


def read_gpx(path: Path, warnings: list[str], opt: ReadOptions) -> list[TrackFix]:
    by_kind = _gpx_points(path, opt)
    kind = next((k for k in _GPX_POINTS if by_kind[k]), "trkpt")
    points = by_kind[kind]
    others = [f"{len(v)} {k}" for k, v in by_kind.items() if v and k != kind]
    if others:
        warnings.append(
            f"{path.name}: read the {len(points)} {kind} points; {' and '.join(others)} not used"
        )
    has_time = any(child.get("time", "").strip() for _, child in points)
    fixes = []
    for i, (attrib, child) in enumerate(points, start=1):
        fixes.append(
            _make_fix(
                i,
                f"{path.name} point {i}",
                child.get("time"),
                attrib.get("lat"),
                attrib.get("lon"),
                child.get("course") or child.get("heading"),
                child.get("accuracy") or _accuracy_from_hdop(child.get("hdop")),
                child.get("image"),
                warnings,
                need_time=has_time,
                max_abs_time_s=opt.limits.max_abs_time_s,
                speed=child.get("speed"),  # GPX 1.0 <speed>, or a speed extension
            )
        )
    return fixes


_WKT_POINT = re.compile(r"^\s*POINT\s*\(\s*(\S+)\s+(\S+)\s*\)\s*$", re.IGNORECASE)


def _read_barefoot(path: Path, doc: list, warnings: list[str], opt: ReadOptions) -> list[TrackFix]:
    """barefoot's trace format: a JSON list of ``{"point": "POINT(lon lat)", "time": ...}``."""
    opt.check_count(path, len(doc), "samples")
    has_time = any(isinstance(d, dict) and d.get("time") not in (None, "") for d in doc)
    fixes = []
    for i, d in enumerate(doc, start=1):
        where = f"{path.name} sample {i}"
        if not isinstance(d, dict):
            raise TrackError(f"{where}: expected an object with 'point' and 'time', got {_kind(d)}")
        m = _WKT_POINT.match(str(d.get("point", "")))
        lon, lat = (m.group(1), m.group(2)) if m else (None, None)
        t = d.get("time")
        fixes.append(
            _make_fix(
                i,
                where,
                None if t is None else str(t),
                lat,
                lon,
                None,
                None,
                None,
                warnings,
                need_time=has_time,
                max_abs_time_s=opt.limits.max_abs_time_s,
            )
        )
    return fixes


def _kind(v) -> str:
    return {list: "a list", dict: "an object", str: "a string"}.get(type(v), type(v).__name__)


_TRACK_GEOMETRIES = ("Point", "MultiPoint", "LineString", "MultiLineString", "GeometryCollection")


def read_geojson(path: Path, warnings: list[str], opt: ReadOptions) -> list[TrackFix]:
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
        raise TrackError(f"{path}: not a readable GeoJSON file ({e})") from e
    except RecursionError:
        raise TrackError(f"{path}: not a readable GeoJSON file (nested too deep)") from None
    if isinstance(doc, list) and doc and isinstance(doc[0], dict) and "point" in doc[0]:
        return _read_barefoot(path, doc, warnings, opt)
    if not isinstance(doc, dict):
        raise TrackError(f"{path}: expected a GeoJSON object, got {_kind(doc)}")
    if doc.get("type") == "FeatureCollection":
        feats = doc.get("features")
        if not isinstance(feats, list):
            raise TrackError(f"{path}: 'features' must be a list, got {_kind(feats)}")
    elif doc.get("type") == "Feature":
        feats = [doc]
    elif doc.get("type") in _TRACK_GEOMETRIES:
        feats = [{"type": "Feature", "properties": {}, "geometry": doc}]
    else:
        raise TrackError(f"{path}: not a GeoJSON Feature, FeatureCollection or geometry")
    # (point number, where, coordinate, time text, properties) in file order
    pts: list[tuple[str, object, object, dict]] = []
    multi_parts = 0
    for n, feat in enumerate(feats, start=1):
        where = f"{path.name} feature {n}"
        if not isinstance(feat, dict):
            raise TrackError(
                f"{where}: a feature must be an object, got {_kind(feat)} {feat!r:.40}"
            )
        props = feat.get("properties")
        if props is None:
            props = {}
        if not isinstance(props, dict):
            raise TrackError(f"{where}: 'properties' must be an object, got {_kind(props)}")
        geom = feat.get("geometry")
        if geom is None:
            raise TrackError(f"{where}: no geometry")
        if not isinstance(geom, dict):
            raise TrackError(f"{where}: 'geometry' must be an object, got {_kind(geom)}")
        times = props.get("coordTimes", props.get("times"))
        if times is not None and not isinstance(times, list):
            raise TrackError(f"{where}: 'coordTimes' must be a list, got {_kind(times)}")
        multi_parts += _geometry_points(geom, where, times, props, pts)
        opt.check_count(path, len(pts), "points")
    if multi_parts:
        warnings.append(
            f"{path.name}: {multi_parts} parts of Multi*/GeometryCollection geometries read "
            "one after the other as one track"
        )
    has_time = any(t not in (None, "") for _, _, t, _ in pts)
    fixes = []
    for i, (where, c, t, props) in enumerate(pts, start=1):

        def prop(*names: str, props: dict = props) -> str | None:
            for nm in names:
                if props.get(nm) is not None and not isinstance(props[nm], list | dict):
                    return str(props[nm])
            return None

        lat = lon = None
        if isinstance(c, list) and len(c) >= 2:
            lon, lat = c[0], c[1]
            if isinstance(lon, bool) or isinstance(lat, bool):
                lon = lat = None
        fix = _make_fix(
            i,
            where,
            None if t is None else str(t),
            None if lat is None else str(lat),
            None if lon is None else str(lon),
            prop(*_ALIASES["heading"]),
            prop(*_ALIASES["accuracy"]),
            prop(*_ALIASES["image"]),
            warnings,
            need_time=has_time,
            max_abs_time_s=opt.limits.max_abs_time_s,
        )
        if not (isinstance(c, list) and len(c) >= 2):
            fix = replace(fix, problem=f"{where}: a position needs [lon, lat], got {c!r:.40}")
        fixes.append(fix)
    return fixes


def _geometry_points(geom: dict, where: str, times, props: dict, out: list, depth: int = 0) -> int:
    """Append the positions of a track geometry; returns how many Multi*/collection parts it
    had beyond the first (0 for plain geometries)."""
    gt = geom.get("type")
    coords = geom.get("coordinates")
    if gt == "Point":
        t = props.get("time", props.get("timestamp", props.get("t")))
        out.append((where, coords, t if not isinstance(t, list | dict) else None, props))
        return 0
    if gt in ("LineString", "MultiPoint"):
        if not isinstance(coords, list):
            raise TrackError(f"{where}: {gt} coordinates must be a list, got {_kind(coords)}")
        for k, c in enumerate(coords):
            t = times[k] if times is not None and k < len(times) else None
            out.append(
                (f"{where} point {k + 1}", c, t if not isinstance(t, list | dict) else None, props)
            )
        return 0
    if gt == "MultiLineString":
        if not isinstance(coords, list) or not all(isinstance(x, list) for x in coords):
            raise TrackError(f"{where}: MultiLineString coordinates must be a list of lines")
        k = 0
        for j, line in enumerate(coords):
            # coordTimes of a multi line: one list per line (or one flat list)
            lt = times[j] if times and j < len(times) and isinstance(times[j], list) else None
            for m, c in enumerate(line):
                if lt is not None:
                    t = lt[m] if m < len(lt) else None
                else:
                    t = (
                        times[k]
                        if times and k < len(times) and not isinstance(times[k], list)
                        else None
                    )
                out.append((f"{where} line {j + 1} point {m + 1}", c, t, props))
                k += 1
        return max(len(coords) - 1, 0)
    if gt == "GeometryCollection":
        parts = geom.get("geometries")
        if not isinstance(parts, list) or depth > 3:
            raise TrackError(f"{where}: GeometryCollection 'geometries' must be a list")
        extra = max(len(parts) - 1, 0)
        for j, g in enumerate(parts):
            if not isinstance(g, dict):
                raise TrackError(f"{where} geometry {j + 1}: must be an object, got {_kind(g)}")
            extra += _geometry_points(g, f"{where} geometry {j + 1}", None, props, out, depth + 1)
        return extra
    raise TrackError(
        f"{where}: a {gt or 'geometry without type'} is not a track "
        f"(expected {', '.join(_TRACK_GEOMETRIES)})"
    )
