"""The multipart-free ``POST /localize`` (the frame as the body, the fields as query
parameters) against the multipart form, through the TestClient: the same answers and the
same errors. Through a real server: ``tests/service/http/test_server.py``."""

from __future__ import annotations

import numpy as np
import pytest

from service.http.middleware import redact_query
from tests.service.conftest import encode, make_client, offset_deg

ON_ROAD = offset_deg(0.4, 150.0)
FIX = {"lat": str(ON_ROAD[0]), "lon": str(ON_ROAD[1]), "heading": "0", "timestamp": "1000"}


def _fields(**changes: str | None) -> dict[str, str]:
    fields = {**FIX, **changes}
    return {k: v for k, v in fields.items() if v is not None}


def _multipart(client, image: bytes | None, fields: dict[str, str]):
    files = {"image": ("frame.jpg", image, "image/jpeg")} if image is not None else None
    return client.post("/localize", data=fields, files=files)


def _raw(client, image: bytes, fields, ctype: str = "image/jpeg", **kw):
    return client.post(
        "/localize", params=fields, content=image, headers={"content-type": ctype}, **kw
    )


def _without_timing(body: dict) -> dict:
    return {k: v for k, v in body.items() if k != "timing_ms"}


@pytest.mark.parametrize("kind", ["jpeg", "png"])
def test_image_body__same_answer_as_multipart(client, jpeg_bytes, png_bytes, kind):
    image, ctype = (jpeg_bytes, "image/jpeg") if kind == "jpeg" else (png_bytes, "image/png")
    form = _multipart(client, image, _fields(maneuver="left"))
    raw = _raw(client, image, _fields(maneuver="left"), ctype)
    assert form.status_code == raw.status_code == 200, raw.text
    assert _without_timing(raw.json()) == _without_timing(form.json())
    assert raw.json()["position"] is not None and raw.json()["guidance"] is not None


def test_image_body__the_track_token_carries_over_in_the_query(client, jpeg_bytes):
    """A token from a multipart answer smooths a multipart-free request exactly as it
    smooths the next multipart one."""
    first = _multipart(client, jpeg_bytes, _fields()).json()
    later = _fields(timestamp="1000.5", track=first["track"])
    form = _multipart(client, jpeg_bytes, later)
    raw = _raw(client, jpeg_bytes, later)
    assert form.status_code == raw.status_code == 200
    assert not any("track" in w for w in raw.json()["warnings"])
    assert _without_timing(raw.json()) == _without_timing(form.json())


_TEXT = b"hello, this is not an image"


@pytest.mark.parametrize(
    ("case", "image", "changes", "status"),
    [
        ("missing lat", "jpeg", {"lat": None}, 422),
        ("missing lon", "jpeg", {"lon": None}, 422),
        ("lat not a number", "jpeg", {"lat": "north"}, 422),
        ("lat NaN", "jpeg", {"lat": "nan"}, 422),
        ("lat inf", "jpeg", {"lat": "inf"}, 422),
        ("lat over 90", "jpeg", {"lat": "90.5"}, 422),
        ("lon under -180", "jpeg", {"lon": "-180.01"}, 422),
        ("heading over 360", "jpeg", {"heading": "361"}, 422),
        ("accuracy zero", "jpeg", {"accuracy": "0"}, 422),
        ("timestamp negative", "jpeg", {"timestamp": "-1"}, 422),
        ("speed NaN", "jpeg", {"speed": "nan"}, 422),
        ("target_lane not int", "jpeg", {"target_lane": "1.5"}, 422),
        ("unknown maneuver", "jpeg", {"maneuver": "u-turn"}, 422),
        ("target and maneuver", "jpeg", {"target_lane": "1", "maneuver": "left"}, 422),
        ("text, not an image", _TEXT, {}, 415),
        ("empty image", b"", {}, 415),
        ("gif bytes", b"GIF89a" + b"\0" * 100, {}, 415),
        ("truncated jpeg", "truncated", {}, 422),
        ("jpeg magic, garbage", b"\xff\xd8\xff" + b"\0" * 5000, {}, 422),
        ("1x1 png", "tiny", {}, 422),
    ],
)
def test_image_body__same_error_as_multipart(client, jpeg_bytes, case, image, changes, status):
    if image == "jpeg":
        image = jpeg_bytes
    elif image == "truncated":
        image = jpeg_bytes[: len(jpeg_bytes) // 2]
    elif image == "tiny":
        image = encode(np.zeros((1, 1, 3), np.uint8), ".png")
    form = _multipart(client, image, _fields(**changes))
    raw = _raw(client, image, _fields(**changes))
    assert form.status_code == raw.status_code == status, (case, form.text, raw.text)
    assert raw.json() == form.json(), case  # the same envelope, code and message


def test_image_body__a_repeated_query_field_is_refused_like_a_repeated_form_field(
    client, jpeg_bytes
):
    fields = {**_fields(), "lat": [FIX["lat"], "49.5"]}
    raw = _raw(client, jpeg_bytes, fields)
    form = _multipart(client, jpeg_bytes, fields)
    assert raw.status_code == form.status_code == 422
    assert raw.json() == form.json()
    assert "'lat' given more than once" in raw.json()["error"]["message"]


@pytest.mark.parametrize("ctype", ["image/gif", "image/webp", "IMAGE/TIFF; q=1"])
def test_image_body__another_image_type_is_415_naming_it(client, jpeg_bytes, ctype):
    r = _raw(client, jpeg_bytes, _fields(), ctype)
    assert r.status_code == 415
    err = r.json()["error"]
    assert err["code"] == "unsupported_media_type"
    assert ctype.split(";")[0].lower() in err["message"] and "image/jpeg" in err["message"]


def test_image_body__media_type_parameters_and_case_are_ignored(client, jpeg_bytes):
    r = _raw(client, jpeg_bytes, _fields(), "Image/JPEG; name=frame.jpg")
    assert r.status_code == 200, r.text


def test_image_body__declared_length_over_the_limit_is_413(predictor, hdmap, jpeg_bytes):
    with make_client(predictor, hdmap, max_body_bytes=4096) as c:
        raw = _raw(c, jpeg_bytes, _fields())  # the frame alone is over 4 KiB
        form = _multipart(c, jpeg_bytes, _fields())
    assert raw.status_code == form.status_code == 413
    assert raw.json() == form.json()


def test_image_body__chunked_body_over_the_limit_is_413(predictor, hdmap, jpeg_bytes):
    """No Content-Length (an iterator body goes chunked): counted as it streams."""

    def chunks():
        for i in range(0, len(jpeg_bytes), 1000):
            yield jpeg_bytes[i : i + 1000]

    with make_client(predictor, hdmap, max_body_bytes=4096) as c:
        r = _raw(c, chunks(), _fields())
    assert r.status_code == 413
    assert r.json()["error"]["code"] == "payload_too_large"


def test_image_body__server_timing_names_the_stages(client, jpeg_bytes):
    r = _raw(client, jpeg_bytes, _fields())
    stages = {}
    for part in r.headers["server-timing"].split(", "):
        name, dur = part.split(";dur=")
        stages[name] = float(dur)
    assert {"body", "parse", "handoff", "infer", "respond", "app"} <= set(stages)
    assert all(v >= 0 for v in stages.values())
    assert stages["infer"] == pytest.approx(r.json()["timing_ms"]["total"], abs=1e-3)
    inside = sum(stages[k] for k in ("body", "parse", "handoff", "infer", "respond"))
    assert inside <= stages["app"] + 0.01  # the parts never add up to more than the whole


def test_image_body__an_error_answer_carries_server_timing_too(client, jpeg_bytes):
    r = _raw(client, jpeg_bytes, _fields(lat=None))
    assert r.status_code == 422 and "app;dur=" in r.headers["server-timing"]


def test_image_body__the_openapi_operation_offers_both_kinds(client):
    op = client.get("/openapi.json").json()["paths"]["/localize"]["post"]
    assert set(op["requestBody"]["content"]) == {"multipart/form-data", "image/jpeg", "image/png"}
    query = {p["name"]: p for p in op["parameters"] if p["in"] == "query"}
    assert set(query) == {"lat", "lon", "heading", "accuracy", "timestamp", "speed",
                          "target_lane", "maneuver", "track"}  # fmt: skip
    assert query["lat"]["schema"]["maximum"] == 90.0 and not query["lat"]["required"]
    assert "required there" in query["lat"]["description"]


def test_redact_query__hides_the_position_and_the_track_token():
    line = redact_query("lat=49.1&lon=8.4&heading=90&track=t3.abc&api_key=k")
    assert line == "lat=REDACTED&lon=REDACTED&heading=90&track=REDACTED&api_key=REDACTED"


def test_image_body__the_decoder_gets_the_bytes_the_server_delivered(predictor, hdmap, jpeg_bytes):
    """No copy in the app: the bytes object of the (one-message) body is the one the
    decoder reads, and ``cv2.imdecode`` reads it in place (``np.frombuffer``)."""
    from unittest import mock

    from fastapi.testclient import TestClient

    import model.preprocess as preprocess
    from service.http.app import create_app
    from service.settings import Settings

    app = create_app(Settings(secret="x" * 20, model_threads=1), predictor=predictor, hdmap=hdmap)
    delivered: list[bytes] = []

    async def recording(scope, receive, send):
        async def receive_and_record():
            message = await receive()
            if message["type"] == "http.request":
                delivered.append(message["body"])
            return message

        await app(scope, receive_and_record if scope["type"] == "http" else receive, send)

    decoded: list[object] = []
    imdecode = preprocess.cv2.imdecode

    def spy(buf, flags):
        decoded.append(buf.base)
        return imdecode(buf, flags)

    with TestClient(recording) as c, mock.patch.object(preprocess.cv2, "imdecode", spy):
        r = _raw(c, jpeg_bytes, _fields())
    assert r.status_code == 200, r.text
    assert len(delivered) == 1 and len(decoded) == 1
    assert decoded[0] is delivered[0]
