"""Track token (HMAC) and the one-step lane HMM, with closed-form values."""

from __future__ import annotations

import base64
import json
import math

import numpy as np
import pytest

from service.track import LaneTrack, TrackCodec, hmm_step, map_fingerprint, transition_matrix

SECRET = b"0123456789abcdef0123456789abcdef"


def test_transition_matrix__half_change_probability_closed_form():
    tau = 4.0
    dt = tau * math.log(2.0)  # p_change = 1 - exp(-ln 2) = 0.5
    t = transition_matrix(3, dt, tau)
    expected = np.array(
        [
            [0.75, 0.25, 0.0],  # edge: the missing left neighbour's share stays
            [0.25, 0.50, 0.25],
            [0.0, 0.25, 0.75],
        ]
    )
    np.testing.assert_allclose(t, expected, atol=1e-12)
    np.testing.assert_allclose(t.sum(axis=1), 1.0)


def test_transition_matrix__zero_dt_is_identity_and_one_lane_is_one():
    np.testing.assert_allclose(transition_matrix(4, 0.0, 8.0), np.eye(4))
    np.testing.assert_allclose(transition_matrix(4, -3.0, 8.0), np.eye(4))
    np.testing.assert_allclose(transition_matrix(1, 100.0, 8.0), [[1.0]])


def test_transition_matrix__long_gap_moves_at_most_one_lane():
    t = transition_matrix(5, 1e6, 1.0)  # p_change -> 1
    np.testing.assert_allclose(t[2], [0.0, 0.5, 0.0, 0.5, 0.0], atol=1e-9)
    assert t[0, 2] == 0.0


def test_hmm_step__closed_form_posterior():
    tau = 4.0
    dt = tau * math.log(2.0)
    prior = np.array([1.0, 0.0, 0.0])
    lik = np.array([0.2, 0.8, 0.0])
    # predicted = [0.75, 0.25, 0]; floored lik = f + (1-f) lik
    f = 1e-3
    fl = f + (1 - f) * lik
    unnorm = np.array([0.75, 0.25, 0.0]) * fl
    post = hmm_step(prior, lik, dt, tau, floor=f)
    np.testing.assert_allclose(post, unnorm / unnorm.sum(), rtol=1e-12)
    assert post[0] == pytest.approx(
        0.75 * (f + 0.999 * 0.2) / (0.75 * (f + 0.999 * 0.2) + 0.25 * (f + 0.999 * 0.8))
    )


def test_hmm_step__single_bad_frame_does_not_flip_the_lane():
    tau = 8.0
    prior = np.array([0.0, 0.98, 0.02])
    bad = np.array([0.0, 0.05, 0.95])  # one confident wrong frame, 0.1 s later
    post = hmm_step(prior, bad, 0.1, tau)
    assert int(np.argmax(post)) == 1
    # ... but after a long gap the frame decides
    post_late = hmm_step(prior, bad, 60.0, tau)
    assert int(np.argmax(post_late)) == 2


def test_hmm_step__no_prior_is_floored_likelihood():
    post = hmm_step(None, np.array([0.0, 1.0]), 1.0, 8.0, floor=0.01)
    np.testing.assert_allclose(post, [0.01, 1.0] / np.sum([0.01, 1.0]))


def test_hmm_step__rejects_mismatched_prior():
    with pytest.raises(ValueError):
        hmm_step(np.array([0.5, 0.5]), np.array([0.2, 0.3, 0.5]), 1.0, 8.0)


def _track(t_s: float = 100.0, map_id: str = "m1") -> LaneTrack:
    return LaneTrack("road-7", 3, (0.1, 0.7, 0.2), t_s, map_id)


def test_track_codec__round_trip():
    codec = TrackCodec(SECRET, "m1", ttl_s=30.0)
    token = codec.encode(_track())
    assert len(token) < 200 and token.startswith("t1.")
    got, warning = codec.decode(token, now_s=101.0)
    assert warning is None
    assert got is not None
    assert got.road_id == "road-7" and got.lane_count == 3 and got.t_s == 100.0
    np.testing.assert_allclose(got.probs_from_left, (0.1, 0.7, 0.2), atol=1e-4)


def _tamper(token: str, **changes: object) -> str:
    v, body, sig = token.split(".")
    payload = json.loads(base64.urlsafe_b64decode(body + "=" * (-len(body) % 4)))
    payload.update(changes)
    raw = json.dumps(payload, separators=(",", ":")).encode()
    return f"{v}.{base64.urlsafe_b64encode(raw).rstrip(b'=').decode()}.{sig}"


@pytest.mark.parametrize(
    ("make", "reason"),
    [
        (lambda c: _tamper(c.encode(_track()), p=[0, 0, 10000]), "bad signature"),
        (lambda c: TrackCodec(b"x" * 32, "m1", 30.0).encode(_track()), "bad signature"),
        (lambda c: c.encode(_track()) + "x", "bad signature"),
        (lambda c: "garbage", "malformed"),
        (lambda c: "t1..", "bad signature"),
        (lambda c: c.encode(_track(t_s=10.0)), "expired"),
        (lambda c: c.encode(_track(t_s=200.0)), "after the request"),
        (lambda c: c.encode(_track(map_id="other")), "another map"),
    ],
)
def test_track_codec__bad_tokens_are_ignored_with_a_reason(make, reason):
    codec = TrackCodec(SECRET, "m1", ttl_s=30.0)
    got, warning = codec.decode(make(codec), now_s=101.0)
    assert got is None
    assert warning is not None and reason in warning


def test_map_fingerprint__differs_between_maps():
    a = map_fingerprint("demo", (8.0, 49.0, 8.1, 49.1))
    assert a == map_fingerprint("demo", (8.0, 49.0, 8.1, 49.1))
    assert a != map_fingerprint("demo", (8.0, 49.0, 8.1, 49.2))
