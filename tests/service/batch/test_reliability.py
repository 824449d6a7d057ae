"""``lanenav correct`` on hostile or careless input (issue 21), each run in a child process
under a memory and a time cap: bounded memory and time, one clear line and exit 2 where
the input cannot be used, never a traceback."""

from __future__ import annotations

import csv
import os
from pathlib import Path

import pytest

from tests.service.capped import assert_clean_refusal, run_cli


def _correct(track: Path, map_path: Path, tmp_path: Path, *extra: str):
    return run_cli(
        ["correct", str(track), "--map", str(map_path), "--out", str(tmp_path / "out.csv"),
         "--no-progress", *extra]
    )  # fmt: skip


def test_correct_cli__1970_versus_now_gap_is_two_segments_in_bounded_memory(
    tmp_path: Path,
) -> None:
    # two fixes 54 years apart on the demo map: the lane model once built arrays the length
    # of the gap (21 GB, killed by the kernel); the drive is now cut at the gap
    p = tmp_path / "gap.csv"
    p.write_text("timestamp,lat,lon\n0,50.93748,6.96186\n1714564800,50.93748,6.96190\n")
    r = run_cli(["correct", str(p), "--out", str(tmp_path / "out.csv"), "--no-progress"])
    assert r.returncode == 0 and "Traceback" not in r.stderr, r.stderr[-2000:]
    assert "cut into 2 segments" in r.stdout
    with open(tmp_path / "out.csv") as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == 2 and "new segment" in rows[1]["note"]


@pytest.mark.parametrize(
    ("name", "content", "message"),
    [
        ("huge_times.csv", "timestamp,lat,lon\n1e308,49.0,8.4\n-1e308,49.0,8.4\n", "out of range"),
        ("year9999.csv", "timestamp,lat,lon\n9999-12-31T23:59:59Z,49.0,8.4\n", "out of range"),
        ("year1.csv", "timestamp,lat,lon\n0001-01-01T00:00:00+01:00,49.0,8.4\n", "out of range"),
        ("long_field.csv", "timestamp,lat,lon\n0,49.0," + "8" * 200_000 + "\n", "field larger"),
        ("nul.csv", "timestamp,lat,lon\n0,49.0,8.4\x00\n", "bad longitude"),
        ("deep.geojson", '{"type": "Feature", "geometry": ' + "[" * 100_000 + "]" * 100_000 + "}",
         "nested too deep"),
    ],
)  # fmt: skip
def test_correct_cli__malformed_track_is_one_line_and_exit_2(
    map_path: Path, tmp_path: Path, name: str, content: str, message: str
) -> None:
    p = tmp_path / name
    p.write_text(content)
    assert_clean_refusal(_correct(p, map_path, tmp_path), message)


def test_correct_cli__file_over_the_size_limit_is_refused_before_reading(
    map_path: Path, tmp_path: Path
) -> None:
    # a 1 GB sparse file was read whole (2.4 GB peak) before failing; the child has 3 GiB
    # of address space with the model's libraries loaded, so reading it would not fit
    p = tmp_path / "sparse.csv"
    with open(p, "wb") as f:
        f.truncate(2**30)
    assert_clean_refusal(_correct(p, map_path, tmp_path), "over the limit of")


def test_correct_cli__too_many_rows_is_refused(map_path: Path, tmp_path: Path) -> None:
    p = tmp_path / "long.csv"
    p.write_text("timestamp,lat,lon\n" + "".join(f"{i},49.0,8.4\n" for i in range(50)))
    os.environ["LANENAV_TRACK_MAX_FIXES"] = "10"
    try:
        r = _correct(p, map_path, tmp_path)
    finally:
        del os.environ["LANENAV_TRACK_MAX_FIXES"]
    assert_clean_refusal(r, "more than 10 rows")
