"""``lanenav serve`` as a real uvicorn process on 127.0.0.1, and its start-up failures."""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
import time
from pathlib import Path

import httpx
import pytest

from tests.service.conftest import offset_deg, stop_server, wait_ready

ROOT = Path(__file__).resolve().parents[3]


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _lanenav(*args: str, env_extra: dict[str, str] | None = None, **kw) -> subprocess.Popen:
    env = {**os.environ, "LANENAV_SECRET": "server-test-secret-0123456789", **(env_extra or {})}
    return subprocess.Popen(
        [sys.executable, "-m", "service.cli", *args],
        cwd=ROOT,
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        **kw,
    )


def test_serve__real_uvicorn_answers_localize(checkpoint_path, map_path, jpeg_bytes):
    port = _free_port()
    proc = _lanenav(
        "serve",
        "--port",
        str(port),
        "--map",
        str(map_path),
        "--weights",
        str(checkpoint_path),
        "--workers",
        "1",
        env_extra={"LANENAV_MAX_BODY_BYTES": "200000"},
    )
    base = f"http://127.0.0.1:{port}"
    try:
        wait_ready(proc, base, within_s=180)  # a readiness bound, not a speed test
        lat, lon = offset_deg(0.0, 100.0)
        with httpx.Client(base_url=base, timeout=10) as c:
            r = c.post(
                "/localize",
                data={"lat": str(lat), "lon": str(lon), "heading": "0", "maneuver": "straight"},
                files={"image": ("frame.jpg", jpeg_bytes, "image/jpeg")},
            )
            assert r.status_code == 200, r.text
            body = r.json()
            assert body["lane"]["lane_count"] == 3 and body["position"] is not None
            r2 = c.post(
                "/localize",
                data={"lat": str(lat), "lon": str(lon), "track": body["track"]},
                files={"image": ("frame.jpg", jpeg_bytes, "image/jpeg")},
            )
            assert r2.status_code == 200 and not any("track" in w for w in r2.json()["warnings"])
            # declared length over the limit: refused before the body is read
            big = c.post(
                "/localize",
                data={"lat": str(lat), "lon": str(lon)},
                files={"image": ("big.jpg", b"\xff\xd8\xff" + b"\0" * 300_000, "image/jpeg")},
            )
            assert big.status_code == 413
            assert big.json()["error"]["code"] == "payload_too_large"
            metrics = c.get("/metrics").text
            assert 'route="/localize",status="200"} 2' in metrics
    finally:
        stop_server(proc, 15)
    assert proc.returncode in (0, -15)


def _fails_with_one_line(proc: subprocess.Popen, needle: str) -> None:
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 2, err
    assert "Traceback" not in err
    lines = [ln for ln in err.splitlines() if ln.startswith("lanenav serve:")]
    assert len(lines) == 1 and needle in lines[0], err


def test_serve__missing_map_stops_start_up(tmp_path, checkpoint_path):
    proc = _lanenav("serve", "--map", str(tmp_path / "nope.osm"), "--weights", str(checkpoint_path))
    _fails_with_one_line(proc, "cannot load the map")


def test_serve__broken_map_stops_start_up(tmp_path, checkpoint_path):
    bad = tmp_path / "bad.osm"
    bad.write_text("<osm><node id='1'", encoding="utf-8")
    proc = _lanenav("serve", "--map", str(bad), "--weights", str(checkpoint_path))
    _fails_with_one_line(proc, "cannot load the map")


def test_serve__broken_weights_stop_start_up(tmp_path, map_path):
    bad = tmp_path / "w.pt"
    bad.write_bytes(b"not a checkpoint")
    proc = _lanenav("serve", "--map", str(map_path), "--weights", str(bad))
    _fails_with_one_line(proc, "cannot load the weights")


# --- a real server on loopback for the probe findings (issue 13) --------------------------


def _stop(proc: subprocess.Popen) -> str:
    proc.terminate()
    try:
        _, err = proc.communicate(timeout=20)
    except subprocess.TimeoutExpired:
        proc.kill()
        _, err = proc.communicate(timeout=5)
    return err


@pytest.fixture(scope="module")
def live_server(checkpoint_path, map_path, tmp_path_factory):
    """One ``lanenav serve`` on 127.0.0.1 with API keys and a 1 s read deadline; its log
    goes to a file the tests can read while it runs."""
    port = _free_port()
    log_path = tmp_path_factory.mktemp("live") / "server.log"
    env = {**os.environ, "LANENAV_SECRET": "server-test-secret-0123456789",
           "LANENAV_API_KEYS": "live-key", "LANENAV_READ_TIMEOUT_S": "1",
           "LANENAV_MODEL_THREADS": "1"}  # fmt: skip
    with log_path.open("w") as log_file:
        proc = subprocess.Popen(
            [sys.executable, "-m", "service.cli", "serve", "--port", str(port),
             "--map", str(map_path), "--weights", str(checkpoint_path)],
            cwd=ROOT, env=env, stdout=log_file, stderr=subprocess.STDOUT, text=True,
        )  # fmt: skip
        base = f"http://127.0.0.1:{port}"
        try:
            wait_ready(proc, base)
            yield port, base, log_path
        finally:
            stop_server(proc, 20)


def _dribble(port: int, head: bytes, tail: bytes, every_s: float, give_up_s: float):
    """Send ``head`` at once, then ``tail`` one byte every ``every_s``; returns (seconds
    until the server closed the connection or None, what it answered)."""
    t0 = time.monotonic()
    answer = b""
    with socket.create_connection(("127.0.0.1", port), timeout=give_up_s) as s:
        s.sendall(head)
        s.settimeout(every_s)
        for b in tail:
            if time.monotonic() - t0 > give_up_s:
                return None, answer
            try:
                s.sendall(bytes([b]))
            except OSError:  # closed by the server
                break
            try:
                chunk = s.recv(65536)
                answer += chunk
                if not chunk:  # orderly close
                    break
            except TimeoutError:
                continue
            except OSError:
                break
        else:
            return None, answer
        s.settimeout(1.0)
        try:
            while chunk := s.recv(65536):
                answer += chunk
        except OSError:
            pass
    return time.monotonic() - t0, answer


@pytest.mark.parametrize("phase", ["headers", "body"])
def test_serve__a_dribbling_client_is_cut_off_at_the_read_deadline(live_server, phase):
    """Headers or a body sent one byte every 0.2 s: 408 and closed after about 1 s (the
    deadline), not held for the 8 s the client would go on."""
    port, _, _ = live_server
    body = b"lat=1&lon=2" + b"&x=" + b"0" * 200
    request = (
        b"POST /localize HTTP/1.1\r\nHost: 127.0.0.1\r\nX-Slow: " + b"a" * 200 + b"\r\n"
        b"Content-Type: application/x-www-form-urlencoded\r\n"
        + f"Content-Length: {len(body)}\r\n\r\n".encode()
    )
    if phase == "headers":
        head, tail = request[:10], request[10:] + body
    else:
        head, tail = request, body
    closed_after_s, answer = _dribble(port, head, tail, every_s=0.2, give_up_s=8.0)
    assert closed_after_s is not None, "the server kept the connection for 8 s"
    assert closed_after_s < 4.0
    assert answer.startswith(b"HTTP/1.1 408"), answer[:200]
    assert b"request_timeout" in answer


def test_serve__a_normal_request_is_not_cut_off(live_server):
    _, base, _ = live_server
    r = httpx.get(f"{base}/v1/info", headers={"X-API-Key": "live-key"}, timeout=10)
    assert r.status_code == 200


def test_serve__api_key_in_the_query_string_never_reaches_the_log(live_server):
    _, base, log_path = live_server
    r = httpx.get(f"{base}/v1/info?api_key=SECRET-IN-QUERY-77&x=1", timeout=10)
    assert r.status_code == 401 and r.headers["www-authenticate"].startswith("Bearer")
    deadline = time.monotonic() + 5
    while "/v1/info?" not in log_path.read_text() and time.monotonic() < deadline:
        time.sleep(0.1)  # the access line is written just after the answer
    text = log_path.read_text()
    assert "/v1/info?" in text and "api_key=REDACTED" in text, text[-2000:]
    assert "SECRET-IN-QUERY-77" not in text


def _children(pid: int) -> list[int]:
    kids = []
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                stat = (d / "stat").read_text()
            except OSError:
                continue
            if int(stat.rsplit(")", 1)[1].split()[1]) == pid:
                kids.append(int(d.name))
    return kids


def _environ(pid: int) -> dict[str, str]:
    raw = Path(f"/proc/{pid}/environ").read_bytes().split(b"\0")
    return dict(kv.decode().split("=", 1) for kv in raw if b"=" in kv)


@pytest.mark.slow  # three model loads (parent check + two workers): minutes on a busy box
@pytest.mark.skipif(not Path("/proc/self/environ").exists(), reason="needs Linux /proc")
def test_serve__workers_are_processes_sharing_one_secret(checkpoint_path, map_path, jpeg_bytes):
    port = _free_port()
    env = {k: v for k, v in os.environ.items() if k != "LANENAV_SECRET"}
    env["LANENAV_MODEL_THREADS"] = "1"
    proc = subprocess.Popen(
        [sys.executable, "-m", "service.cli", "serve", "--port", str(port), "--workers", "2",
         "--map", str(map_path), "--weights", str(checkpoint_path)],
        cwd=ROOT, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    base = f"http://127.0.0.1:{port}"
    try:
        wait_ready(proc, base, within_s=600)
        workers = [
            p for p in _children(proc.pid) if "spawn" in Path(f"/proc/{p}/cmdline").read_text()
        ]
        assert len(workers) == 2, workers
        secrets = {_environ(p).get("LANENAV_SECRET") for p in workers}
        assert len(secrets) == 1 and None not in secrets  # drawn once by the parent
        lat, lon = offset_deg(0.0, 100.0)
        token = None
        for i in range(8):  # a fresh connection each time: either process may answer
            data = {"lat": str(lat), "lon": str(lon), "timestamp": str(1000.0 + i)}
            if token:
                data["track"] = token
            r = httpx.post(f"{base}/localize", data=data, timeout=30,
                           files={"image": ("f.jpg", jpeg_bytes, "image/jpeg")})  # fmt: skip
            assert r.status_code == 200, r.text
            assert not any("track token" in w for w in r.json()["warnings"]), r.json()["warnings"]
            token = r.json()["track"]
    finally:
        stop_server(proc, 30)


_SLOW_WORKER_START = """
import sys, time
if "--multiprocessing-fork" in sys.argv:  # a spawned worker process, before anything else
    time.sleep(10)
"""


@pytest.mark.slow  # two model loads after a 10 s stall each: minutes on a busy box
def test_serve__workers_slower_to_start_than_uvicorns_health_check_come_up(
    tmp_path, checkpoint_path, map_path
):
    """Worker processes that take longer than uvicorn's default health-check timeout (5 s)
    to start, as any does on a starved machine: they used to be killed and restarted for
    ever, and the server never became ready."""
    (tmp_path / "sitecustomize.py").write_text(_SLOW_WORKER_START, encoding="utf-8")
    port = _free_port()
    pythonpath = os.pathsep.join(p for p in (str(tmp_path), os.environ.get("PYTHONPATH")) if p)
    env = {**os.environ, "PYTHONPATH": pythonpath, "LANENAV_MODEL_THREADS": "1",
           "LANENAV_SECRET": "server-test-secret-0123456789"}  # fmt: skip
    proc = subprocess.Popen(
        [sys.executable, "-m", "service.cli", "serve", "--port", str(port), "--workers", "2",
         "--map", str(map_path), "--weights", str(checkpoint_path)],
        cwd=ROOT, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    try:
        wait_ready(proc, f"http://127.0.0.1:{port}", within_s=400)
    finally:
        stop_server(proc, 30)


def _exchange(port: int, data: bytes, wait_s: float) -> tuple[float | None, bytes]:
    """Send ``data`` at once and read until the server closes (seconds until then, or None
    when it still held the connection after ``wait_s``) ."""
    t0 = time.monotonic()
    answer = b""
    with socket.create_connection(("127.0.0.1", port), timeout=wait_s) as s:
        s.sendall(data)
        while time.monotonic() - t0 < wait_s:
            s.settimeout(max(0.05, wait_s - (time.monotonic() - t0)))
            try:
                chunk = s.recv(65536)
            except TimeoutError:
                break
            except OSError:
                return time.monotonic() - t0, answer
            if not chunk:
                return time.monotonic() - t0, answer
            answer += chunk
    return None, answer


def _metric(base: str, line_start: str) -> float:
    text = httpx.get(f"{base}/metrics", timeout=10).text
    hits = [ln for ln in text.splitlines() if ln.startswith(line_start)]
    return float(hits[0].rsplit(" ", 1)[1]) if hits else 0.0


def test_serve__a_pipelined_request_gets_the_read_deadline_too(live_server):
    # a complete GET, then in the same packet a POST whose body never completes: the POST
    # was parsed after the GET's answer, with no deadline armed, and held for good
    port, base, _ = live_server
    body_408 = 'lanenav_http_requests_total{method="POST",route="/localize",status="408"}'
    before = _metric(base, body_408)
    data = (
        b"GET /healthz HTTP/1.1\r\nHost: x\r\n\r\n"
        b"POST /localize HTTP/1.1\r\nHost: x\r\n"
        b"Content-Type: application/x-www-form-urlencoded\r\nContent-Length: 5000\r\n\r\n"
        + b"a"
        * 1000
    )
    closed_after_s, answer = _exchange(port, data, wait_s=8.0)
    assert closed_after_s is not None, "the server held the pipelined request for 8 s"
    assert closed_after_s < 5.0
    assert answer.startswith(b"HTTP/1.1 200") and b"HTTP/1.1 408" in answer, answer[:400]
    # the body timeout is logged and counted as the 408 it was (it used to say 400)
    deadline = time.monotonic() + 5
    while _metric(base, body_408) <= before and time.monotonic() < deadline:
        time.sleep(0.1)
    assert _metric(base, body_408) == before + 1


def test_serve__headers_cut_off_are_counted(live_server):
    port, base, _ = live_server
    key = 'lanenav_http_protocol_errors_total{status="408"}'
    before = _metric(base, key)
    closed_after_s, answer = _exchange(port, b"GET /healthz HTTP/1.1\r\nHo", wait_s=8.0)
    assert closed_after_s is not None and answer.startswith(b"HTTP/1.1 408")
    assert _metric(base, key) == before + 1


@pytest.mark.parametrize(
    ("head", "counter"),
    [
        (b"POST /localize HTTP/1.1\r\nHost: x\r\nContent-Length: -5\r\n\r\n",
         'lanenav_http_protocol_errors_total{status="400"}'),
        (b"GET /healthz HTTP/1.1\r\nHost: x\r\nX-A: a\x00b\r\n\r\n",
         'lanenav_http_protocol_errors_total{status="400"}'),
        # h11 takes this one (Transfer-Encoding wins); the app refuses the ambiguity
        (b"POST /localize HTTP/1.1\r\nHost: x\r\nContent-Length: 3\r\n"
         b"Transfer-Encoding: chunked\r\n\r\n0\r\n\r\n",
         'lanenav_http_requests_total{method="POST",route="unmatched",status="400"}'),
    ],
    ids=["negative-length", "nul-in-header", "length-and-chunked"],
)  # fmt: skip
def test_serve__malformed_http_gets_the_json_envelope(live_server, head, counter):
    port, base, _ = live_server
    before = _metric(base, counter)
    _, answer = _exchange(port, head, wait_s=5.0)
    status, _, rest = answer.partition(b"\r\n")
    assert status.startswith(b"HTTP/1.1 400"), answer[:300]
    headers, _, body = rest.partition(b"\r\n\r\n")
    assert b"content-type: application/json" in headers.lower()
    assert json.loads(body)["error"]["code"] == "bad_request"
    assert _metric(base, counter) == before + 1


def test_serve__control_characters_in_a_path_cannot_forge_a_log_line(live_server):
    _, base, log_path = live_server
    r = httpx.get(f"{base}/nowhere%0aINFO%20lanenav.access:%20forged%1b[31m", timeout=10)
    assert r.status_code == 404
    deadline = time.monotonic() + 5
    while "/nowhere" not in log_path.read_text() and time.monotonic() < deadline:
        time.sleep(0.1)
    lines = log_path.read_text().splitlines()
    assert not any(line.startswith("INFO lanenav.access: forged") for line in lines)
    hit = [line for line in lines if "/nowhere" in line]
    assert hit and "\\nINFO lanenav.access: forged\\x1b[31m" in hit[0], hit


# --- the multipart-free request through the real server (issue 22) ----------------------

_KEY = {"X-API-Key": "live-key"}


def _fix(**changes: str | None) -> dict[str, str]:
    lat, lon = offset_deg(0.4, 150.0)
    fields = {"lat": str(lat), "lon": str(lon), "heading": "0", "timestamp": "1000", **changes}
    return {k: v for k, v in fields.items() if v is not None}


def _raw(c: httpx.Client, image: bytes, fields: dict[str, str], ctype: str = "image/jpeg"):
    return c.post(
        "/localize", params=fields, content=image, headers={**_KEY, "content-type": ctype}
    )


def _form(c: httpx.Client, image: bytes | None, fields: dict[str, str]):
    files = {"image": ("frame.jpg", image, "image/jpeg")} if image is not None else None
    return c.post("/localize", data=fields, files=files, headers=_KEY)


def test_serve__image_body_gets_the_multipart_answer(live_server, jpeg_bytes):
    _, base, _ = live_server
    with httpx.Client(base_url=base, timeout=30) as c:
        form, raw = _form(c, jpeg_bytes, _fix()), _raw(c, jpeg_bytes, _fix())
        assert form.status_code == raw.status_code == 200, raw.text
        a, b = form.json(), raw.json()
        assert {k: v for k, v in a.items() if k != "timing_ms"} == {
            k: v for k, v in b.items() if k != "timing_ms"
        }
        # the server's protocol stamped the first byte: the head stage is there
        assert raw.headers["server-timing"].startswith("head;dur=")
        # the token of a multipart answer, in the query of the next frame
        nxt = _raw(c, jpeg_bytes, _fix(timestamp="1000.5", track=a["track"]))
        assert nxt.status_code == 200 and not any("track" in w for w in nxt.json()["warnings"])


@pytest.mark.parametrize(
    ("case", "changes", "ctype", "image", "status", "code"),
    [
        ("missing lat", {"lat": None}, "image/jpeg", "jpeg", 422, "invalid_input"),
        ("missing lon", {"lon": None}, "image/jpeg", "jpeg", 422, "invalid_input"),
        ("bad query value", {"heading": "east"}, "image/jpeg", "jpeg", 422, "invalid_input"),
        ("wrong content type", {}, "image/gif", "jpeg", 415, "unsupported_media_type"),
        ("empty body", {}, "image/jpeg", b"", 415, "unsupported_media_type"),
    ],
)
def test_serve__image_body_errors(
    live_server, jpeg_bytes, case, changes, ctype, image, status, code
):
    _, base, _ = live_server
    image = jpeg_bytes if image == "jpeg" else image
    with httpx.Client(base_url=base, timeout=30) as c:
        r = _raw(c, image, _fix(**changes), ctype)
    assert r.status_code == status, (case, r.text)
    assert r.json()["error"]["code"] == code


def test_serve__image_body_over_the_limit_is_413_before_it_is_sent(live_server):
    """A declared length over LANENAV_MAX_BODY_BYTES (10 MiB): answered from the head."""
    port, _, _ = live_server
    query = "&".join(f"{k}={v}" for k, v in _fix().items())
    head = (
        f"POST /localize?{query} HTTP/1.1\r\nHost: x\r\nX-API-Key: live-key\r\n"
        f"Content-Type: image/jpeg\r\nContent-Length: {11 * 1024 * 1024}\r\n\r\n"
    ).encode()
    closed_after_s, answer = _exchange(port, head + b"\xff\xd8\xff", wait_s=5.0)
    status, _, rest = answer.partition(b"\r\n")
    assert status.startswith(b"HTTP/1.1 413"), answer[:300]
    headers, _, body = rest.partition(b"\r\n\r\n")
    assert json.loads(body)["error"]["code"] == "payload_too_large"
    # the body it refused is not read: the connection is closed at once, not kept waiting
    # for bytes that would only be discarded (it used to be held until the read deadline
    # answered a second time, 408)
    assert b"connection: close" in headers.lower() and closed_after_s is not None


def test_serve__the_longest_track_token_fits_in_the_query(live_server, jpeg_bytes):
    """A token of up to MAX_TOKEN_CHARS fits in the request head (h11's 16 KiB would not):
    a malformed one is ignored with a warning, as in a form, never a 400."""
    from service.track_token import MAX_TOKEN_CHARS

    _, base, _ = live_server
    with httpx.Client(base_url=base, timeout=30) as c:
        r = _raw(c, jpeg_bytes, _fix(track="t3." + "A" * (MAX_TOKEN_CHARS - 3)))
    assert r.status_code == 200, r.text[:300]
    assert any("track token ignored" in w for w in r.json()["warnings"])


def test_serve__the_position_in_the_query_never_reaches_the_log(live_server, jpeg_bytes):
    _, base, log_path = live_server
    fields = _fix(lat="49.0012345678")
    with httpx.Client(base_url=base, timeout=30) as c:
        assert _raw(c, jpeg_bytes, fields).status_code == 200
    deadline = time.monotonic() + 5
    while "lat=REDACTED" not in log_path.read_text() and time.monotonic() < deadline:
        time.sleep(0.1)
    text = log_path.read_text()
    assert "lat=REDACTED" in text and "lon=REDACTED" in text, text[-2000:]
    assert "49.0012345678" not in text and fields["lon"] not in text


def test_serve__a_head_over_the_limit_gets_the_400_envelope(live_server):
    from service.http.server import MAX_HEAD_BYTES

    # h11 applies the bound to a head still incomplete after a read (asyncio reads up to
    # 256 KiB at once): a head longer than one read is one that cannot be complete
    port, _, _ = live_server
    long = "A" * max(MAX_HEAD_BYTES, 300_000)
    head = f"POST /localize?track={long} HTTP/1.1\r\nHost: x\r\n\r\n".encode()
    _, answer = _exchange(port, head, wait_s=5.0)
    status, _, rest = answer.partition(b"\r\n")
    assert status.startswith(b"HTTP/1.1 400"), answer[:300]
    assert json.loads(rest.partition(b"\r\n\r\n")[2])["error"]["code"] == "bad_request"
