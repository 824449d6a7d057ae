"""Track token (HMAC): exact round trip, every bad token ignored with a reason."""

from __future__ import annotations

import base64
import json

import pytest

from service.track import LaneTrack, TrackCodec, map_fingerprint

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
    return f"t2.{body}.{codec._sign(body)}"


def test_track_codec__round_trip_is_exact():
    codec = TrackCodec(SECRET, "m1", ttl_s=30.0)
    probs = (0.1234567890123456, 0.6543210987654321, 1 - 0.1234567890123456 - 0.6543210987654321)
    token = codec.encode(LaneTrack("road-7", ("11", "12", "13:inv"), probs, 100.25, "m1"))
    assert len(token) < 300 and token.startswith("t2.")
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
        (lambda c: "t2..", "bad signature"),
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


def test_track_codec__encode_refuses_what_decode_would():
    codec = TrackCodec(SECRET, "m1", ttl_s=30.0)
    with pytest.raises(ValueError):
        codec.encode(LaneTrack("r", ("a", "b"), (float("nan"), 0.5), 1.0, "m1"))


def test_map_fingerprint__differs_between_maps():
    a = map_fingerprint("demo", (8.0, 49.0, 8.1, 49.1))
    assert a == map_fingerprint("demo", (8.0, 49.0, 8.1, 49.1))
    assert a != map_fingerprint("demo", (8.0, 49.0, 8.1, 49.2))
