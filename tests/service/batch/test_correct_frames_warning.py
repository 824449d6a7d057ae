"""``lanenav correct`` says so when most fixes found no frame (a wrong ``--images``)."""

from __future__ import annotations

import csv

from service.cli import main
from tests.service.batch.conftest import make_drive, write_drive


def _correct(track, map_path, checkpoint_path, out, *extra) -> int:
    return main(["correct", str(track), "--map", str(map_path), "--out", str(out),
                 "--weights", str(checkpoint_path), "--no-progress", *extra])  # fmt: skip


def test_correct_cli__warns_when_few_fixes_found_a_frame(
    checkpoint_path, map_path, hdmap, tmp_path, capsys
):
    track = write_drive(make_drive(hdmap, n=8), tmp_path / "d", with_frames=False)
    assert _correct(track, map_path, checkpoint_path, tmp_path / "o.csv") == 0
    text = capsys.readouterr().out
    assert "8 usable, 0 with a frame" in text
    assert "warning: only 0 of 8 usable fixes found a frame" in text


def test_correct_cli__no_frame_warning_when_frames_are_found(
    checkpoint_path, map_path, hdmap, tmp_path, capsys
):
    track = write_drive(make_drive(hdmap, n=8), tmp_path / "d")
    assert _correct(track, map_path, checkpoint_path, tmp_path / "o.csv") == 0
    text = capsys.readouterr().out
    assert "8 with a frame" in text and "found a frame" not in text


def test_correct_cli__track_without_frames_explains_the_note(
    checkpoint_path, map_path, hdmap, tmp_path, capsys
):
    d = make_drive(hdmap, n=6)
    rows = ["timestamp,lat,lon"] + [
        f"{t:.3f},{a:.9f},{o:.9f}" for t, a, o in zip(d.t_s, d.lat, d.lon, strict=True)
    ]
    track = tmp_path / "gnss_only.csv"
    track.write_text("\n".join(rows) + "\n")
    out = tmp_path / "o.csv"
    assert _correct(track, map_path, checkpoint_path, out) == 0
    assert "only 0 of 6 usable fixes found a frame" in capsys.readouterr().out
    with open(out) as f:
        notes = {r["note"] for r in csv.DictReader(f)}
    assert any("no image column and no --images or --video" in n for n in notes), notes
