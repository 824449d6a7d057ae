"""simulate-drive: files, true lanes, GNSS error size; then correct + score on it."""

from __future__ import annotations

import csv
from pathlib import Path

import cv2
import numpy as np
import pytest

from mapmatch import HDMap
from service.batch.geo import enu_m
from service.cli import main
from service.datagen.drive import GnssErrorModel, TruePose, gnss_errors, simulate_drive
from service.datagen.errors import DatagenError

DEMO = Path(__file__).resolve().parents[3] / "mapmatch" / "data" / "demo_city.osm"
FZI = (
    Path(__file__).resolve().parents[3]
    / ".."
    / "shared"
    / "data"
    / "maps"
    / "lanelet2"
    / "fzi_lanelet2"
    / "mapping_example.osm"
)


def _csv(p: Path) -> list[dict[str, str]]:
    with open(p) as f:
        return list(csv.DictReader(f))


def test_gnss_errors__size_bias_and_dropouts() -> None:
    poses = [TruePose(k * 0.2, 0.0, 2.0 * k, 0.0, "a") for k in range(3000)]
    model = GnssErrorModel(
        lateral_bias_sigma_m=0.0, walk_sigma_m=1.0, white_sigma_m=0.5, dropout_rate_hz=0.05
    )
    dx, dy, keep = gnss_errors(poses, model, 5.0, np.random.default_rng(0))
    assert np.std(dy) == pytest.approx(np.sqrt(1.0 + 0.25), rel=0.35)
    assert keep[:10].all() and 0.0 < (~keep).mean() < 0.3
    # a pure lateral bias moves fixes across the travel direction only (north: west/east)
    model = GnssErrorModel(
        lateral_bias_sigma_m=2.0, walk_sigma_m=1e-9, white_sigma_m=1e-9, dropout_rate_hz=0
    )
    dx, dy, _ = gnss_errors(poses[:10], model, 5.0, np.random.default_rng(1))
    assert np.all(np.abs(dy) < 1e-6) and np.ptp(dx) < 1e-6 and abs(dx[0]) > 0.01


def test_simulate_drive__demo_map_files_and_truth(tmp_path: Path) -> None:
    from mapmatch import HDMap

    if not DEMO.exists():
        pytest.skip("demo map not generated yet")
    hdmap = HDMap.load(DEMO)
    s = simulate_drive(hdmap, tmp_path / "d", seconds=3.0, hz=2.0, seed=3, size_wh=(96, 64))
    assert s["frames"] == 6
    track, truth = _csv(tmp_path / "d" / "track.csv"), _csv(tmp_path / "d" / "truth.csv")
    assert [r["timestamp"] for r in track] == [r["timestamp"] for r in truth]
    assert all(r["lane_id"] and int(r["lane_from_left"]) < int(r["lane_count"]) for r in truth)
    img = cv2.imread(str(tmp_path / "d" / track[0]["image"]))
    assert img.shape == (64, 96, 3) and img.std() > 10  # a rendered road, not a blank
    cap = cv2.VideoCapture(str(tmp_path / "d" / "drive.mp4"))
    assert int(cap.get(cv2.CAP_PROP_FRAME_COUNT)) == 6
    cap.release()
    # GNSS error is metres, not zero, not hundreds
    lat = np.array([float(r["lat"]) for r in track])
    lon = np.array([float(r["lon"]) for r in track])
    tl = np.array([float(r["lat"]) for r in truth])
    tn = np.array([float(r["lon"]) for r in truth])
    e, n = enu_m(lat, lon, tl[0], tn[0])
    te, tnn = enu_m(tl, tn, tl[0], tn[0])
    err = np.hypot(e - te, n - tnn)
    assert 0.1 < err.mean() < 15.0


def test_simulate_drive__bad_mount() -> None:
    with pytest.raises(DatagenError, match="unknown mount"):
        simulate_drive(None, "/nonexistent", mount="helmet")


def test_simulate_correct_score__real_lanelet2_map_one_command_each(
    checkpoint_path, tmp_path, capsys
) -> None:
    if not FZI.exists():
        pytest.skip("shared Lanelet2 maps absent")
    d = tmp_path / "drive"
    assert main(["simulate-drive", "--map", str(FZI), "--out", str(d), "--seconds", "3", "--hz", "2",
                 "--seed", "1", "--size", "96x64", "--mount", "dashboard"]) == 0  # fmt: skip
    assert main(["correct", str(d / "track.csv"), "--map", str(FZI), "--out", str(tmp_path / "c.csv"),
                 "--weights", str(checkpoint_path), "--no-progress"]) == 0  # fmt: skip
    assert (
        main(["score", "--truth", str(d / "truth.csv"), "--corrected", str(tmp_path / "c.csv")])
        == 0
    )
    out = capsys.readouterr().out
    assert "lateral RMSE" in out and "offline HMM" in out
    rows = _csv(tmp_path / "c.csv")
    assert len(rows) == len(_csv(d / "track.csv"))


def test_simulate_drive__look_changes_frames_not_route_or_truth(tmp_path: Path) -> None:
    from mapmatch import HDMap

    if not DEMO.exists():
        pytest.skip("demo map not generated yet")
    hdmap = HDMap.load(DEMO)
    kw = dict(seconds=2.0, hz=2.0, seed=5, size_wh=(96, 64), video=False)
    a = simulate_drive(hdmap, tmp_path / "a", **kw)
    b = simulate_drive(hdmap, tmp_path / "b", look="wild", **kw)
    assert b["look"] == "wild" and a["look"] == "default"
    assert _csv(tmp_path / "a" / "truth.csv") == _csv(tmp_path / "b" / "truth.csv")
    ta, tb = _csv(tmp_path / "a" / "track.csv"), _csv(tmp_path / "b" / "track.csv")
    assert [(r["lat"], r["lon"]) for r in ta] == [(r["lat"], r["lon"]) for r in tb]
    ia = cv2.imread(str(tmp_path / "a" / ta[0]["image"])).astype(float)
    ib = cv2.imread(str(tmp_path / "b" / tb[0]["image"])).astype(float)
    assert np.abs(ia - ib).mean() > 5.0  # another look, not the default grey road
    # one look for the drive: the sky colour (top rows) stays put from frame to frame
    ib2 = cv2.imread(str(tmp_path / "b" / tb[-1]["image"])).astype(float)
    assert np.abs(ib[:4].mean((0, 1)) - ib2[:4].mean((0, 1))).max() < 25.0


def test_simulate_drive__unknown_look_is_refused_before_any_work() -> None:
    with pytest.raises(DatagenError, match="unknown look 'neon'"):
        simulate_drive(None, "/nonexistent", look="neon")


def test_simulate_drive__heading_noise_follows_the_error_model(tmp_path) -> None:
    """``GnssErrorModel.heading_sigma_deg`` sets the reported heading's noise (it was
    ignored: 3 degrees were hard-coded); positions stay those of the seed."""
    if not DEMO.exists():
        pytest.skip("demo map not generated yet")
    hdmap = HDMap.load(DEMO)
    kw = dict(seconds=2.0, hz=2.0, seed=5, size_wh=(96, 64), video=False)
    simulate_drive(hdmap, tmp_path / "a", gnss=GnssErrorModel(heading_sigma_deg=0.0), **kw)
    simulate_drive(hdmap, tmp_path / "b", gnss=GnssErrorModel(heading_sigma_deg=30.0), **kw)
    ta, tb = _csv(tmp_path / "a" / "track.csv"), _csv(tmp_path / "b" / "track.csv")
    assert [(r["lat"], r["lon"]) for r in ta] == [(r["lat"], r["lon"]) for r in tb]
    diff = [
        abs((float(a["heading"]) - float(b["heading"]) + 180) % 360 - 180)
        for a, b in zip(ta, tb, strict=True)
    ]
    assert max(diff) > 5.0


def test_simulate_drive__stated_accuracy_is_the_68_percent_radius(tmp_path) -> None:
    """The track's ``accuracy`` is a 68 % horizontal radius (service.drive_files), so the
    lane model's per-axis sigma, accuracy / 1.5096, must be the simulated lateral error's
    sigma: it was the sigma itself, which made every simulated fix look 1.5x better than
    it was."""
    from mapmatch.types import RADIUS68_PER_SIGMA

    if not DEMO.exists():
        pytest.skip("demo map not generated yet")
    hdmap = HDMap.load(DEMO)
    model = GnssErrorModel(lateral_bias_sigma_m=1.2, walk_sigma_m=0.9, white_sigma_m=0.4)
    lateral_sigma = float(np.sqrt(1.2**2 + 0.9**2 + 0.4**2))
    simulate_drive(
        hdmap,
        tmp_path / "d",
        seconds=20.0,
        hz=2.0,
        seed=4,
        size_wh=(32, 24),
        video=False,
        gnss=model,
    )
    stated = np.array([float(r["accuracy"]) for r in _csv(tmp_path / "d" / "track.csv")])
    per_axis = stated / RADIUS68_PER_SIGMA
    # each fix states the radius times a factor drawn in [0.8, 1.25] (a phone's jitter)
    assert np.all(per_axis >= 0.8 * lateral_sigma - 0.01)
    assert np.all(per_axis <= 1.25 * lateral_sigma + 0.01)
