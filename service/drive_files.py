"""The two CSV files of a simulated drive, written and read in one place.

``track.csv`` is what the phone logged: ``timestamp`` (s, UNIX), ``lat``, ``lon`` (deg,
WGS84), ``heading`` (deg clockwise from north), ``accuracy`` (m, the stated 68 % radius),
``image`` (the frame's path relative to the drive folder). ``truth.csv`` is where the
vehicle really was at the same timestamps: ``lat``, ``lon``, ``lane_id`` (the map's lane),
``lane_from_left`` and ``lane_count`` (empty where the truth is unknown: off the lane
graph, or a lane outside the matched cross-section). Dropped fixes are missing from both.

``service.datagen.drive`` writes them and ``lanenav bench fusion`` reads them here
(:func:`read_drive`, typed rows); ``lanenav score`` reads ``truth.csv``, and the
``lanenav correct`` output it is scored against, as text rows (:func:`read_rows`: it joins
on the timestamp as written and takes an empty cell as unknown). The offline correction
(``service.batch``) reads ``track.csv`` as one of its GNSS formats.
"""

from __future__ import annotations

import csv
from dataclasses import dataclass
from pathlib import Path

TRACK_COLUMNS = ("timestamp", "lat", "lon", "heading", "accuracy", "image")
TRUTH_COLUMNS = ("timestamp", "lat", "lon", "lane_id", "lane_from_left", "lane_count")


@dataclass(frozen=True, slots=True)
class TrackRow:
    """One logged fix of ``track.csv``."""

    t_s: float
    lat_deg: float
    lon_deg: float
    heading_deg: float
    accuracy_m: float
    image: str

    def line(self) -> str:
        return (
            f"{self.t_s:.3f},{self.lat_deg:.9f},{self.lon_deg:.9f},{self.heading_deg:.2f},"
            f"{self.accuracy_m:.2f},{self.image}"
        )


@dataclass(frozen=True, slots=True)
class TruthRow:
    """The true position and lane at one fix of ``truth.csv`` (None: unknown)."""

    t_s: float
    lat_deg: float
    lon_deg: float
    lane_id: str | None
    lane_from_left: int | None
    lane_count: int | None

    def line(self) -> str:
        def opt(v: object) -> str:
            return "" if v is None else str(v)

        return (
            f"{self.t_s:.3f},{self.lat_deg:.9f},{self.lon_deg:.9f},{self.lane_id or ''},"
            f"{opt(self.lane_from_left)},{opt(self.lane_count)}"
        )


def write_drive(out_dir: str | Path, track: list[TrackRow], truth: list[TruthRow]) -> None:
    """``track.csv`` and ``truth.csv`` into ``out_dir`` (which must exist)."""
    out = Path(out_dir)
    for name, columns, rows in (
        ("track.csv", TRACK_COLUMNS, track),
        ("truth.csv", TRUTH_COLUMNS, truth),
    ):
        (out / name).write_text("\n".join([",".join(columns), *(r.line() for r in rows)]) + "\n")


def read_drive(drive_dir: str | Path) -> tuple[list[TrackRow], list[TruthRow]]:
    """The rows of a drive folder's ``track.csv`` and ``truth.csv`` (same length)."""
    d = Path(drive_dir)
    track = [
        TrackRow(*(float(r[c]) for c in TRACK_COLUMNS[:5]), r["image"])
        for r in _csv_rows(d / "track.csv")
    ]
    truth = [
        TruthRow(
            *(float(r[c]) for c in TRUTH_COLUMNS[:3]),
            r["lane_id"] or None,
            *(int(r[c]) if r[c] else None for c in TRUTH_COLUMNS[4:]),
        )
        for r in _csv_rows(d / "truth.csv")
    ]
    return track, truth


class DriveFileError(ValueError):
    """A drive CSV that cannot be read, or lacks a row or a needed column."""


def read_rows(path: str | Path, needed: tuple[str, ...]) -> list[dict[str, str]]:
    """The rows of a CSV with a header as ``{column: text}``; raises :class:`DriveFileError`
    (naming the file) when it cannot be read, has no rows or lacks a column of ``needed``."""
    try:
        with open(path, newline="", encoding="utf-8") as f:
            rows = list(csv.DictReader(f))
            header = rows[0].keys() if rows else []
    except OSError as e:
        raise DriveFileError(f"{path}: cannot read ({e})") from e
    missing = [c for c in needed if c not in header]
    if not rows:
        raise DriveFileError(f"{path}: no rows")
    if missing:
        raise DriveFileError(f"{path}: missing column(s) {', '.join(missing)}")
    return rows


def _csv_rows(path: Path) -> list[dict[str, str]]:
    with open(path, newline="") as f:
        return list(csv.DictReader(f))
