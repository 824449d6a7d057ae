"""The correction pipeline on a 3-lane test road: HMM against per-frame decisions,
unmatched and bad rows kept, outputs written, score."""

from __future__ import annotations

import csv
import json
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pytest

from service.batch.correct import DriveCorrector, lane_polylines_near
from service.batch.outputs import CSV_COLUMNS, write_csv, write_geojson, write_gpx, write_plot
from service.batch.score import score
from tests.service.batch.conftest import make_drive, write_drive


def test_correct__hmm_beats_noisy_per_frame_decisions(
    oracle_localizer, hdmap, tmp_path: Path
) -> None:
    d = make_drive(hdmap, n=40)
    track = write_drive(d, tmp_path / "drive")
    corrector = DriveCorrector(oracle_localizer, batch_size=7)
    res = corrector.correct_file(track)
    assert len(res.rows) == 40 and res.summary.matched == 40
    hmm = np.array([r.lane_from_left for r in res.rows])
    frame = np.array([r.frame_lane_from_left for r in res.rows])
    acc_hmm = np.mean(hmm == d.lanes)
    acc_frame = np.mean(frame == d.lanes)
    # the oracle is wrong on ~30 % of frames; the single-frame answer (camera x GNSS)
    # repairs some, the decoded drive nearly all
    assert acc_frame < 0.9
    assert acc_hmm >= 0.95 and acc_hmm > acc_frame + 0.05
    assert res.summary.lane_changes == 1
    # snapping moved the fixes west (the GNSS bias is 1.5 m east): left of north travel
    corr = [r.lateral_correction_m for r in res.rows if r.lane_from_left == d.lanes[0]]
    assert np.median(corr) == pytest.approx(1.5, abs=0.8)
    assert all(0.0 <= r.confidence <= 1.0 for r in res.rows)
    assert oracle_localizer.predictor.calls == 6  # ceil(40 / 7) batches

    out = tmp_path / "out.csv"
    write_csv(out, res.rows)
    rep = score(tmp_path / "drive" / "truth.csv", out)
    assert rep.joined == 40
    assert rep.lane_accuracy_hmm == pytest.approx(acc_hmm)
    assert rep.lane_accuracy_frame == pytest.approx(acc_frame)
    assert rep.lateral_rmse_raw_m > 1.2  # bias 1.5 m + noise
    assert rep.lateral_rmse_hmm_m < 0.8 * rep.lateral_rmse_raw_m
    assert "offline HMM" in rep.as_text()


def test_correct__bad_rows_and_missing_frames_are_kept_and_marked(
    oracle_localizer, hdmap, tmp_path: Path
) -> None:
    d = make_drive(hdmap, n=12)
    track = write_drive(d, tmp_path / "drive")
    lines = track.read_text().splitlines()
    lines[3] = lines[3].replace(lines[3].split(",")[0], "garbage", 1)  # unparseable time
    lines[5] = "5.0,10.0,10.0,3.0,frames/004.png"  # far off the map
    lines.append("9.0,49.0,8.4,3.0,frames/none.png")  # missing frame (time after the rest)
    track.write_text("\n".join(lines) + "\n")
    (tmp_path / "drive" / "frames" / "007.png").write_bytes(b"not an image")
    res = DriveCorrector(oracle_localizer).correct_file(track)
    assert len(res.rows) == 13  # nothing dropped
    notes = {r.row: r.note for r in res.rows}
    assert "line 4" in notes[3] and "timestamp" in notes[3]
    assert "no road matched" in notes[5]
    assert any(n and "frame missing" in n for n in notes.values())
    assert any(n and "frame unreadable" in n and "007.png" in n for n in notes.values())
    unmatched = [r for r in res.rows if r.row in (3, 5)]
    assert all(r.corrected_lat_deg is None and not r.accepted for r in unmatched)
    # fixes without a usable frame are still corrected from GNSS + map
    r7 = next(r for r in res.rows if r.image == "frames/007.png")
    assert r7.corrected_lat_deg is not None and r7.frame_lane_from_left is None


def test_outputs__csv_geojson_gpx_plot(oracle_localizer, hdmap, tmp_path: Path) -> None:
    d = make_drive(hdmap, n=10)
    res = DriveCorrector(oracle_localizer).correct_file(write_drive(d, tmp_path / "drive"))
    write_csv(tmp_path / "o.csv", res.rows)
    with open(tmp_path / "o.csv") as f:
        rows = list(csv.DictReader(f))
    assert tuple(rows[0].keys()) == CSV_COLUMNS and len(rows) == 10
    assert float(rows[0]["corrected_lat"]) == pytest.approx(res.rows[0].corrected_lat_deg, abs=1e-8)
    write_geojson(tmp_path / "o.geojson", res.rows)
    doc = json.loads((tmp_path / "o.geojson").read_text())
    tracks = {
        f["properties"].get("track"): f for f in doc["features"] if "track" in f["properties"]
    }
    assert len(tracks["raw"]["geometry"]["coordinates"]) == 10
    assert len(tracks["corrected"]["geometry"]["coordinates"]) == 10
    write_gpx(tmp_path / "o.gpx", res.rows)
    root = ET.parse(tmp_path / "o.gpx").getroot()
    ns = {"g": "http://www.topografix.com/GPX/1/1"}
    assert [t.find("g:name", ns).text for t in root.findall("g:trk", ns)] == ["raw", "corrected"]
    assert len(root.findall(".//g:trkpt", ns)) == 20
    lines = lane_polylines_near(hdmap, res.rows)
    assert len(lines) == 6  # 3 lanes x 2 boundaries
    write_plot(tmp_path / "o.png", res.rows, hdmap.to_local, lines, title="test")
    import cv2

    img = cv2.imread(str(tmp_path / "o.png"))
    assert img is not None and img.shape[0] > 500 and img.std() > 5
