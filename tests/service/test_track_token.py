"""Track token (HMAC): exact round trip, every bad token ignored with a reason."""

from __future__ import annotations

import base64
import json

import numpy as np
import pytest

from service.track_token import (
    MAX_STATE_CELLS,
    MAX_TOKEN_CHARS,
    TOKEN_VERSION,
    LaneTrack,
    TrackCodec,
    map_fingerprint,
)

SECRET = b"0123456789abcdef0123456789abcdef"


def _track(t_s: float = 100.0, map_id: str = "m1") -> LaneTrack:
    return LaneTrack("road-7", ("11", "12", "13:inv"), (0.1, 0.7, 0.2), t_s, map_id)


def _payload(token: str) -> dict:
    body = token.split(".")[1]
    return json.loads(base64.urlsafe_b64decode(body + "=" * (-len(body) % 4)))


def _signed(codec: TrackCodec, payload: dict) -> str:
    """A correctly signed token of any payload (what only the server's key can mint)."""
    return _seal_raw(codec, json.dumps(payload, separators=(",", ":")).encode())


def _seal_raw(codec: TrackCodec, raw: bytes) -> str:
    body = base64.urlsafe_b64encode(raw).rstrip(b"=").decode()
    return f"{TOKEN_VERSION}.{body}.{codec._sign(body)}"


def test_track_codec__round_trip_is_exact():
    codec = TrackCodec(SECRET, "m1", ttl_s=30.0)
    probs = (0.1234567890123456, 0.6543210987654321, 1 - 0.1234567890123456 - 0.6543210987654321)
    token = codec.encode(LaneTrack("road-7", ("11", "12", "13:inv"), probs, 100.25, "m1"))
    assert len(token) < 300 and token.startswith(f"{TOKEN_VERSION}.")
    got, warning = codec.decode(token, now_s=101.0)
    assert warning is None and got is not None
    assert got.road_id == "road-7" and got.lane_ids == ("11", "12", "13:inv")
    assert got.lane_count == 3 and got.t_s == 100.25
    # floats travel as JSON repr: bit-exact after renormalising a sum that is already 1
    assert got.probs_from_left == pytest.approx(probs, rel=1e-15, abs=0)


def _tamper(token: str, **changes: object) -> str:
    v, body, sig = token.split(".")
    payload = json.loads(base64.urlsafe_b64decode(body + "=" * (-len(body) % 4)))
    payload.update(changes)
    raw = json.dumps(payload, separators=(",", ":")).encode()
    return f"{v}.{base64.urlsafe_b64encode(raw).rstrip(b'=').decode()}.{sig}"


@pytest.mark.parametrize(
    ("make", "reason"),
    [
        (lambda c: _tamper(c.encode(_track()), p=[0, 0, 1]), "bad signature"),
        (lambda c: TrackCodec(b"x" * 32, "m1", 30.0).encode(_track()), "bad signature"),
        (lambda c: c.encode(_track()) + "x", "bad signature"),
        (lambda c: "garbage", "malformed"),
        (lambda c: f"{TOKEN_VERSION}..", "bad signature"),
        (lambda c: "t2.e30.abc", "version"),  # a token of the lane-only model
        (lambda c: "t1.e30.abc", "version"),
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


GOOD = {"m": "m1", "r": "road-7", "l": ["11", "12", "13", "14"], "p": [0.25] * 4, "t": 100.0}


@pytest.mark.parametrize(
    "changes",
    [
        {"p": [1e308] * 4},  # huge: used to reach int(NaN) in encode -> 500
        {"p": [0.0] * 4},
        {"p": [0.5, 0.5, 0.5, -0.5]},
        {"p": [0.25, 0.25, 0.25]},  # count differs from the lanes
        {"p": ["0.25"] * 4},
        {"p": [True, False, False, False]},
        {"p": 0.25},
        {"l": []},
        {"l": [1, 2, 3, 4]},
        {"l": ["x" * 500] * 4},
        {"l": [str(i) for i in range(100)], "p": [0.01] * 100},
        {"m": 5},
        {"r": None},
        {"r": ""},
        {"t": "100"},
        {"t": 1e300},
        {"t": 10**400},
        {"t": True},
    ],
)
def test_track_codec__signed_token_with_a_field_out_of_range_is_ignored(changes):
    codec = TrackCodec(SECRET, "m1", ttl_s=30.0)
    good, warning = codec.decode(_signed(codec, GOOD), now_s=101.0)
    assert good is not None and warning is None  # the reference payload is accepted
    got, warning = codec.decode(_signed(codec, {**GOOD, **changes}), now_s=101.0)
    assert got is None and warning == "track token ignored: malformed"


@pytest.mark.parametrize(
    "raw",
    [b"[]", b"null", b'{"p": NaN}', b'{"p": [Infinity]}', b"\xff\xfe", b"[" * 5000 + b"]" * 5000],
)
def test_track_codec__signed_odd_json_is_ignored(raw):
    codec = TrackCodec(SECRET, "m1", ttl_s=30.0)
    got, warning = codec.decode(_seal_raw(codec, raw), now_s=101.0)
    assert got is None and warning == "track token ignored: malformed"


def _joint(n_lanes: int, cells=(3, 15), seed: int = 0) -> np.ndarray:
    j = np.random.default_rng(seed).uniform(0.0, 1.0, (*cells, n_lanes))
    j[0, 0, 0] = 1e-30  # tiny cells survive as float32 (or as 0)
    return j / j.sum()


def test_track_codec__joint_state_round_trips_to_float32():
    codec = TrackCodec(SECRET, "m1", ttl_s=30.0)
    joint = _joint(3)
    marg = tuple(float(x) for x in joint.sum(axis=(0, 1)))
    track = LaneTrack("road-7", ("11", "12", "13:inv"), marg, 100.0, "m1", joint, 271.5)
    token = codec.encode(track)
    got, warning = codec.decode(token, now_s=101.0)
    assert warning is None and got is not None
    assert got.state.shape == (3, 15, 3) and got.heading_deg == 271.5
    np.testing.assert_allclose(got.state, joint, rtol=2e-7, atol=1e-37)
    assert got.state.sum() == pytest.approx(1.0, abs=1e-12)
    # the stated size: about 7.1 bytes a cell (float32, base64 twice), plus the lane part
    assert len(token) < 300 + 7.2 * joint.size
    # the largest state a token may carry stays under 24 KB
    big = _joint(32, (6, 16))
    assert big.size == MAX_STATE_CELLS
    ids = tuple(f"lane-{i}" for i in range(32))
    m = tuple(float(x) for x in big.sum(axis=(0, 1)))
    assert len(codec.encode(LaneTrack("r", ids, m, 100.0, "m1", big))) < 24_000


@pytest.mark.parametrize(
    "changes",
    [
        {"c": [3, 15]},  # cells without data
        {"c": [3, 15], "s": "AAAA"},  # too short
        {"c": [3, 15, 1], "s": "AAAA"},
        {"c": [3.0, 15], "s": "AAAA"},
        {"c": [True, 15], "s": "AAAA"},
        {"c": [0, 15], "s": ""},
        {"c": [1000, 1000], "s": "AAAA"},  # more cells than a token may hold
        {"h": 400.0},
        {"h": "north"},
    ],
)
def test_track_codec__signed_token_with_a_bad_state_is_ignored(changes):
    codec = TrackCodec(SECRET, "m1", ttl_s=30.0)
    got, warning = codec.decode(_signed(codec, {**GOOD, **changes}), now_s=101.0)
    assert got is None and warning == "track token ignored: malformed"


def test_track_codec__signed_state_that_is_not_a_distribution_is_ignored():
    codec = TrackCodec(SECRET, "m1", ttl_s=30.0)
    for bad in (np.full(4, 0.5), np.array([1.0, 1.0, -1.0, 0.0]), np.array([np.nan, 1, 0, 0])):
        data = base64.urlsafe_b64encode(bad.astype("<f4").tobytes()).rstrip(b"=").decode()
        payload = {**GOOD, "c": [1, 1], "s": data}
        got, warning = codec.decode(_signed(codec, payload), now_s=101.0)
        assert got is None and warning == "track token ignored: malformed"


def test_track_codec__encode_refuses_what_decode_would():
    codec = TrackCodec(SECRET, "m1", ttl_s=30.0)
    with pytest.raises(ValueError):
        codec.encode(LaneTrack("r", ("a", "b"), (float("nan"), 0.5), 1.0, "m1"))
    with pytest.raises(ValueError):  # a state of other lanes
        codec.encode(LaneTrack("r", ("a", "b"), (0.5, 0.5), 1.0, "m1", _joint(3)))


def test_track_codec__encode_refuses_a_state_decode_would_refuse():
    # encode checks the state on its float32 cells, not through a decode of its token
    codec = TrackCodec(SECRET, "m1", ttl_s=30.0)
    for bad in (np.full(4, 0.5), np.array([1.0, 1.0, -1.0, 0.0]), np.array([np.nan, 1, 0, 0])):
        with pytest.raises(ValueError, match="out of range"):
            codec.encode(LaneTrack("r", ("a", "b"), (0.5, 0.5), 1.0, "m1", bad.reshape(1, 2, 2)))
    big = _joint(2, (40, 40))  # 3200 cells: more than a token may hold
    with pytest.raises(ValueError, match="out of range"):
        codec.encode(LaneTrack("r", ("a", "b"), (0.5, 0.5), 1.0, "m1", big))
    ok = _joint(2, (1, 3))
    got, warning = codec.decode(
        codec.encode(LaneTrack("r", ("a", "b"), (0.5, 0.5), 1.0, "m1", ok)), 1.0
    )
    assert warning is None and got is not None and got.state.shape == (1, 3, 2)


def test_map_fingerprint__differs_between_maps():
    a = map_fingerprint("demo", (8.0, 49.0, 8.1, 49.1))
    assert a == map_fingerprint("demo", (8.0, 49.0, 8.1, 49.1))
    assert a != map_fingerprint("demo", (8.0, 49.0, 8.1, 49.2))


def test_track_codec__token_size_of_the_camera_lane_model_state():
    """The sizes ``service/track_token.py`` and docs/SERVICE.md state: the joint of lane
    model v2 with the camera modes (camera modes x receiver hypotheses x offset cells a
    lane) travels for up to 13 lanes, about 3.4 KB of token for two lanes and 10 KB for
    six."""
    from mapmatch.lanemodel import initial_log_state
    from service.batch.autolabel import LANE_MODELS
    from service.settings import Settings

    params = LANE_MODELS["camera"](Settings().lane_model_params())
    codec = TrackCodec(b"k" * 32, "abcdef0123", 30.0)
    sizes = {}
    for n in (2, 3, 6, 13):
        state = np.exp(initial_log_state(params, n))
        assert state.size <= MAX_STATE_CELLS
        ids = tuple(f"lane-{100000 + i}" for i in range(n))
        track = LaneTrack("road-1234", ids, (1.0 / n,) * n, 1.7e9, "abcdef0123", state=state)
        sizes[n] = len(codec.encode(track))
    assert state.shape[:2] == (15, 15)  # 3 camera modes x 5 receiver hypotheses, 15 cells
    assert np.exp(initial_log_state(params, 14)).size > MAX_STATE_CELLS
    assert 3000 < sizes[2] < 3600 and 4700 < sizes[3] < 5300 and 9500 < sizes[6] < 10500
    assert sizes[13] < MAX_TOKEN_CHARS
