"""POST /localize answers with numbers rounded to what they mean (``service.rounding``)."""

from __future__ import annotations

import math

from tests.service.conftest import offset_deg


def _decimals_at_most(x: float, n: int) -> bool:
    return math.isclose(x, round(x, n), rel_tol=0, abs_tol=1e-12)


def test_localize__answer_numbers_are_rounded(client, jpeg_bytes):
    lat, lon = offset_deg(0.4, 150.0)
    r = client.post(
        "/localize",
        data={"lat": str(lat), "lon": str(lon), "heading": "0", "maneuver": "straight"},
        files={"image": ("frame.jpg", jpeg_bytes, "image/jpeg")},
    )
    assert r.status_code == 200, r.text
    body = r.json()
    lane, pos, guidance = body["lane"], body["position"], body["guidance"]
    probs = [*lane["probabilities"]["left"], *lane["probabilities"]["right"]]
    probs += [*lane["uncertainty"].values(), *(lane["lane_probabilities"] or [])]
    if lane.get("confidence") is not None:
        probs.append(lane["confidence"])
    assert probs and all(_decimals_at_most(p, 4) for p in probs), probs
    assert sum(lane["lane_probabilities"]) == 1.0 or math.isclose(
        sum(lane["lane_probabilities"]), 1.0, abs_tol=1e-12
    )
    assert _decimals_at_most(pos["lat"], 7) and _decimals_at_most(pos["lon"], 7)
    assert _decimals_at_most(pos["lateral_correction_m"], 3)
    assert _decimals_at_most(pos["heading"], 2)
    if guidance and guidance["distance_m"] is not None:
        assert _decimals_at_most(guidance["distance_m"], 3)
    # the short form is what a client sees on the wire
    assert max(len(repr(p)) for p in probs) <= len("0.1234")
