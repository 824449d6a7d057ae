"""Fixtures for the batch tests. The checkpoint, the 3-lane test road (``map_path``,
``hdmap``: one-way, due north from 49.0 N 8.4 E, lanes 3.5 m, 400 m) and ``predictor``
come from ``tests/service/conftest.py``; here: drives on that road, written as files."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import pytest

from model.predictor import LanePrediction

LANE_W_M = 3.5


def lane_east_m(lane: int) -> float:
    """East offset of a lane's centre from the road's axis (lane 0 is the westmost)."""
    return (lane - 1) * LANE_W_M


@dataclass
class Drive:
    t_s: np.ndarray
    lat: np.ndarray
    lon: np.ndarray
    true_lat: np.ndarray
    true_lon: np.ndarray
    lanes: np.ndarray


def make_drive(
    hdmap, n: int = 30, hz: float = 2.0, seed: int = 0, speed_mps: float = 10.0
) -> Drive:
    """Lane 1, then a change to lane 2 at the middle; GNSS with a 1.5 m bias east + noise."""
    rng = np.random.default_rng(seed)
    x0, y0 = hdmap.to_local(49.0, 8.4)
    t = np.arange(n) / hz
    lanes = np.where(np.arange(n) < n // 2, 1, 2)
    east = np.array([lane_east_m(k) for k in lanes])
    north = 20.0 + speed_mps * t
    ll = [hdmap.to_wgs84(x0 + e, y0 + nn) for e, nn in zip(east, north, strict=True)]
    noisy = [
        hdmap.to_wgs84(x0 + e + 1.5 + rng.normal(0, 0.7), y0 + nn + rng.normal(0, 0.7))
        for e, nn in zip(east, north, strict=True)
    ]
    return Drive(
        t_s=t,
        lat=np.array([p[0] for p in noisy]),
        lon=np.array([p[1] for p in noisy]),
        true_lat=np.array([p[0] for p in ll]),
        true_lon=np.array([p[1] for p in ll]),
        lanes=lanes,
    )


def write_drive(d: Drive, out: Path, with_frames: bool = True) -> Path:
    """``track.csv`` (+ ``frames/NNN.png`` whose grey level encodes the true lane) and
    ``truth.csv``."""
    out.mkdir(parents=True, exist_ok=True)
    (out / "frames").mkdir(exist_ok=True)
    rows = ["timestamp,lat,lon,accuracy,image"]
    truth = ["timestamp,lat,lon,lane_id,lane_from_left,lane_count"]
    for i in range(len(d.t_s)):
        name = f"frames/{i:03d}.png"
        if with_frames:
            img = np.full((64, 96, 3), 40 * (int(d.lanes[i]) + 1), np.uint8)
            cv2.imwrite(str(out / name), img)
        rows.append(f"{d.t_s[i]:.3f},{d.lat[i]:.9f},{d.lon[i]:.9f},3.0,{name}")
        truth.append(
            f"{d.t_s[i]:.3f},{d.true_lat[i]:.9f},{d.true_lon[i]:.9f},{2000 + d.lanes[i]},{d.lanes[i]},3"
        )
    (out / "track.csv").write_text("\n".join(rows) + "\n")
    (out / "truth.csv").write_text("\n".join(truth) + "\n")
    return out / "track.csv"


class OraclePredictor:
    """A stand-in for the network that reads the lane the frame encodes (grey level) and
    is confidently wrong on a given share of frames (drawn from ``seed``): what a model
    with independent per-frame errors looks like to the HMM."""

    threshold = 0.5
    name, version = "oracle", "test"

    def __init__(self, wrong_share: float = 0.3, seed: int = 0) -> None:
        self.wrong_share = wrong_share
        self.rng = np.random.default_rng(seed)
        self.calls = 0

    def _one(self, img: np.ndarray) -> LanePrediction:
        lane = int(round(float(img.mean()) / 40.0)) - 1
        if self.rng.random() < self.wrong_share:
            lane = (lane + int(self.rng.integers(1, 3))) % 3
        probs = [0.1, 0.1, 0.1]
        probs[lane] = 0.8
        right = list(reversed(probs))
        return LanePrediction(
            head="left",
            index=lane,
            probs={"left": tuple(probs), "right": tuple(right)},
            uncertainty={"left": 0.2, "right": 0.3},
            accepted=True,
            vanishing_point_px=(0.0, 0.0),
            horizon=(0.0, 1.0, 0.0),
        )

    def predict(self, img: np.ndarray) -> LanePrediction:
        return self.predict_batch([img])[0]

    def predict_batch(self, images: list[np.ndarray]) -> list[LanePrediction]:
        self.calls += 1
        return [self._one(im) for im in images]


@pytest.fixture()
def oracle_localizer(hdmap):
    from service.localize import Localizer

    return Localizer(OraclePredictor(), hdmap)
