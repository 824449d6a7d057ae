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


def test_localizer__uninformative_frame_falls_back_to_the_lane_of_the_fix(localizer):
    # Both heads fully uncertain: the weak GNSS term decides, the fix lies in lane 1
    # (the middle lane), so the snap barely moves it.
    from model import LanePrediction

    flat = (1 / 3, 1 / 3, 1 / 3)
    pred = LanePrediction(
        "left",
        0,
        {"left": flat, "right": flat},
        {"left": 1.0, "right": 1.0},
        False,
        (0.0, 0.0),
        (0.0, 1.0, -100.0),
    )
    res = localizer.localize(pred, _fix(0.0))
    assert res.lane.from_left == 1
    assert abs(res.position.lateral_correction_m) < 0.3
    assert res.lane.image_probs_from_left == pytest.approx((1 / 3, 1 / 3, 1 / 3))


def test_gnss_lane_likelihood__gaussian_in_lateral_distance_with_uniform_share():
    import numpy as np

    from service.localize import GNSS_SIGMA_FLOOR_M, GNSS_UNIFORM_SHARE, gnss_lane_likelihood

    # three 3.5 m lanes; the fix 1.75 m right of lane 0's centre = on the 0|1 line.
    lik = gnss_lane_likelihood(np.array([3.5, 3.5, 3.5]), 0, -1.75, accuracy_m=1.0)
    assert lik[0] == pytest.approx(lik[1]) and lik[2] < lik[0]
    g = np.exp(-0.5 * (np.array([1.75, 1.75, 5.25]) / GNSS_SIGMA_FLOOR_M) ** 2)
    expected = (1 - GNSS_UNIFORM_SHARE) * g / g.sum() + GNSS_UNIFORM_SHARE / 3
    np.testing.assert_allclose(lik, expected / expected.sum())


def test_localizer__accepted_image_decision_is_not_overruled_by_the_fix(localizer):
    # The fix lies on the middle lane, the network is sure of the rightmost lane (u 0.3,
    # accepted): the answer follows the image, the GNSS term only helps rejected frames.
    res = localizer.localize(_prediction("right", 0, u=0.3), _fix(0.0))
    assert res.lane.accepted and res.lane.from_left == 2
