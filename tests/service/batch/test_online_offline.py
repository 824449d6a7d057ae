"""The online path (``/localize``'s Localizer + signed track token) is exactly the forward
step of the offline filter (``lanenav correct``): same drive, same filtered posteriors."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from service.batch.correct import DriveCorrector
from service.batch.tracks import read_track
from tests.service.batch.conftest import OraclePredictor, make_drive, write_drive


def _localizer(hdmap, seed: int):
    from model.calibration import Calibration
    from service.localize import Localizer

    # a non-identity calibration: both paths must apply the same one
    return Localizer(OraclePredictor(seed=seed), hdmap, calibration=Calibration(0.6, 1.4))


def test_online_track_equals_offline_filter(hdmap, tmp_path: Path) -> None:
    from mapmatch import GnssFix
    from service.track_token import TrackCodec

    d = make_drive(hdmap, n=30, seed=4)
    track_path = write_drive(d, tmp_path / "drive")
    offline = DriveCorrector(_localizer(hdmap, seed=1), batch_size=5).correct_file(track_path)
    assert len(offline.filtered) == 30

    online = _localizer(hdmap, seed=1)  # the same oracle draws, frame by frame
    codec = TrackCodec(b"k" * 32, online.map_id, ttl_s=30.0)
    token = None
    direct = None
    track = read_track(track_path)
    for k, f in enumerate(track.fixes):
        img = cv2.imread(str(tmp_path / "drive" / f.image))
        pred = online.predictor.predict(img)
        fix = GnssFix(f.lat_deg, f.lon_deg, f.heading_deg, f.accuracy_m, t_s=f.t_s)
        prior = None
        if token is not None:
            prior, warning = codec.decode(token, now_s=f.t_s)
            assert warning is None
        loc = online.localize(pred, fix, prior=prior, t_s=f.t_s)
        token = codec.encode(loc.track)
        # the token carries the joint state as float32: its rounding is the only loss
        np.testing.assert_allclose(loc.lane.probs_from_left, offline.filtered[k], atol=1e-6)
        # handed over in memory (float64) the online step is the offline one exactly
        exact = online.localize(pred, fix, prior=direct, t_s=f.t_s)
        direct = exact.track
        np.testing.assert_allclose(
            exact.lane.probs_from_left, offline.filtered[k], rtol=1e-9, atol=1e-12
        )
    # and smoothing (forward-backward) uses the future: it differs somewhere
    diffs = [
        np.abs(np.subtract(offline.filtered[k], offline.smoothed[k])).max()
        for k in offline.filtered
    ]
    assert (
        max(diffs) > 1e-3
        and np.abs(np.subtract(offline.filtered[29], offline.smoothed[29])).max() < 1e-9
    )
