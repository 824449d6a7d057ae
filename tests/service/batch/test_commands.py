"""``lanenav correct`` and ``lanenav score`` end to end with a random-init checkpoint."""

from __future__ import annotations

import csv
from pathlib import Path

import pytest

from service.cli import main
from tests.service.batch.conftest import make_drive, write_drive


def test_correct_cli__single_drive_all_outputs(
    checkpoint_path, map_path, hdmap, tmp_path, capsys
) -> None:
    track = write_drive(make_drive(hdmap, n=8), tmp_path / "d")
    out = tmp_path / "out.csv"
    rc = main(
        [
            "correct", str(track), "--map", str(map_path), "--out", str(out),
            "--weights", str(checkpoint_path), "--geojson", str(tmp_path / "o.geojson"),
            "--gpx", str(tmp_path / "o.gpx"), "--plot", str(tmp_path / "o.png"), "--no-progress",
        ]
    )  # fmt: skip
    text = capsys.readouterr().out
    assert rc == 0, text
    assert "matched to a road     8 (100.0 %)" in text and "lane changes found" in text
    with open(out) as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == 8 and all(r["corrected_lat"] for r in rows)
    assert all(r["frame_lane_from_left"] != "" for r in rows)  # every frame went through the model
    for p in ("o.geojson", "o.gpx", "o.png"):
        assert (tmp_path / p).stat().st_size > 100

    rc = main(["score", "--truth", str(tmp_path / "d" / "truth.csv"), "--corrected", str(out)])
    text = capsys.readouterr().out
    assert rc == 0 and "per frame (no HMM)" in text and "offline HMM" in text


def test_correct_cli__folder_of_drives(checkpoint_path, map_path, hdmap, tmp_path, capsys) -> None:
    for k in range(2):
        write_drive(make_drive(hdmap, n=4, seed=k), tmp_path / "drives" / f"drive{k}")
    rc = main(
        ["correct", str(tmp_path / "drives"), "--map", str(map_path), "--out", str(tmp_path / "out"),
         "--weights", str(checkpoint_path), "--no-progress"]
    )  # fmt: skip
    text = capsys.readouterr().out
    assert rc == 0, text
    assert sorted(p.name for p in (tmp_path / "out").iterdir()) == ["drive0.csv", "drive1.csv"]
    assert "drives: 2 (0 failed), fixes: 8" in text


@pytest.mark.parametrize(
    ("content", "message"),
    [
        ("timestamp,lon\n0,8.4\n", "missing column(s) lat"),
        ("timestamp,lat,lon\n0,10.0,10.0\n", "the track lies outside the map"),
        ("", "empty file"),
    ],
)
def test_correct_cli__bad_track_one_line_error(
    checkpoint_path, map_path, tmp_path, capsys, content: str, message: str
) -> None:
    p = tmp_path / "t.csv"
    p.write_text(content)
    rc = main(["correct", str(p), "--map", str(map_path), "--out", str(tmp_path / "o.csv"),
               "--weights", str(checkpoint_path)])  # fmt: skip
    err = capsys.readouterr().err
    assert rc == 2 and message in err and len(err.strip().splitlines()) == 1


def test_correct_cli__missing_map_and_video(checkpoint_path, hdmap, tmp_path, capsys) -> None:
    track = write_drive(make_drive(hdmap, n=3), tmp_path / "d")
    rc = main(["correct", str(track), "--map", str(tmp_path / "none.osm"), "--out", str(tmp_path / "o.csv"),
               "--weights", str(checkpoint_path)])  # fmt: skip
    assert rc == 2 and "none.osm" in capsys.readouterr().err


def test_score_cli__no_common_timestamps(tmp_path, capsys) -> None:
    (tmp_path / "t.csv").write_text("timestamp,lat,lon,lane_from_left\n1,49,8.4,0\n")
    (tmp_path / "c.csv").write_text(
        "timestamp,lat,lon,corrected_lat,corrected_lon,lane_from_left\n2,49,8.4,49,8.4,0\n"
    )
    rc = main(["score", "--truth", str(tmp_path / "t.csv"), "--corrected", str(tmp_path / "c.csv")])
    assert rc == 2 and "no timestamp in common" in capsys.readouterr().err


def test_correct_cli__video_offset_without_video(tmp_path: Path, capsys) -> None:
    (tmp_path / "t.csv").write_text("timestamp,lat,lon\n0,49,8.4\n")
    rc = main(
        [
            "correct",
            str(tmp_path / "t.csv"),
            "--out",
            str(tmp_path / "o.csv"),
            "--video-offset",
            "2",
        ]
    )
    assert rc == 2 and "--video-offset needs --video" in capsys.readouterr().err


def test_correct_cli__track_columns_are_checked_before_the_map_loads(
    checkpoint_path, tmp_path, capsys
) -> None:
    p = tmp_path / "t.csv"
    p.write_text("time,Breite,Laenge\n0,49,8.4\n")
    # the map does not exist: the track's header is refused first
    rc = main(["correct", str(p), "--map", str(tmp_path / "none.osm"), "--out", str(tmp_path / "o.csv"),
               "--weights", str(checkpoint_path)])  # fmt: skip
    err = capsys.readouterr().err
    assert rc == 2 and "missing column(s) lat, lon" in err and "none.osm" not in err


def test_correct_cli__frames_are_planned_before_the_model_loads(
    map_path, hdmap, tmp_path, capsys
) -> None:
    track = write_drive(make_drive(hdmap, n=3), tmp_path / "d", with_frames=False)
    # the weights do not exist: the missing images folder is reported first, at once
    rc = main(["correct", str(track), "--map", str(map_path), "--out", str(tmp_path / "o.csv"),
               "--images", str(tmp_path / "no_frames"), "--weights", str(tmp_path / "none.pt")])  # fmt: skip
    err = capsys.readouterr().err
    assert rc == 2 and "no_frames: images folder not found" in err and "none.pt" not in err
    assert len(err.strip().splitlines()) == 1
    assert not (tmp_path / "o.csv").exists()


def test_correct_cli__csv_keeps_iso_times_and_has_precision_and_confidence(
    checkpoint_path, map_path, hdmap, tmp_path, capsys
) -> None:
    import csv
    from datetime import UTC, datetime

    track = write_drive(make_drive(hdmap, n=6), tmp_path / "d")
    lines = track.read_text().splitlines()
    iso = []
    for i, line in enumerate(lines[1:]):
        t, rest = line.split(",", 1)
        stamp = (
            datetime.fromtimestamp(1714564800 + float(t), UTC).isoformat().replace("+00:00", "Z")
        )
        iso.append(stamp)
        lines[i + 1] = f"{stamp},{rest}"
    track.write_text("\n".join(lines) + "\n")
    out = tmp_path / "o.csv"
    rc = main(["correct", str(track), "--map", str(map_path), "--out", str(out),
               "--weights", str(checkpoint_path), "--no-progress"])  # fmt: skip
    assert rc == 0, capsys.readouterr().err
    rows = list(csv.DictReader(out.open()))
    assert [r["timestamp"] for r in rows] == iso
    assert {r["map_precision"] for r in rows} == {"surveyed"}
    assert all(0 < float(r["frame_confidence"]) <= 1 for r in rows)
    assert all(0 < float(r["confidence"]) <= 1 for r in rows)
