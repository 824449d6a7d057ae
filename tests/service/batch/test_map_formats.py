"""The maps and tracks users have, end to end: OpenDRIVE and OpenStreetMap maps through
simulate-drive, correct and score; INTERACTION vehicle tracks in map metres as a test of the
lane model on real driving; off-map tracks refused."""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np
import pytest
import shapely

from model.predictor import LanePrediction
from service.cli import main

SHARED = Path(__file__).resolve().parents[3].parent / "shared" / "data"
HIGHWAY_EXIT = SHARED / "maps" / "opendrive" / "esmini" / "highway_exit.xodr"
HELSINKI = SHARED / "maps" / "osm" / "helsinki.osm.pbf"
EP0_MAP = SHARED / "maps" / "lanelet2" / "interaction" / "maps" / "DR_USA_Intersection_EP0.osm_xy"
EP0_TRACKS = (
    SHARED / "gnss" / "interaction_tracks" / "DR_USA_Intersection_EP0_vehicle_tracks_000.csv"
)


def need(p: Path) -> Path:
    if not p.exists():
        pytest.skip(f"{p} not available (../shared absent)")
    return p


def _csv(p: Path) -> list[dict[str, str]]:
    with open(p) as f:
        return list(csv.DictReader(f))


class TruthPredictor:
    """Answers each frame with the lane ``truth.csv`` says, wrong on a share of frames
    (seeded): a model with independent errors, so the test measures map + lane model."""

    threshold = 0.5
    name, version = "truth-oracle", "test"

    def __init__(self, lanes: list[int], counts: list[int], wrong_share: float, seed: int = 0):
        self.lanes, self.counts = lanes, counts
        self.k = 0
        self.rng = np.random.default_rng(seed)
        self.wrong_share = wrong_share

    def _one(self) -> LanePrediction:
        lane, n = self.lanes[self.k], self.counts[self.k]
        self.k += 1
        if n > 1 and self.rng.random() < self.wrong_share:
            lane = (lane + int(self.rng.integers(1, n))) % n
        left = [0.02, 0.02, 0.02]
        left[min(lane, 2)] = 0.96
        right = [0.02, 0.02, 0.02]
        right[min(n - 1 - lane, 2)] = 0.96
        return LanePrediction(
            head="left" if lane <= n - 1 - lane else "right",
            index=min(lane, n - 1 - lane),
            probs={"left": tuple(left), "right": tuple(right)},
            uncertainty={"left": 0.05, "right": 0.05},
            accepted=True,
            vanishing_point_px=(0.0, 0.0),
            horizon=(0.0, 1.0, 0.0),
        )

    def predict(self, img):
        return self._one()

    def predict_batch(self, images):
        return [self._one() for _ in images]


def _simulate(map_path: Path, out: Path, seconds: float, extra: list[str] = ()) -> Path:
    assert main(["simulate-drive", "--map", str(map_path), "--out", str(out), "--seconds",
                 str(seconds), "--hz", "2", "--seed", "4", "--size", "96x64", "--no-video",
                 *extra]) == 0  # fmt: skip
    return out


def _lane_accuracy(hdmap, drive: Path, wrong_share: float = 0.0) -> float:
    """Share of fixes corrected onto the lane the simulator drove (its id, or at its ends the
    next or previous lane, with the same lane from the left), with a camera that reads the
    true lane except on ``wrong_share`` of the frames."""
    from service.batch.correct import DriveCorrector
    from service.localize import Localizer

    truth = _csv(drive / "truth.csv")
    oracle = TruthPredictor(
        [int(r["lane_from_left"]) for r in truth], [int(r["lane_count"]) for r in truth],
        wrong_share,
    )  # fmt: skip
    res = DriveCorrector(Localizer(oracle, hdmap)).correct_file(drive / "track.csv")

    def same(row, t) -> bool:
        # along the lane, a fix right at a lane's end may go to its successor or predecessor
        info = hdmap.lane_info(t["lane_id"])
        near = {t["lane_id"], *info.successors, *info.predecessors}
        return row.lane_id in near and row.lane_from_left == int(t["lane_from_left"])

    return float(np.mean([same(r, t) for r, t in zip(res.rows, truth, strict=True)]))


def test_opendrive__simulate_correct_score_with_origin(tmp_path, checkpoint_path, capsys):
    xodr = need(HIGHWAY_EXIT)
    d = _simulate(xodr, tmp_path / "d", 4.0, ["--map-origin", "57.70,11.97"])
    lat = float(_csv(d / "track.csv")[0]["lat"])
    assert abs(lat - 57.70) < 0.01  # placed at the origin given, not at (0, 0)
    assert main(["correct", str(d / "track.csv"), "--map", str(xodr), "--map-origin", "57.70,11.97",
                 "--out", str(tmp_path / "c.csv"), "--weights", str(checkpoint_path),
                 "--no-progress"]) == 0  # fmt: skip
    assert (
        main(["score", "--truth", str(d / "truth.csv"), "--corrected", str(tmp_path / "c.csv")])
        == 0
    )
    # without the origin the drive is 6,400 km away from the map: refused, not "0 matched"
    code = main(["correct", str(d / "track.csv"), "--map", str(xodr), "--out",
                 str(tmp_path / "x.csv"), "--weights", str(checkpoint_path), "--no-progress"])  # fmt: skip
    err = capsys.readouterr().err
    assert code == 2 and "outside the map highway_exit" in err and "track lat 57." in err


def test_opendrive__drive_corrects_to_the_lane(tmp_path):
    from mapmatch import load_map

    m = load_map(need(HIGHWAY_EXIT), origin=(57.70, 11.97))
    d = _simulate(HIGHWAY_EXIT, tmp_path / "d", 16.0, ["--map-origin", "57.70,11.97"])
    assert _lane_accuracy(m, d) >= 0.95


@pytest.mark.slow
def test_osm__helsinki_drive_corrects_to_the_lane(tmp_path):
    from mapmatch import load_map

    m = load_map(need(HELSINKI))
    d = _simulate(HELSINKI, tmp_path / "d", 40.0)
    truth = _csv(d / "truth.csv")
    assert max(int(r["lane_count"]) for r in truth) >= 2
    assert _lane_accuracy(m, d) >= 0.95


def test_interaction__vehicle_tracks_lane_membership_with_gnss_noise(tmp_path):
    """Drone-measured vehicles (cm level) on DR_USA_Intersection_EP0 with GNSS-like noise
    added (1 m per axis, white, seeded); truth = the lanelet whose polygon holds the true
    position. GNSS and map only (no frames): the lane model alone."""
    from mapmatch import load_map
    from service.batch.correct import DriveCorrector
    from service.batch.tracks import read_track
    from service.localize import Localizer

    m = load_map(need(EP0_MAP))
    rows = _csv(need(EP0_TRACKS))
    polys = {
        i: shapely.Polygon(np.vstack([g.left_m, g.right_m[::-1]]))
        for i in m.lane_ids
        for g in [m.lane_geometry(i)]
    }
    tree_ids = list(polys)
    rng = np.random.default_rng(7)
    hits = total = 0
    for vid in ("1", "5", "9", "14", "20", "27"):
        veh = [r for r in rows if r["track_id"] == vid and r["agent_type"] == "car"][::5]  # 2 Hz
        if len(veh) < 10:
            continue
        x = np.array([float(r["x"]) for r in veh])
        y = np.array([float(r["y"]) for r in veh])
        p = tmp_path / f"v{vid}.csv"
        lines = ["timestamp_ms,x,y,accuracy"] + [
            f"{r['timestamp_ms']},{xx + rng.normal(0, 1.0):.3f},{yy + rng.normal(0, 1.0):.3f},1.5"
            for r, xx, yy in zip(veh, x, y, strict=True)
        ]
        p.write_text("\n".join(lines) + "\n")
        track = read_track(p, frame="map", to_wgs84=m.to_wgs84)
        res = DriveCorrector(Localizer(TruthPredictor([], [], 0.0), m)).correct(
            track, _no_frames(track)
        )
        for r, xx, yy in zip(res.rows, x, y, strict=True):
            inside = {i for i in tree_ids if polys[i].contains(shapely.Point(xx, yy))}
            if not inside:
                continue  # off the mapped lanes: no truth
            total += 1
            hits += r.lane_id in inside
    assert total > 150
    print(f"lane membership {hits}/{total} = {hits / total:.3f}")
    assert hits / total >= 0.75, f"{hits}/{total}"


def _no_frames(track):
    from service.batch.frames import plan_frames

    return plan_frames(track.fixes, track_path=track.path, images_dir=None, video=None)
