"""``service.drive_files``: the drive CSVs round-trip, in the documented columns."""

from __future__ import annotations

import csv

import pytest

from service.drive_files import (
    TRACK_COLUMNS,
    TRUTH_COLUMNS,
    TrackRow,
    TruthRow,
    read_drive,
    write_drive,
)


def test_drive_files__round_trip_and_unknown_truth(tmp_path) -> None:
    track = [
        TrackRow(1714564800.0, 49.0123456789, 8.4, 359.994, 3.456, "frames/000000.jpg"),
        TrackRow(1714564800.2, 49.0123467, 8.40001, 12.0, 2.0, "frames/000001.jpg"),
    ]
    truth = [
        TruthRow(1714564800.0, 49.01234, 8.4, "1001", 0, 3),
        TruthRow(1714564800.2, 49.01235, 8.40001, None, None, None),
    ]
    write_drive(tmp_path, track, truth)
    with open(tmp_path / "track.csv") as f:
        assert tuple(next(csv.reader(f))) == TRACK_COLUMNS
    with open(tmp_path / "truth.csv") as f:
        assert tuple(next(csv.reader(f))) == TRUTH_COLUMNS
    assert (tmp_path / "truth.csv").read_text().splitlines()[2].endswith(",8.400010000,,,")
    got_track, got_truth = read_drive(tmp_path)
    assert got_truth == truth
    a = got_track[0]
    assert a.t_s == pytest.approx(1714564800.0) and a.lat_deg == pytest.approx(49.012345679)
    assert a.heading_deg == pytest.approx(359.99) and a.accuracy_m == pytest.approx(3.46)
    assert [r.image for r in got_track] == ["frames/000000.jpg", "frames/000001.jpg"]


def test_drive_files__read_rows_names_the_file_and_what_is_missing(tmp_path) -> None:
    from service.drive_files import DriveFileError, read_rows

    ok = tmp_path / "truth.csv"
    ok.write_text("timestamp,lat,lon\n1.000,48.1,11.5\n")
    assert read_rows(ok, ("timestamp", "lat")) == [
        {"timestamp": "1.000", "lat": "48.1", "lon": "11.5"}
    ]
    with pytest.raises(DriveFileError, match=r"truth.csv: missing column\(s\) lane_from_left"):
        read_rows(ok, ("timestamp", "lane_from_left"))
    empty = tmp_path / "empty.csv"
    empty.write_text("timestamp,lat,lon\n")
    with pytest.raises(DriveFileError, match="empty.csv: no rows"):
        read_rows(empty, ())
    with pytest.raises(DriveFileError, match="cannot read"):
        read_rows(tmp_path / "missing.csv", ())


def test_score__unreadable_truth_is_a_batch_error(tmp_path) -> None:
    from service.batch.errors import BatchError
    from service.batch.score import score

    with pytest.raises(BatchError, match="missing.csv: cannot read"):
        score(tmp_path / "missing.csv", tmp_path / "corrected.csv")
