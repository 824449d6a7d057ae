"""``POST /localize`` without an image, without a heading (issue 20)."""

from __future__ import annotations

from tests.service.http.test_app import _post


def test_localize__without_image_answers_from_the_fix_as_a_rejected_frame(client):
    r = _post(client, None, accuracy=3)
    assert r.status_code == 200, r.text
    body = r.json()
    lane = body["lane"]
    assert lane["accepted"] is False and lane["head"] is None and lane["index"] is None
    assert lane["probabilities"] is None and lane["uncertainty"] is None
    assert lane["in_domain"] is None and lane["lane_count"] == 3
    assert 0 < lane["confidence"] <= 1 and body["position"] is not None
    assert any(w.startswith("no image") for w in body["warnings"])


def test_localize__without_heading_warns_instead_of_inventing_one(client, jpeg_bytes):
    body = _post(client, jpeg_bytes, heading="<omit>").json()
    assert any(w.startswith("no heading") for w in body["warnings"])
    assert not any("heading" in w for w in _post(client, jpeg_bytes).json()["warnings"])
