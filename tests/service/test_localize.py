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

    return Localizer(predictor, hdmap)


def _fix(t_s: float, accuracy_m: float = 5.0, east_m: float = 0.0):
    from mapmatch import GnssFix

    lat, lon = offset_deg(east_m, 200.0)  # default: on the middle lane's centerline
    return GnssFix(lat, lon, heading_deg=0.0, accuracy_m=accuracy_m, t_s=t_s)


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


def test_localizer__good_fix_corrects_a_confidently_wrong_camera(localizer):
    # The network is sure of the rightmost lane (u 0.3, accepted) while a 1 m fix lies on
    # the middle lane's centreline: the posterior follows the better source, the fix.
    res = localizer.localize(_prediction("right", 0, u=0.3), _fix(0.0, accuracy_m=1.0))
    assert res.lane.accepted and res.lane.from_left == 1
    assert res.lane.image_probs_from_left[2] > 0.65  # the camera alone said lane 2
    # a 20 m fix says little: the camera decides
    res = localizer.localize(_prediction("right", 0, u=0.3), _fix(0.0, accuracy_m=20.0))
    assert res.lane.from_left == 2


def test_localizer__confidence_is_the_posterior_of_the_answer(localizer):
    res = localizer.localize(_prediction("left", 0), _fix(0.0))
    assert res.lane.confidence == pytest.approx(max(res.lane.probs_from_left))
    assert res.lane.confidence == res.lane.probs_from_left[res.lane.from_left]
    assert res.observation is not None and res.observation.lane_ids == res.track.lane_ids


def test_localizer__correction_beyond_twice_the_accuracy_is_a_warning(localizer):
    # the camera agrees with the fix's lane: no warning
    calm = localizer.localize(_prediction("left", 1), _fix(0.0, accuracy_m=1.7))
    assert calm.lane.from_left == 1 and not any("twice" in w for w in calm.warnings)
    # a camera all but certain of lane 0 outweighs a 1.7 m fix on lane 1 (sigma 1.13 m,
    # 3.1 sigma away): the snap moves 3.5 m > 2 x 1.7 m, which the answer points out
    from model import LanePrediction

    both = LanePrediction(
        "left",
        0,
        {"left": (1.0, 0.0, 0.0), "right": (0.0, 0.0, 1.0)},  # both heads: lane 0 of 3
        {"left": 0.01, "right": 0.01},
        True,
        (0.0, 0.0),
        (0.0, 1.0, -100.0),
    )
    res = localizer.localize(both, _fix(0.0, accuracy_m=1.7))
    assert res.lane.from_left == 0
    assert res.position.lateral_correction_m == pytest.approx(3.5, abs=0.3)
    assert any("twice the fix's stated accuracy (1.7 m)" in w for w in res.warnings)


def test_localizer__fix_outside_the_map_bounds_says_so(localizer):
    from mapmatch import GnssFix

    res = localizer.localize(_prediction("left", 0), GnssFix(10.0, 10.0, accuracy_m=5.0, t_s=0.0))
    assert res.position is None and res.lane.confidence is None
    assert any("outside the map's bounds" in w for w in res.warnings)
    # inside the bounds but off the road: the matcher's own reason
    near = offset_deg(0.0, -60.0)
    res = localizer.localize(_prediction("left", 0), GnssFix(*near, accuracy_m=1.0, t_s=0.0))
    assert res.position is None
    assert any("no road matched" in w for w in res.warnings)


def test_localizer__track_on_unlinked_lanes_restarts_its_lane_with_a_warning(localizer):
    from service.track_token import LaneTrack

    res = localizer.localize(_prediction("left", 0), _fix(0.0))
    stale = LaneTrack("gone", ("no-such-lane",), (1.0,), 0.0, localizer.map_id)
    again = localizer.localize(_prediction("left", 0), _fix(0.1), prior=stale)
    assert any("track's lane restarted" in w for w in again.warnings)
    assert again.lane.probs_from_left == pytest.approx(res.lane.probs_from_left)
    other = LaneTrack("r", res.track.lane_ids, res.track.probs_from_left, 0.0, "other-map")
    assert any(
        "another map" in w
        for w in localizer.localize(_prediction("left", 0), _fix(0.1), prior=other).warnings
    )


def test_localizer__track_on_unlinked_lanes_carries_its_gnss_offset(predictor, hdmap):
    """Online, a track whose lanes the graph does not link to the matched road steps
    through the uniform lane transition, its GNSS offset and receiver hypothesis carried
    over: exactly the lane model's forward step, as the offline decode takes it."""
    import numpy as np

    from service.batch.autolabel import LANE_MODELS
    from service.localize import Localizer
    from service.settings import default_lane_model_params
    from service.track_token import LaneTrack

    loc = Localizer(predictor, hdmap, params=LANE_MODELS["offset"](default_lane_model_params()))
    s, b = loc.lane_model.cells
    state = np.zeros((s, b, 1))
    state[:, 0, 0] = 1.0 / s  # sure the fixes lie far right of the vehicle (lowest cell)
    stale = LaneTrack("gone", ("no-such-lane",), (1.0,), 0.0, loc.map_id, state=state)
    fresh = loc.localize(_prediction("left", 0), _fix(1.0))
    again = loc.localize(_prediction("left", 0), _fix(1.0), prior=stale)
    assert any("track's lane restarted" in w for w in again.warnings)
    want = loc.lane_model.step(state, stale.lane_ids, 0.0, again.observation)
    np.testing.assert_allclose(again.track.state, want, rtol=1e-6, atol=1e-9)
    # the carried offset moves the lane posterior (a fresh track knows no offset)
    assert again.lane.probs_from_left != pytest.approx(fresh.lane.probs_from_left, abs=1e-3)


def test_localizer__rejected_frame_counts_by_its_likelihood_out_of_domain_not_at_all(localizer):
    """A rejected frame in domain still counts, by its calibrated likelihood (nearly flat
    for an uncertain frame, so less than an accepted one); an out-of-domain frame gives
    the answer of no frame at all, whatever it says."""
    fix = _fix(0.0, accuracy_m=8.0, east_m=lane_center_east_m(1))
    none = localizer.localize(None, fix)
    a = localizer.localize(_prediction("left", 0, u=0.9), fix)
    b = localizer.localize(_prediction("right", 0, u=0.9), fix)
    sure = localizer.localize(_prediction("left", 0, u=0.1), fix)
    assert not a.lane.accepted and not b.lane.accepted and sure.lane.accepted
    assert a.lane.probs_from_left != pytest.approx(b.lane.probs_from_left)
    assert any("calibrated likelihood" in w for w in a.warnings)
    # the uncertain frame moves the posterior towards its lane, less than the sure one
    p_none, p_a, p_sure = (r.lane.probs_from_left[0] for r in (none, a, sure))
    assert p_none < p_a < p_sure
    ood = [
        dataclasses.replace(
            _prediction(head, 0, u=0.1), accepted=False, domain_score=3.0, in_domain=False
        )
        for head in ("left", "right")
    ]
    x, y = (localizer.localize(p, fix) for p in ood)
    assert x.lane.probs_from_left == pytest.approx(none.lane.probs_from_left)
    assert y.lane.probs_from_left == pytest.approx(none.lane.probs_from_left)
    assert x.lane.confidence == pytest.approx(none.lane.confidence)
    # the camera's own view is still reported, and differs
    assert x.lane.image_probs_from_left != pytest.approx(y.lane.image_probs_from_left)
    assert any("camera is ignored" in w for w in x.warnings)


def test_localizer__no_image_is_answered_from_gnss_map_and_track(localizer):
    res = localizer.localize(None, _fix(0.0))
    lane = res.lane
    assert lane.head is None and lane.index is None and lane.probs is None
    assert not lane.accepted and lane.image_probs_from_left is None and lane.in_domain is None
    assert lane.lane_count == 3 and lane.confidence is not None and res.position is not None
    assert any(w.startswith("no image") for w in res.warnings)
    assert localizer.localize_encoded(None, _fix(0.0)).lane.from_left == lane.from_left


def test_localizer__out_of_domain_frame_says_so(localizer):
    pred = dataclasses.replace(
        _prediction("left", 0, u=0.1), accepted=False, domain_score=3.5, in_domain=False
    )
    res = localizer.localize(pred, _fix(0.0))
    assert res.lane.in_domain is False and not res.lane.accepted
    assert any(w.startswith("frame out of domain: score 3.50") for w in res.warnings)
    assert not any("uncertainty" in w for w in res.warnings)


def test_localizer__missing_heading_is_a_warning(localizer):
    fix = dataclasses.replace(_fix(0.0), heading_deg=None)
    res = localizer.localize(_prediction("left", 0), fix)
    assert any(w.startswith("no heading") for w in res.warnings)
    assert not any(
        "heading" in w for w in localizer.localize(_prediction("left", 0), _fix(0)).warnings
    )


def test_localizer__missing_heading_takes_the_tracks_direction(localizer):
    first = localizer.localize(_prediction("left", 0), _fix(0.0))
    fix = dataclasses.replace(_fix(0.5), heading_deg=None)
    res = localizer.localize(_prediction("left", 0), fix, prior=first.track)
    took = [w for w in res.warnings if w.startswith("no heading")]
    assert took and "took 0 deg" in took[0] and "previous answer's lane" in took[0]
    assert res.position is not None and abs(res.position.heading_deg) < 1.0
    # far from the track's lane (another street): no heading is taken from it
    far = dataclasses.replace(_fix(0.5, east_m=400.0), heading_deg=None)
    res2 = localizer.localize(_prediction("left", 0), far, prior=first.track)
    assert any("without a heading term" in w for w in res2.warnings)


def test_localizer__speed_derived_from_the_previous_fix_of_the_track(localizer):
    """Without a speed, the step's speed is the distance from the previous fix (kept in
    the track) over the time; a given speed wins."""
    import dataclasses as dc

    first = localizer.localize(_prediction("left", 1), _fix(0.0, east_m=0.0))
    assert first.track.fix_xy_m is not None
    moved = dc.replace(_fix(2.0), lat_deg=_fix(2.0).lat_deg + 20.0 / 111_200.0)  # 20 m north
    second = localizer.localize(_prediction("left", 1), moved, prior=first.track)
    assert second.observation.speed_mps == pytest.approx(10.0, rel=0.02)
    given = dc.replace(moved, speed_mps=3.0)
    third = localizer.localize(_prediction("left", 1), given, prior=first.track)
    assert third.observation.speed_mps == 3.0
