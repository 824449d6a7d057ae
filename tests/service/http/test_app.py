"""POST /localize and friends through httpx (Starlette's TestClient) against the real app."""

from __future__ import annotations

import math
import threading

import pytest

from tests.service.conftest import (
    LAT0,
    LON0,
    encode,
    lane_center_east_m,
    make_client,
    offset_deg,
    road_frame,
)

ON_ROAD = offset_deg(0.4, 150.0)  # near the middle lane, 150 m along the road


def _post(client, image: bytes | None = None, filename="frame.jpg", ctype="image/jpeg", **fields):
    data = {"lat": str(ON_ROAD[0]), "lon": str(ON_ROAD[1]), "heading": "0"}
    data.update({k: str(v) for k, v in fields.items() if v is not None})
    data = {k: v for k, v in data.items() if v != "<omit>"}
    files = {"image": (filename, image, ctype)} if image is not None else None
    return client.post("/localize", data=data, files=files)


def test_localize__jpeg_on_road_answers_lane_position_guidance(client, jpeg_bytes):
    r = _post(client, jpeg_bytes)
    assert r.status_code == 200, r.text
    body = r.json()
    lane = body["lane"]
    assert lane["lane_count"] == 3
    assert lane["from_left"] + lane["from_right"] == 2
    assert lane["head"] in ("left", "right") and 0 <= lane["index"] <= 2
    for head in ("left", "right"):
        assert len(lane["probabilities"][head]) == 3
        assert sum(lane["probabilities"][head]) == pytest.approx(1.0, abs=1e-6)
        assert 0.0 <= lane["uncertainty"][head] <= 1.0
    assert sum(lane["lane_probabilities"]) == pytest.approx(1.0, abs=1e-9)
    pos = body["position"]
    assert pos is not None and pos["lane_id"] and pos["road_id"]
    # snapped onto the chosen lane's centerline: the east offset matches that lane's
    east_m = (pos["lon"] - LON0) * 111_320.0 * math.cos(math.radians(LAT0))
    assert east_m == pytest.approx(lane_center_east_m(lane["from_left"]), abs=0.3)
    assert pos["lat"] == pytest.approx(ON_ROAD[0], abs=1e-5)  # along-track kept (~1 m)
    expected_corr = 0.4 - lane_center_east_m(lane["from_left"])  # > 0: moved left (west)
    assert pos["lateral_correction_m"] == pytest.approx(expected_corr, abs=0.3)
    assert body["guidance"] is not None and body["guidance"]["message"]
    assert body["track"].startswith("t3.")
    assert set(body["timing_ms"]) == {"decode", "model", "map", "total"}
    assert body["timing_ms"]["total"] >= body["timing_ms"]["model"] > 0
    assert body["model"] == {"name": "egolanenet-test", "version": "random-0"}
    assert r.headers["x-request-id"]


def test_localize__png_is_accepted(client, png_bytes):
    r = _post(client, png_bytes, filename="f.png", ctype="image/png")
    assert r.status_code == 200, r.text


def test_localize__off_road_keeps_lane_estimate_and_says_why(client, jpeg_bytes):
    lat, lon = offset_deg(5000.0, 0.0)  # 5 km east of the only road
    r = _post(client, jpeg_bytes, lat=lat, lon=lon)
    assert r.status_code == 200, r.text
    body = r.json()
    assert body["position"] is None and body["guidance"] is None
    assert any("no road matched" in w for w in body["warnings"])
    lane = body["lane"]
    assert lane["lane_count"] is None and lane["lane_probabilities"] is None
    known = lane["from_left"] if lane["head"] == "left" else lane["from_right"]
    assert known == lane["index"]


def test_localize__track_token_round_trip_and_forgery_is_a_warning(client, jpeg_bytes):
    first = _post(client, jpeg_bytes, timestamp=1000.0).json()
    second = _post(client, jpeg_bytes, timestamp=1000.5, track=first["track"])
    assert second.status_code == 200
    assert not any("track" in w for w in second.json()["warnings"])
    v, body, sig = first["track"].split(".")
    forged = f"{v}.{body}.{'A' * len(sig)}"
    third = _post(client, jpeg_bytes, timestamp=1001.0, track=forged)
    assert third.status_code == 200
    assert any("bad signature" in w for w in third.json()["warnings"])
    expired = _post(client, jpeg_bytes, timestamp=5000.0, track=first["track"])
    assert any("expired" in w for w in expired.json()["warnings"])
    non_ascii = _post(client, jpeg_bytes, timestamp=1001.0, track="t1.a.\u00e9")
    assert non_ascii.status_code == 200
    assert any("malformed" in w for w in non_ascii.json()["warnings"])


#: The bias-aware lane model of issue 24 (off by default, docs/SERVICE.md).
BIAS_AWARE = dict(
    gnss_offset_share=0.75,
    gnss_offset_cells=15,
    gnss_scale_factors=(0.5, 1.0, 2.0),
    gnss_scale_prior=(0.25, 0.5, 0.25),
    gnss_white_prior=0.5,
)


@pytest.fixture()
def bias_client(predictor, hdmap):
    with make_client(predictor, hdmap, **BIAS_AWARE) as c:
        yield c


def test_localize__speed_is_accepted_and_the_token_keeps_the_joint_state(bias_client, jpeg_bytes):
    client = bias_client
    first = _post(client, jpeg_bytes, timestamp=1000.0, speed="12.5")
    assert first.status_code == 200, first.text
    second = _post(client, jpeg_bytes, timestamp=1001.0, speed="0", track=first.json()["track"])
    assert second.status_code == 200
    assert not any("track" in w for w in second.json()["warnings"])
    # the joint state makes the token KBs long: the form takes it back
    assert len(second.json()["track"]) > 1000
    third = _post(client, jpeg_bytes, timestamp=1002.0, track=second.json()["track"])
    assert not any("track" in w for w in third.json()["warnings"])


def test_localize__same_frames_converge_through_the_track(client, jpeg_bytes):
    """Repeating one frame multiplies its likelihood in: the posterior sharpens."""
    body = _post(client, jpeg_bytes, timestamp=10.0).json()
    p0 = max(body["lane"]["lane_probabilities"])
    for i in range(3):
        body = _post(client, jpeg_bytes, timestamp=10.1 + 0.1 * i, track=body["track"]).json()
    assert max(body["lane"]["lane_probabilities"]) > p0


def test_localize__target_lane_gives_guidance_towards_it(client, jpeg_bytes):
    body = _post(client, jpeg_bytes, target_lane=0).json()
    g = body["guidance"]
    assert g["target_lanes"] == [0]
    if body["lane"]["from_left"] == 0:
        assert g["action"] == "keep" and g["lanes"] == 0
    else:
        assert g["action"] == "change_left" and g["lanes"] == body["lane"]["from_left"]


def test_localize__target_lane_beyond_the_road_is_a_warning(client, jpeg_bytes):
    r = _post(client, jpeg_bytes, target_lane=7)
    assert r.status_code == 200
    assert any("target_lane 7 ignored" in w for w in r.json()["warnings"])


_BIG = b"\xff\xd8\xff" + b"\0" * 5000


@pytest.mark.parametrize(
    ("case", "image", "fields", "status", "code"),
    [
        ("missing lat", "jpeg", {"lat": "<omit>"}, 422, "invalid_input"),
        ("missing lon", "jpeg", {"lon": "<omit>"}, 422, "invalid_input"),
        ("lat not a number", "jpeg", {"lat": "north"}, 422, "invalid_input"),
        ("lat NaN", "jpeg", {"lat": "nan"}, 422, "invalid_input"),
        ("lat inf", "jpeg", {"lat": "inf"}, 422, "invalid_input"),
        ("lat over 90", "jpeg", {"lat": "90.5"}, 422, "invalid_input"),
        ("lon under -180", "jpeg", {"lon": "-180.01"}, 422, "invalid_input"),
        ("heading over 360", "jpeg", {"heading": "361"}, 422, "invalid_input"),
        ("heading -inf", "jpeg", {"heading": "-inf"}, 422, "invalid_input"),
        ("accuracy zero", "jpeg", {"accuracy": "0"}, 422, "invalid_input"),
        ("timestamp negative", "jpeg", {"timestamp": "-1"}, 422, "invalid_input"),
        ("speed negative", "jpeg", {"speed": "-0.5"}, 422, "invalid_input"),
        ("speed NaN", "jpeg", {"speed": "nan"}, 422, "invalid_input"),
        ("speed over 150 m/s", "jpeg", {"speed": "151"}, 422, "invalid_input"),
        ("target_lane negative", "jpeg", {"target_lane": "-1"}, 422, "invalid_input"),
        ("target_lane not int", "jpeg", {"target_lane": "1.5"}, 422, "invalid_input"),
        ("unknown maneuver", "jpeg", {"maneuver": "u-turn"}, 422, "invalid_input"),
        (
            "target and maneuver",
            "jpeg",
            {"target_lane": "1", "maneuver": "left"},
            422,
            "invalid_input",
        ),
        ("text file", b"hello, this is not an image", {}, 415, "unsupported_media_type"),
        ("empty file", b"", {}, 415, "unsupported_media_type"),
        ("gif", b"GIF89a" + b"\0" * 100, {}, 415, "unsupported_media_type"),
        ("truncated jpeg", "truncated", {}, 422, "undecodable_image"),
        ("jpeg magic, garbage", _BIG, {}, 422, "undecodable_image"),
        ("1x1 png", "tiny", {}, 422, "unusable_image"),
    ],
)
def test_localize__bad_inputs_get_4xx_envelopes(
    client, jpeg_bytes, case, image, fields, status, code
):
    import numpy as np

    if image == "jpeg":
        image = jpeg_bytes
    elif image == "truncated":
        image = jpeg_bytes[: len(jpeg_bytes) // 2]
    elif image == "tiny":
        image = encode(np.zeros((1, 1, 3), np.uint8), ".png")
    r = _post(client, image, **fields)
    assert r.status_code == status, (case, r.text)
    assert set(r.json()) == {"error"}
    assert r.json()["error"]["code"] == code, case
    assert r.json()["error"]["message"]


def test_localize__body_over_limit_by_content_length_is_413(predictor, hdmap, jpeg_bytes):
    with make_client(predictor, hdmap, max_body_bytes=4096) as c:
        r = _post(c, jpeg_bytes)  # the frame alone is over 4 KiB
        assert r.status_code == 413
        assert r.json()["error"]["code"] == "payload_too_large"


def test_localize__chunked_body_over_limit_is_413_while_streaming():
    """Raw ASGI, no Content-Length: the body is counted as it streams and refused early."""
    import asyncio

    from service.http.app import create_app
    from service.settings import Settings

    app = create_app(Settings(max_body_bytes=8192, secret="x" * 20))
    head = b'--b\r\nContent-Disposition: form-data; name="image"; filename="a.jpg"\r\n\r\n'
    chunks = [head] + [b"\xff" * 1024] * 64
    pulled = {"n": 0}
    sent: list[dict] = []

    async def receive():
        i = pulled["n"]
        pulled["n"] += 1
        if i < len(chunks):
            return {"type": "http.request", "body": chunks[i], "more_body": True}
        return {"type": "http.request", "body": b"--b--\r\n", "more_body": False}

    async def send(message):
        sent.append(message)

    scope = {
        "type": "http",
        "asgi": {"version": "3.0"},
        "http_version": "1.1",
        "method": "POST",
        "scheme": "http",
        "path": "/localize",
        "raw_path": b"/localize",
        "query_string": b"",
        "root_path": "",
        "headers": [(b"content-type", b"multipart/form-data; boundary=b")],
        "client": ("127.0.0.1", 1234),
        "server": ("127.0.0.1", 80),
    }
    asyncio.run(app(scope, receive, send))
    start = next(m for m in sent if m["type"] == "http.response.start")
    assert start["status"] == 413
    body = b"".join(m.get("body", b"") for m in sent if m["type"] == "http.response.body")
    assert b"payload_too_large" in body
    assert pulled["n"] <= 10  # 8 KiB limit: stopped after ~9 chunks of 64


def test_auth__api_keys_guard_localize_and_info_not_health(predictor, hdmap, jpeg_bytes):
    with make_client(predictor, hdmap, api_keys=["k-one", "k-two"]) as c:
        assert _post(c, jpeg_bytes).status_code == 401
        assert c.get("/v1/info").status_code == 401
        r = c.get("/v1/info", headers={"Authorization": "Bearer wrong"})
        assert r.status_code == 401 and r.json()["error"]["code"] == "unauthorized"
        assert c.get("/v1/info", headers={"Authorization": "Bearer k-two"}).status_code == 200
        assert c.get("/v1/info", headers={"X-API-Key": "k-one"}).status_code == 200
        for path in ("/healthz", "/readyz", "/metrics"):
            assert c.get(path).status_code == 200, path


def test_settings__api_keys_from_environment(monkeypatch):
    from service.settings import Settings

    monkeypatch.setenv("LANENAV_API_KEYS", "a, b,,c")
    monkeypatch.setenv("LANENAV_MAX_BODY_BYTES", "2048")
    s = Settings()
    assert s.api_keys == ["a", "b", "c"] and s.max_body_bytes == 2048


def test_health__ready_info_and_404_envelope(client):
    assert client.get("/healthz").json() == {"status": "ok"}
    assert client.get("/readyz").json() == {"ready": True, "model": True, "map": True}
    info = client.get("/v1/info").json()
    assert info["model"]["name"] == "egolanenet-test"
    assert 0 <= info["threshold"] <= 1
    assert info["map"]["max_lane_count"] == 3
    min_lon, min_lat, max_lon, max_lat = info["map"]["bounds"]
    assert min_lon < LON0 < max_lon and min_lat <= LAT0 < max_lat
    r = client.get("/nope")
    assert r.status_code == 404 and r.json()["error"]["code"] == "not_found"
    r = client.get("/localize")
    assert r.status_code == 405 and r.json()["error"]["code"] == "method_not_allowed"


def test_metrics__counts_statuses_stages_and_rejections(client, jpeg_bytes):
    _post(client, jpeg_bytes)
    _post(client, b"not an image")
    text = client.get("/metrics").text
    assert 'lanenav_http_requests_total{method="POST",route="/localize",status="200"} 1' in text
    assert 'lanenav_http_requests_total{method="POST",route="/localize",status="415"} 1' in text
    for stage in ("decode", "model", "map", "total"):
        assert f'lanenav_stage_seconds_count{{stage="{stage}"}} 1' in text
    # random weights: the decision is (almost surely) rejected
    assert "lanenav_decisions_total" in text and "lanenav_rejected_share" in text


class _Blocking:
    """Wraps the real predictor; ``predict`` waits for ``release`` (back-pressure tests)."""

    def __init__(self, inner, release: threading.Event, fail: bool = False) -> None:
        self.inner = inner
        self.release = release
        self.started = threading.Semaphore(0)
        self.fail = fail
        self.name, self.version, self.threshold = inner.name, inner.version, inner.threshold
        self.config = inner.config

    def predict(self, image, original_size_wh=None):
        self.started.release()
        self.release.wait(10)
        if self.fail:
            raise RuntimeError("secret internal detail /etc/passwd")
        return self.inner.predict(image, original_size_wh=original_size_wh)


def test_backpressure__full_queue_is_503_with_retry_after(predictor, hdmap, jpeg_bytes):
    release = threading.Event()
    blocking = _Blocking(predictor, release)
    with make_client(blocking, hdmap, workers=1, queue_size=0, retry_after_s=3) as c:
        results = {}

        def first():
            results["first"] = _post(c, jpeg_bytes)

        t = threading.Thread(target=first)
        t.start()
        assert blocking.started.acquire(timeout=10)  # the only worker is now busy
        r = _post(c, jpeg_bytes)
        assert r.status_code == 503
        assert r.json()["error"]["code"] == "overloaded"
        assert r.headers["retry-after"] == "3"
        release.set()
        t.join(10)
        assert results["first"].status_code == 200
        assert "lanenav_overloaded_total 1" in c.get("/metrics").text


def test_backpressure__deadline_is_503(predictor, hdmap, jpeg_bytes):
    release = threading.Event()
    blocking = _Blocking(predictor, release)
    with make_client(blocking, hdmap, workers=1, request_timeout_s=0.2) as c:
        r = _post(c, jpeg_bytes)
        release.set()
    assert r.status_code == 503
    assert r.json()["error"]["code"] == "deadline_exceeded"
    assert "retry-after" in r.headers


def test_errors__unexpected_failure_is_500_without_internals(predictor, hdmap, jpeg_bytes, caplog):
    release = threading.Event()
    release.set()
    failing = _Blocking(predictor, release, fail=True)
    with make_client(failing, hdmap) as c:
        r = c.post(
            "/localize",
            data={"lat": str(ON_ROAD[0]), "lon": str(ON_ROAD[1])},
            files={"image": ("f.jpg", jpeg_bytes, "image/jpeg")},
            headers={"X-Request-ID": "req-42"},
        )
    assert r.status_code == 500
    assert r.json()["error"]["code"] == "internal_error"
    assert "req-42" in r.json()["error"]["message"]
    assert "passwd" not in r.text and "RuntimeError" not in r.text
    assert any("req-42" in rec.getMessage() for rec in caplog.records)


def test_pool__slot_is_held_until_the_work_really_ends():
    import asyncio

    from service.errors import DeadlineExceeded, Overloaded
    from service.inference import InferencePool

    pool = InferencePool(queue_size=1, retry_after_s=1)
    gate = threading.Event()

    async def scenario():
        slow = asyncio.ensure_future(pool.run(gate.wait, 5, timeout_s=0.1))
        queued = asyncio.ensure_future(pool.run(lambda: 7, timeout_s=5))
        await asyncio.sleep(0.01)
        with pytest.raises(Overloaded):
            await pool.run(lambda: 1, timeout_s=1)
        with pytest.raises(DeadlineExceeded):
            await slow
        assert pool.in_flight >= 1  # timed out, but its thread still runs
        gate.set()
        assert await queued == 7
        await asyncio.sleep(0.05)
        assert pool.in_flight == 0

    asyncio.run(scenario())
    pool.shutdown()


def test_localize__different_frames_same_answer_shape(client):
    for seed in (2, 3):
        r = _post(client, encode(road_frame(seed, (300, 500)), ".jpg"))  # portrait frame
        assert r.status_code == 200, r.text


# --- found by probing the running server (issue 13) -------------------------------------


def test_metrics__made_up_methods_and_paths_share_one_series(client):
    """Label values come from a fixed set: 40 invented methods and paths add no series."""
    before = client.get("/metrics").text
    for i in range(20):
        client.request(f"X{'M' * 200}{i}", f"/made/up/{i}")
        client.get(f"/no/such/path/{i}" + "z" * 300)
    text = client.get("/metrics").text
    series = [ln for ln in text.splitlines() if ln.startswith("lanenav_http_requests_total{")]
    assert len(series) <= 4, series  # OTHER/unmatched/405, GET/unmatched/404, GET /metrics
    assert 'method="OTHER"' in text and 'route="unmatched"' in text
    assert "MMMM" not in text and "zzzz" not in text
    assert len(text) < len(before) + 1000


def test_auth__401_carries_a_www_authenticate_challenge(predictor, hdmap):
    with make_client(predictor, hdmap, api_keys=["k-one"]) as c:
        missing = c.get("/v1/info")
        wrong = c.get("/v1/info", headers={"Authorization": "Bearer nope"})
    assert missing.status_code == 401 and wrong.status_code == 401
    assert missing.headers["www-authenticate"].startswith("Bearer")
    assert 'error="invalid_token"' in wrong.headers["www-authenticate"]


def test_access_log__credentials_in_the_query_string_are_redacted(client, caplog):
    import logging

    with caplog.at_level(logging.INFO, logger="lanenav.access"):
        client.get("/v1/info?api_key=SECRET-K1&token=SECRET-T2&lang=de")
    lines = [r.getMessage() for r in caplog.records if r.name == "lanenav.access"]
    assert any("/v1/info?" in ln and "lang=de" in ln for ln in lines), lines
    assert not any("SECRET" in ln for ln in lines), lines
    assert any("api_key=REDACTED" in ln and "token=REDACTED" in ln for ln in lines)


@pytest.mark.parametrize("field", ["lat", "lon", "heading", "track", "image"])
def test_localize__a_field_sent_twice_is_422_naming_it(client, jpeg_bytes, field):
    data: dict = {"lat": str(ON_ROAD[0]), "lon": str(ON_ROAD[1]), "heading": "0"}
    files = [("image", ("frame.jpg", jpeg_bytes, "image/jpeg"))]
    if field == "image":
        files.append(("image", ("other.jpg", jpeg_bytes, "image/jpeg")))
    elif field == "track":
        data["track"] = ["t1.a", "t1.b"]
    else:
        data[field] = [data[field], data[field]]  # even the same value twice is refused
    r = client.post("/localize", data=data, files=files)
    assert r.status_code == 422, r.text
    assert r.json()["error"]["code"] == "invalid_input"
    assert f"'{field}'" in r.json()["error"]["message"]


@pytest.mark.parametrize("ext", [".jpg", ".png"])
def test_localize__bytes_after_the_image_end_are_ignored_for_both_formats(client, ext):
    """One rule (model/preprocess.py): the codec decides; a trailer after EOI / IEND,
    as phones write for motion photos, does not change the answer."""
    data = encode(road_frame(4), ext)
    plain = _post(client, data)
    trailed = _post(client, data + b"\x00\x00\x00\x18ftypmp42" + b"\x17" * 300)
    assert plain.status_code == 200 and trailed.status_code == 200, trailed.text
    assert trailed.json()["lane"] == plain.json()["lane"]


def test_pool__model_threads_are_set_on_the_inference_thread():
    import torch

    from service.inference import InferencePool

    pool = InferencePool(queue_size=0, retry_after_s=1, threads=1)
    try:
        name, threads = pool.call(
            lambda: (threading.current_thread().name, torch.get_num_threads())
        )
        assert name.startswith("lanenav-infer") and threads == 1
        # one long-lived thread: every call runs on the same one
        assert pool.call(threading.get_ident) == pool.call(threading.get_ident)
    finally:
        pool.shutdown()


def _patched_sof(data: bytes, w: int, h: int, marker: bytes) -> bytes:
    import struct

    i = data.index(marker)
    return data[: i + 5] + struct.pack(">HH", h, w) + data[i + 9 :]


def _hostile_jpeg(kind: str) -> bytes:
    import cv2

    img = road_frame(3)
    base = encode(img, ".jpg")
    if kind == "fill":  # 9.9 MB of 0xFF fill bytes: 5 s on the inference thread
        return base[:2] + b"\xff" * 9_900_000 + base[2:]
    if kind == "comments":  # 2.4 M empty COM segments: 3.7 s
        return base[:2] + b"\xff\xfe\x00\x02" * 2_400_000 + base[2:]
    if kind == "progressive":  # 10000x10000 declared: 286 MB of coefficients
        prog = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_PROGRESSIVE, 1])[1].tobytes()
        return _patched_sof(prog, 10000, 10000, b"\xff\xc2")
    return _patched_sof(base, 1280, 960, b"\xff\xc0")  # too little data: libjpeg fills grey


@pytest.mark.parametrize(
    ("kind", "status", "code"),
    [
        ("fill", 422, "undecodable_image"),
        ("comments", 422, "undecodable_image"),
        ("progressive", 413, "image_too_large"),
        ("truncated", 422, "undecodable_image"),
    ],
)
def test_localize__hostile_jpegs_are_refused_before_costing_time_or_memory(
    predictor, hdmap, kind, status, code
):
    with make_client(predictor, hdmap, max_body_bytes=12 * 1024 * 1024) as c:
        r = _post(c, _hostile_jpeg(kind))
        assert r.status_code == status, r.text[:300]
        assert r.json()["error"]["code"] == code


def _multipart(parts: list[tuple[str, str | None, bytes]]) -> tuple[bytes, str]:
    boundary = "lanenavtestboundary"
    out = []
    for name, filename, value in parts:
        disp = f'form-data; name="{name}"' + (f'; filename="{filename}"' if filename else "")
        out.append(f"--{boundary}\r\nContent-Disposition: {disp}\r\n\r\n".encode() + value)
    body = b"\r\n".join(out) + f"\r\n--{boundary}--\r\n".encode()
    return body, f"multipart/form-data; boundary={boundary}"


@pytest.mark.parametrize(
    "case", ["field over 1 MB", "over 1000 parts", "100 KB file name", "no boundary"]
)
def test_localize__multipart_limits_get_the_envelope_and_a_listed_status(client, case):
    fix = [("lat", None, str(ON_ROAD[0]).encode()), ("lon", None, str(ON_ROAD[1]).encode())]
    image = [("image", "f.jpg", encode(road_frame(0), ".jpg"))]
    parts = {
        "field over 1 MB": [*fix, ("track", None, b"t" * 1_100_000), *image],
        "over 1000 parts": [*fix, *[("x", None, b"1")] * 1001, *image],
        "100 KB file name": [*fix, ("image", "n" * 100_000 + ".jpg", b"\xff\xd8\xff")],
        "no boundary": [*fix, *image],
    }[case]
    body, ctype = _multipart(parts)
    if case == "no boundary":
        ctype = "multipart/form-data"
    r = client.post("/localize", content=body, headers={"content-type": ctype})
    # 400 with the envelope, a status the contract lists for /localize (it did not)
    assert r.status_code == 400, r.text[:300]
    assert r.json()["error"]["code"] == "bad_request" and r.json()["error"]["message"]
    responses = client.get("/openapi.json").json()["paths"]["/localize"]["post"]["responses"]
    assert "400" in responses


@pytest.mark.parametrize(
    ("env", "value"),
    [("LANENAV_GNSS_OFFSET_CELLS", "4"), ("LANENAV_GNSS_SCALE_PRIOR", "[0.5, 0.5]")],
)
def test_settings__lane_model_combination_is_checked_at_load(monkeypatch, env, value):
    """A lane-model setting that only fails with the others (an even offset grid, a prior
    of the wrong length) is a settings error at load, not a traceback at first use."""
    from pydantic import ValidationError

    from service.settings import Settings

    monkeypatch.setenv(env, value)
    with pytest.raises(ValidationError, match="gnss_"):
        Settings()
