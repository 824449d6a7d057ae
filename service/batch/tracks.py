"""A recorded GNSS track, read whole and repaired as a track.

The rows come from the format readers of :mod:`service.batch.track_formats` (CSV, GPX,
GeoJSON or barefoot JSON: times, headings, positions and the per-row checks are described
there). Every input row becomes a :class:`TrackFix`, in time order; rows that cannot be
used (no position, unparseable time, a time already seen) carry a ``problem`` naming the
row and are passed through to the output marked, never dropped. What this module repairs
on the whole track, with a warning: unsorted rows are sorted, a later duplicate of a time
is marked, missing headings and speeds are derived from the track's own path, and a track
with no time at all (a GPX route, a plain ``lat,lon`` CSV) is read as ordered points
driven at an assumed constant speed (``assumed_speed_mps``); a track where only some
points lack a time keeps those points marked unusable.

A :class:`Track` is path-like (its source file) and :func:`read_track` passes an already read
track through, so code that takes a track path (``DriveCorrector.correct_file``, jobs) also
takes a track read with options (a map frame, a vehicle).

Bounds (:class:`service.limits.TrackLimits`, from the settings): a file over
``max_bytes`` is refused before it is read; the others are the readers'.
"""

from __future__ import annotations

import csv
import logging
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from mapmatch.nogc import no_cyclic_gc
from service.batch.errors import TrackError
from service.batch.geo import enu_m, headings_deg
from service.batch.track_formats import (
    DEFAULT_ACCURACY_M,
    DEFAULT_ASSUMED_SPEED_MPS,
    FRAMES,
    FixColumns,
    ReadOptions,
    TrackFix,
    csv_columns,
    parse_time_s,
    read_csv,
    read_geojson,
    read_gpx,
)
from service.limits import TrackLimits
from service.settings import default_track_limits

__all__ = [
    "DEFAULT_ACCURACY_M",
    "DEFAULT_ASSUMED_SPEED_MPS",
    "FRAMES",
    "OffMapError",
    "Track",
    "TrackFix",
    "check_columns",
    "check_on_map",
    "parse_time_s",
    "read_track",
]

log = logging.getLogger(__name__)


class OffMapError(TrackError):
    """The track lies outside the map (none of its fixes is within reach of a lane)."""


@dataclass(frozen=True, slots=True)
class Track:
    """A whole track: ``fixes`` in time order (rows without a time after their
    predecessor in the file), ``warnings`` one line each, ``path`` the source file."""

    path: str
    fixes: tuple[TrackFix, ...]
    warnings: tuple[str, ...] = ()

    @property
    def usable(self) -> list[TrackFix]:
        return [f for f in self.fixes if f.usable]

    def __fspath__(self) -> str:
        return self.path

    def extent_text(self) -> str:
        """The usable fixes' lat/lon box, for messages."""
        u = self.usable
        la = [f.lat_deg for f in u]
        lo = [f.lon_deg for f in u]
        return f"lat {min(la):.6f}..{max(la):.6f}, lon {min(lo):.6f}..{max(lo):.6f}"


#: The longest header line :func:`check_columns` reads.
_MAX_HEADER_CHARS = 64 * 1024


def check_columns(path: str | Path, frame: str = "wgs84") -> list[str]:
    """The header checks of :func:`read_track` alone, cheap enough to run before a map is
    loaded: raises :class:`TrackError` for an empty CSV or one without its position
    columns and returns the warnings about unused columns. Other formats, and files whose
    first line is no readable header, are checked when read."""
    if isinstance(path, Track):
        return []
    p = Path(path)
    if p.suffix.lower() in (".gpx", ".geojson", ".json"):
        return []
    if not p.is_file():
        raise TrackError(f"{p}: track file not found")
    # Only the first line, and only so much of it: a file that is not a readable CSV (too
    # large, binary, no header line) is left to read_track, which names its problem.
    try:
        with open(p, encoding="utf-8-sig", newline="") as f:
            line = f.readline(_MAX_HEADER_CHARS)
        if len(line) >= _MAX_HEADER_CHARS:
            return []
        header = next(csv.reader([line]), [])
    except (OSError, UnicodeDecodeError, csv.Error):
        return []
    if not header:
        raise TrackError(f"{p}: empty file, expected a header with timestamp, lat, lon")
    warnings: list[str] = []
    csv_columns(p, [h.strip().lower() for h in header], frame, warnings)
    return warnings


def read_track(
    path: str | Path | Track,
    *,
    frame: str = "wgs84",
    to_wgs84: Callable[[float, float], tuple[float, float]] | None = None,
    track_id: str | None = None,
    assumed_speed_mps: float = DEFAULT_ASSUMED_SPEED_MPS,
    limits: TrackLimits | None = None,
) -> Track:
    """Read and validate a track; see the module docstring for what is repaired.

    ``frame``: ``"wgs84"`` (lat/lon columns) or ``"map"`` (x/y metres, placed with
    ``to_wgs84(x_m, y_m) -> (lat, lon)``, the map's own). ``track_id``: the vehicle of a
    multi-vehicle CSV. ``assumed_speed_mps``: for a track without any time. ``limits``:
    the bounds on the file (default: the settings'). A :class:`Track` is returned unchanged.

    Raises :class:`TrackError` when the file cannot be used at all: missing, unreadable,
    missing required columns, malformed (named by feature or line), or not a single usable fix.
    """
    if isinstance(path, Track):
        return path
    if frame not in FRAMES:
        raise ValueError(f"frame must be one of {', '.join(FRAMES)}, got {frame!r}")
    if not assumed_speed_mps > 0:
        raise ValueError(f"assumed_speed_mps must be > 0, got {assumed_speed_mps}")
    p = Path(path)
    if not p.is_file():
        raise TrackError(f"{p}: track file not found")
    limits = limits or default_track_limits()
    size = p.stat().st_size
    if size > limits.max_bytes:
        raise TrackError(
            f"{p}: {size} bytes, over the limit of {limits.max_bytes} bytes for a track file "
            "(LANENAV_TRACK_MAX_BYTES); split the file"
        )
    opt = ReadOptions(frame, to_wgs84, track_id, limits)
    warnings: list[str] = []
    suffix = p.suffix.lower()
    if frame == "map" and suffix in (".gpx", ".geojson", ".json"):
        raise TrackError(f"{p}: --frame map applies to CSV tracks with x, y columns")
    with no_cyclic_gc():
        fixes = _read_fixes(p, suffix, warnings, opt, assumed_speed_mps)
    for w in warnings:
        log.warning(w)
    return Track(path=str(p), fixes=tuple(fixes), warnings=tuple(warnings))


def _read_fixes(
    p: Path, suffix: str, warnings: list[str], opt: ReadOptions, assumed_speed_mps: float
) -> list[TrackFix]:
    """The rows of the file, ordered and repaired as a track (see the module docstring):
    on columns, each row made a :class:`TrackFix` once, at the end."""
    if suffix == ".gpx":
        cols = FixColumns.of(read_gpx(p, warnings, opt))
    elif suffix in (".geojson", ".json"):
        cols = FixColumns.of(read_geojson(p, warnings, opt))
    else:
        cols = read_csv(p, warnings, opt)
    if not len(cols):
        raise TrackError(f"{p}: no fixes in the track")
    if cols.t_s.count(None) == len(cols):
        _assume_times(cols, assumed_speed_mps, warnings, p.name)
    cols = _order(cols, warnings)
    usable = cols.problem.count(None)
    if not usable:
        raise TrackError(f"{p}: none of the {len(cols)} fixes is usable; first: {cols.problem[0]}")
    bad = len(cols) - usable
    if bad:
        warnings.append(
            f"{bad} of {len(cols)} fixes unusable (kept and marked); first: "
            f"{next(q for q in cols.problem if q is not None)}"
        )
    _derive_motion(cols)
    return cols.fixes()


def _usable(cols: FixColumns) -> np.ndarray:
    """The indices (N,) of the usable rows."""
    n = len(cols)
    if cols.problem.count(None) == n:  # the usual track: no row to look at
        return np.arange(n)
    return np.flatnonzero(np.fromiter((q is None for q in cols.problem), dtype=bool, count=n))


def _set(column: list, rows: np.ndarray, values: list) -> None:
    """``column[k] = value`` for each of the distinct ``rows`` and its value, in C."""
    if rows.size == len(column):  # every row (in order: rows are sorted)
        column[:] = values
    else:
        any(map(column.__setitem__, rows.tolist(), values))  # every call returns None


def _assume_times(cols: FixColumns, speed_mps: float, warnings: list[str], name: str) -> None:
    """Times for a track that has none: ordered points at a constant speed."""
    ok = _usable(cols)
    if not ok.size:
        return
    lat = cols.floats("lat_deg")[ok]
    lon = cols.floats("lon_deg")[ok]
    e, n = enu_m(lat, lon, float(lat[0]), float(lon[0]))
    s = np.r_[0.0, np.cumsum(np.hypot(np.diff(e), np.diff(n)))]
    # Standing still still takes time: at least 0.1 s between points keeps them distinct.
    t = np.cumsum(np.r_[0.0, np.maximum(np.diff(s) / speed_mps, 0.1)])
    _set(cols.t_s, ok, t.tolist())
    warnings.append(
        f"{name} has no times: its {ok.size} points are taken in file order at an assumed "
        f"{speed_mps:g} m/s (--assume-speed to change it; add a timestamp column, GPX <time> "
        "or GeoJSON coordTimes for real times)"
    )


def check_on_map(track: Track, hdmap) -> list[str]:
    """Raise :class:`OffMapError` when no usable fix lies on ``hdmap`` (within reach of a
    lane: ``HDMap.contains``); otherwise return a warning per stretch off the map (none
    when every fix is on it)."""
    u = track.usable
    lat = np.array([f.lat_deg for f in u])
    lon = np.array([f.lon_deg for f in u])
    inside = np.atleast_1d(hdmap.contains(lat, lon))
    name = Path(track.path).name
    if not inside.any():
        raise OffMapError(
            f"{name}: the track lies outside the map {hdmap.name}: track {track.extent_text()}; "
            f"map {hdmap.bounds_text()}"
            + (
                "; a track in map metres needs --frame map"
                if max(np.abs(lat).max(), np.abs(lon).max()) < 1.0
                else ""
            )
        )
    out = int((~inside).sum())
    if out:
        return [f"{out} of {len(u)} fixes lie outside the map {hdmap.name} ({hdmap.bounds_text()})"]
    return []


def _order(cols: FixColumns, warnings: list[str]) -> FixColumns:
    """Sort by time (stable), mark later duplicates of a time; rows without a time
    stay after the row that precedes them in the file."""
    t = cols.floats("t_s")  # None -> NaN
    timed = ~np.isnan(t)
    idx = np.arange(t.size)
    last = np.maximum.accumulate(np.where(timed, idx, -1))
    keys = np.where(last >= 0, t[np.maximum(last, 0)], -np.inf)  # the last time so far
    down = np.flatnonzero(keys[1:] < keys[:-1])
    if down.size:
        warnings.append(
            f"rows not in time order (first at row {cols.row[down[0] + 1]}); sorted by time"
        )
        order = np.argsort(keys, kind="stable")
        cols, t, timed = cols.take(order.tolist()), t[order], timed[order]
    # later duplicates of a usable fix's time (in time order) are marked; -0.0 is 0.0
    usable = np.zeros(t.size, dtype=bool)
    usable[_usable(cols)] = True
    check = np.flatnonzero(timed & usable)
    _, first, group = np.unique(t[check], return_index=True, return_inverse=True)
    for j in np.flatnonzero(first[group] != np.arange(check.size)).tolist():
        k, k0 = int(check[j]), int(check[first[group[j]]])
        cols.problem[k] = (
            f"row {cols.row[k]}: duplicate timestamp {cols.t_s[k]} (first at row {cols.row[k0]})"
        )
    return cols


def _derive_motion(cols: FixColumns) -> None:
    """Fill missing headings and speeds of usable fixes from the track's own path; given
    ones are kept. Headings: see :func:`service.batch.geo.headings_deg`. Speeds: the
    distance to the neighbouring usable fixes with a time over the time between them
    (central where both exist). GNSS noise makes a derived speed of a standing vehicle
    about ``sigma * sqrt(2) / dt`` rather than 0: the lane model only bounds lane changes
    by it."""
    usable = _usable(cols)
    lat = cols.floats("lat_deg")  # None (unusable rows) -> NaN
    lon = cols.floats("lon_deg")
    # None -> NaN: a given heading, speed or time is finite (the readers refuse others)
    no_heading = np.isnan(cols.floats("heading_deg")[usable])
    local: tuple[np.ndarray, np.ndarray] | None = None  # metres of the usable fixes
    if no_heading.any():
        local = enu_m(lat[usable], lon[usable], lat[usable[0]], lon[usable[0]])
        h = headings_deg(*local)
        fill = no_heading & np.isfinite(h)
        _set(cols.heading_deg, usable[fill], h[fill].tolist())  # Python floats
        _set(cols.heading_derived, usable[fill], [True] * int(fill.sum()))
    t = cols.floats("t_s")
    timed = usable[~np.isnan(t[usable])]
    no_speed = np.isnan(cols.floats("speed_mps")[timed])
    if timed.size < 2 or not no_speed.any():
        return
    if local is None or timed.size < usable.size:  # the same frame as each alone
        local = enu_m(lat[timed], lon[timed], lat[timed[0]], lon[timed[0]])
    e, n = local
    t = t[timed]
    lo = np.maximum(np.arange(timed.size) - 1, 0)
    hi = np.minimum(np.arange(timed.size) + 1, timed.size - 1)
    dist = np.hypot(e[hi] - e[lo], n[hi] - n[lo])
    dt = t[hi] - t[lo]
    with np.errstate(divide="ignore", invalid="ignore"):
        v = dist / dt  # IEEE division, the same in bulk as one by one
    fill = no_speed & (dt > 0) & np.isfinite(v)
    _set(cols.speed_mps, timed[fill], v[fill].tolist())
    _set(cols.speed_derived, timed[fill], [True] * int(fill.sum()))
