"""Read a recorded GNSS track (CSV, GPX or GeoJSON), validate it row by row.

A track is kept whole: every input row becomes a :class:`TrackFix`, in time order.
Rows that cannot be used (no position, unparseable time, a time already seen) carry a
``problem`` naming the row and are passed through to the output marked, never dropped.
What can be repaired is repaired with a warning: unsorted rows are sorted, a heading out
of range is wrapped, a bad heading or accuracy is replaced (derived from the track, or
the default accuracy).

Times: a number is seconds (Unix time or any other origin, the track's own clock); a
text is ISO 8601 (``2024-05-01T12:00:00.5Z``; without a zone it is read as UTC).
Headings are degrees clockwise from north; accuracy is the 1-sigma horizontal error in
metres.
"""

from __future__ import annotations

import csv
import json
import logging
import math
import re
import xml.etree.ElementTree as ET
from dataclasses import dataclass, replace
from datetime import UTC, datetime
from pathlib import Path

import numpy as np

from service.batch.errors import TrackError
from service.batch.geo import enu_m, headings_deg

log = logging.getLogger(__name__)

DEFAULT_ACCURACY_M = 5.0

# accepted column names (lower case) for each field
_ALIASES: dict[str, tuple[str, ...]] = {
    "timestamp": ("timestamp", "time", "t", "t_s", "timestamp_s"),
    "lat": ("lat", "latitude", "lat_deg"),
    "lon": ("lon", "lng", "long", "longitude", "lon_deg"),
    "heading": ("heading", "heading_deg", "course", "bearing"),
    "accuracy": ("accuracy", "accuracy_m", "acc", "hacc", "horizontal_accuracy"),
    "image": ("image", "frame", "file", "filename"),
}
REQUIRED = ("timestamp", "lat", "lon")


@dataclass(frozen=True, slots=True)
class TrackFix:
    """One row of the input track.

    ``row``: 1-based data row in the source (CSV: line number minus the header; GPX and
    GeoJSON: point number). ``t_s``: seconds on the track's clock. ``heading_deg``:
    clockwise from north, ``heading_derived`` True when it was computed from the track.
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

    @property
    def usable(self) -> bool:
        return self.problem is None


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
            raise ValueError(f"not finite: {s!r}")
        return v
    # "2014-09-10 06:54:07+0200" -> fromisoformat wants +02:00
    s2 = re.sub(r"([+-]\d\d)(\d\d)$", r"\1:\2", s)
    try:
        dt = datetime.fromisoformat(s2)
    except ValueError as e:
        raise ValueError(f"not a number or ISO 8601 time: {s!r}") from e
    if dt.tzinfo is None:
        dt = dt.replace(tzinfo=UTC)
    return dt.timestamp()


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
) -> TrackFix:
    problems: list[str] = []
    t_s = lat_deg = lon_deg = heading_deg = None
    acc = DEFAULT_ACCURACY_M
    try:
        if t is None:
            raise ValueError("missing")
        t_s = parse_time_s(t)
    except ValueError as e:
        problems.append(f"unparseable timestamp ({e})")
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
    image = image.strip() if image and image.strip() else None
    return TrackFix(
        row=row,
        t_s=t_s,
        lat_deg=lat_deg,
        lon_deg=lon_deg,
        heading_deg=heading_deg,
        accuracy_m=acc,
        image=image,
        problem=f"{where}: " + "; ".join(problems) if problems else None,
    )


def _read_csv(path: Path, warnings: list[str]) -> list[TrackFix]:
    try:
        text = path.read_text(encoding="utf-8-sig")
    except (OSError, UnicodeDecodeError) as e:
        raise TrackError(f"{path}: cannot read track ({e})") from e
    reader = csv.reader(text.splitlines())
    try:
        header = next(reader)
    except StopIteration:
        raise TrackError(
            f"{path}: empty file, expected a header with timestamp, lat, lon"
        ) from None
    names = [h.strip().lower() for h in header]
    col: dict[str, int] = {}
    for field, aliases in _ALIASES.items():
        for i, n in enumerate(names):
            if n in aliases:
                col[field] = i
                break
    missing = [f for f in REQUIRED if f not in col]
    if missing:
        raise TrackError(
            f"{path}: missing column(s) {', '.join(missing)} "
            f"(header is {', '.join(names) or 'empty'}; need timestamp, lat, lon)"
        )
    fixes = []
    for line_no, values in enumerate(reader, start=2):
        if not any(v.strip() for v in values):
            continue

        def get(field: str, values: list[str] = values) -> str | None:
            i = col.get(field)
            return values[i] if i is not None and i < len(values) else None

        fixes.append(
            _make_fix(
                line_no - 1,
                f"{path.name} line {line_no}",
                get("timestamp"),
                get("lat"),
                get("lon"),
                get("heading"),
                get("accuracy"),
                get("image"),
                warnings,
            )
        )
    return fixes


def _local(tag: str) -> str:
    return tag.rsplit("}", 1)[-1]


def _accuracy_from_hdop(hdop: str | None) -> str | None:
    """GPX carries no accuracy in metres; HDOP times a typical 5 m user range error is
    the usual stand-in."""
    try:
        return None if hdop is None else str(float(hdop) * 5.0)
    except ValueError:
        return None


def _read_gpx(path: Path, warnings: list[str]) -> list[TrackFix]:
    try:
        root = ET.parse(path).getroot()
    except (OSError, ET.ParseError) as e:
        raise TrackError(f"{path}: not a readable GPX file ({e})") from e
    if _local(root.tag) != "gpx":
        raise TrackError(f"{path}: root element is <{_local(root.tag)}>, not <gpx>")
    points = [el for el in root.iter() if _local(el.tag) == "trkpt"]
    if not points:
        points = [el for el in root.iter() if _local(el.tag) == "rtept"]
    fixes = []
    for i, el in enumerate(points, start=1):
        child = {_local(c.tag): (c.text or "") for c in el.iter() if c is not el}
        fixes.append(
            _make_fix(
                i,
                f"{path.name} point {i}",
                child.get("time"),
                el.get("lat"),
                el.get("lon"),
                child.get("course") or child.get("heading"),
                child.get("accuracy") or _accuracy_from_hdop(child.get("hdop")),
                child.get("image"),
                warnings,
            )
        )
    return fixes


def _read_geojson(path: Path, warnings: list[str]) -> list[TrackFix]:
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
        raise TrackError(f"{path}: not a readable GeoJSON file ({e})") from e
    feats = doc.get("features", [doc]) if isinstance(doc, dict) else []
    fixes: list[TrackFix] = []
    for feat in feats:
        geom = (feat or {}).get("geometry") or {}
        props = (feat or {}).get("properties") or {}

        def prop(*names: str, props: dict = props) -> str | None:
            for n in names:
                if props.get(n) is not None:
                    return str(props[n])
            return None

        if geom.get("type") == "Point":
            lon, lat = (geom.get("coordinates") or [None, None])[:2]
            i = len(fixes) + 1
            fixes.append(
                _make_fix(
                    i,
                    f"{path.name} feature {i}",
                    prop(*_ALIASES["timestamp"]),
                    None if lat is None else str(lat),
                    None if lon is None else str(lon),
                    prop(*_ALIASES["heading"]),
                    prop(*_ALIASES["accuracy"]),
                    prop(*_ALIASES["image"]),
                    warnings,
                )
            )
        elif geom.get("type") == "LineString":
            times = props.get("coordTimes") or props.get("times") or []
            for k, c in enumerate(geom.get("coordinates") or []):
                i = len(fixes) + 1
                t = times[k] if k < len(times) else None
                fixes.append(
                    _make_fix(
                        i,
                        f"{path.name} point {i}",
                        None if t is None else str(t),
                        str(c[1]),
                        str(c[0]),
                        None,
                        None,
                        None,
                        warnings,
                    )
                )
    return fixes


def read_track(path: str | Path) -> Track:
    """Read and validate a track; see the module docstring for what is repaired.

    Raises :class:`TrackError` when the file cannot be used at all: missing, unreadable,
    missing required columns, or not a single usable fix.
    """
    p = Path(path)
    if not p.is_file():
        raise TrackError(f"{p}: track file not found")
    warnings: list[str] = []
    suffix = p.suffix.lower()
    if suffix == ".gpx":
        fixes = _read_gpx(p, warnings)
    elif suffix in (".geojson", ".json"):
        fixes = _read_geojson(p, warnings)
    else:
        fixes = _read_csv(p, warnings)
    if not fixes:
        raise TrackError(f"{p}: no fixes in the track")
    fixes = _order(fixes, warnings)
    usable = [f for f in fixes if f.usable]
    if not usable:
        raise TrackError(
            f"{p}: none of the {len(fixes)} fixes is usable; first: {fixes[0].problem}"
        )
    bad = len(fixes) - len(usable)
    if bad:
        warnings.append(
            f"{bad} of {len(fixes)} fixes unusable (kept and marked); first: "
            f"{next(f.problem for f in fixes if not f.usable)}"
        )
    fixes = derive_headings(fixes)
    for w in warnings:
        log.warning(w)
    return Track(path=str(p), fixes=tuple(fixes), warnings=tuple(warnings))


def _order(fixes: list[TrackFix], warnings: list[str]) -> list[TrackFix]:
    """Sort by time (stable), mark later duplicates of a time; rows without a time
    stay after the row that precedes them in the file."""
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
    out: list[TrackFix] = []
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


def derive_headings(fixes: list[TrackFix]) -> list[TrackFix]:
    """Fill missing headings of usable fixes from the track's own path (see
    :func:`service.batch.geo.headings_deg`); given headings are kept."""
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
