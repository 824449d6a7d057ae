"""Score a corrected drive against its truth: lane accuracy and lateral RMSE.

Rows are joined on the timestamp (to the millisecond). Lateral errors are measured in an
exact local metric frame (:mod:`service.batch.geo`), across the *true* travel direction
(derived from the truth track), in metres. Three position estimates are compared: the
raw GNSS fix, the per-frame decision of the service composition (``frame_*`` columns)
and the offline-HMM correction. Where an estimate is missing for a fix (unmatched), the
raw fix stands in, so every method is scored on the same fixes; lane accuracy counts a
missing lane as wrong.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from service.batch.errors import BatchError
from service.batch.geo import enu_m, headings_deg, lateral_errors_m
from service.batch.tracks import parse_time_s
from service.drive_files import DriveFileError, read_rows


@dataclass(frozen=True, slots=True)
class ScoreReport:
    """Figures for one drive. Accuracies are shares in [0, 1]; RMSEs metres."""

    fixes: int
    joined: int
    matched_share: float
    lane_accuracy_hmm: float
    lane_accuracy_frame: float
    lateral_rmse_raw_m: float
    lateral_rmse_frame_m: float
    lateral_rmse_hmm_m: float
    lane_changes_true: int
    lane_changes_hmm: int
    lane_changes_frame: int

    def as_text(self) -> str:
        return "\n".join(
            [
                f"fixes scored          {self.joined} of {self.fixes} in truth "
                f"(matched {100 * self.matched_share:.1f} %)",
                "                      lane acc.   lateral RMSE   lane changes",
                f"raw GNSS              {'-':>9}   {self.lateral_rmse_raw_m:9.2f} m   "
                f"{self.lane_changes_true:>5} (truth)",
                f"per frame (no HMM)    {100 * self.lane_accuracy_frame:7.1f} %   "
                f"{self.lateral_rmse_frame_m:9.2f} m   {self.lane_changes_frame:>5}",
                f"offline HMM           {100 * self.lane_accuracy_hmm:7.1f} %   "
                f"{self.lateral_rmse_hmm_m:9.2f} m   {self.lane_changes_hmm:>5}",
            ]
        )


def _read(path: Path, needed: tuple[str, ...]) -> list[dict[str, str]]:
    try:
        return read_rows(path, needed)
    except DriveFileError as e:
        raise BatchError(str(e)) from e


def _num(s: str | None) -> float:
    try:
        return float(s) if s not in (None, "") else math.nan
    except ValueError:
        return math.nan


def _key(s: str) -> int | None:
    # seconds or ISO 8601, as the track wrote it (``lanenav correct`` keeps the format)
    try:
        return round(parse_time_s(s or "") * 1000)
    except ValueError:
        return None


def _changes(lanes: list[float]) -> int:
    vals = [v for v in lanes if not math.isnan(v)]
    return sum(1 for a, b in zip(vals, vals[1:], strict=False) if a != b)


def score(truth_csv: str | Path, corrected_csv: str | Path) -> ScoreReport:
    """Compare ``corrected_csv`` (``lanenav correct`` output) with ``truth_csv``
    (``lanenav simulate-drive``'s ``truth.csv``)."""
    truth = _read(Path(truth_csv), ("timestamp", "lat", "lon", "lane_from_left"))
    corr = _read(
        Path(corrected_csv),
        ("timestamp", "lat", "lon", "corrected_lat", "corrected_lon", "lane_from_left"),
    )
    by_t: dict[int, dict[str, str]] = {}
    for r in corr:
        k = _key(r["timestamp"])
        if k is not None:
            by_t.setdefault(k, r)
    pairs = [(t, by_t[k]) for t in truth if (k := _key(t["timestamp"])) is not None and k in by_t]
    if not pairs:
        raise BatchError(f"{corrected_csv}: no timestamp in common with {truth_csv}")
    tl = np.array([_num(t["lat"]) for t, _ in pairs])
    tn = np.array([_num(t["lon"]) for t, _ in pairs])
    lat0, lon0 = float(np.nanmean(tl)), float(np.nanmean(tn))
    te, tnn = enu_m(tl, tn, lat0, lon0)
    th = headings_deg(te, tnn)

    def col(name: str) -> np.ndarray:
        return np.array([_num(c.get(name)) for _, c in pairs])

    raw_lat, raw_lon = col("lat"), col("lon")

    def lateral_rmse(lat: np.ndarray, lon: np.ndarray) -> float:
        lat = np.where(np.isnan(lat), raw_lat, lat)
        lon = np.where(np.isnan(lon), raw_lon, lon)
        e, n = enu_m(lat, lon, lat0, lon0)
        err = lateral_errors_m(e, n, te, tnn, th)
        err = err[np.isfinite(err)]
        return float(np.sqrt(np.mean(err**2))) if err.size else math.nan

    true_lane = np.array([_num(t["lane_from_left"]) for t, _ in pairs])
    hmm_lane = col("lane_from_left")
    frame_lane = col("frame_lane_from_left")
    known = ~np.isnan(true_lane)

    def acc(lane: np.ndarray) -> float:
        return float(np.mean(lane[known] == true_lane[known])) if known.any() else math.nan

    matched = ~np.isnan(col("corrected_lat"))
    return ScoreReport(
        fixes=len(truth),
        joined=len(pairs),
        matched_share=float(matched.mean()),
        lane_accuracy_hmm=acc(hmm_lane),
        lane_accuracy_frame=acc(frame_lane),
        lateral_rmse_raw_m=lateral_rmse(raw_lat, raw_lon),
        lateral_rmse_frame_m=lateral_rmse(col("frame_lat"), col("frame_lon")),
        lateral_rmse_hmm_m=lateral_rmse(col("corrected_lat"), col("corrected_lon")),
        lane_changes_true=_changes(true_lane.tolist()),
        lane_changes_hmm=_changes(hmm_lane.tolist()),
        lane_changes_frame=_changes(frame_lane.tolist()),
    )
