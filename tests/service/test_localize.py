"""Localizer without HTTP: LanePrediction in, frozen Localization out, tracks chained."""

from __future__ import annotations

import dataclasses

import pytest

from tests.service.conftest import lane_center_east_m, offset_deg


def _prediction(head: str, index: int, u: float = 0.1):
    from model import LanePrediction

    sure = [0.0, 0.0, 0.0]
    sure[index] = 1.0
    flat = (1 / 3, 1 / 3, 1 / 3)
    probs = (
        {"left": tuple(sure), "right": flat}
        if head == "left"
        else {"left": flat, "right": tuple(sure)}
    )
    unc = {"left": u, "right": 0.99} if head == "left" else {"left": 0.99, "right": u}
    return LanePrediction(head, index, probs, unc, u <= 0.5, (0.0, 0.0), (0.0, 1.0, -100.0))


@pytest.fixture()
def localizer(predictor, hdmap):
    from service.localize import Localizer

    return Localizer(predictor, hdmap, tau_s=8.0)


def _fix(t_s: float):
    from mapmatch import GnssFix

    lat, lon = offset_deg(0.0, 200.0)  # on the middle lane's centerline
    return GnssFix(lat, lon, heading_deg=0.0, t_s=t_s)


def test_localizer__confident_right_head_picks_rightmost_lane(localizer):
    res = localizer.localize(_prediction("right", 0), _fix(0.0))
    assert dataclasses.is_dataclass(res)
    with pytest.raises(dataclasses.FrozenInstanceError):
        res.warnings = ()  # type: ignore[misc]
    assert res.lane.lane_count == 3 and res.lane.from_left == 2 and res.lane.from_right == 0
    # snapped one lane to the right of the raw fix: correction is negative (rightwards)
    expected = 0.0 - lane_center_east_m(2)
    assert res.position.lateral_correction_m == pytest.approx(expected, abs=0.3)
    assert res.track is not None and res.track.lane_count == 3
    assert res.timings.map_ms > 0 and res.timings.decode_ms == 0.0
    assert res.warnings == ()


def test_localizer__track_absorbs_one_bad_frame(localizer):
    res = localizer.localize(_prediction("left", 0), _fix(0.0))
    for i in range(1, 4):
        res = localizer.localize(_prediction("left", 0), _fix(0.1 * i), prior=res.track)
    assert res.lane.from_left == 0
    bad = localizer.localize(_prediction("right", 0), _fix(0.5), prior=res.track)
    assert bad.lane.from_left == 0  # one contradicting frame 0.1 s later does not flip it
    fresh = localizer.localize(_prediction("right", 0), _fix(0.5))
    assert fresh.lane.from_left == 2  # ... while without the track it would


def test_localizer__rejected_decision_is_a_warning(localizer):
    res = localizer.localize(_prediction("left", 1, u=0.9), _fix(0.0))
    assert not res.lane.accepted
    assert any("rejected" in w for w in res.warnings)


def test_localizer__both_target_and_maneuver_is_value_error(localizer):
    with pytest.raises(ValueError):
        localizer.localize(_prediction("left", 0), _fix(0.0), target_lane=1, maneuver="left")


def test_localizer__encoded_frame_times_decode(localizer, jpeg_bytes):
    res = localizer.localize_encoded(jpeg_bytes, _fix(0.0))
    assert res.timings.decode_ms > 0 and res.timings.model_ms > 0
    assert res.timings.total_ms >= res.timings.decode_ms + res.timings.model_ms
