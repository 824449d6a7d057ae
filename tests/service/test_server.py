"""``lanenav serve`` as a real uvicorn process on 127.0.0.1, and its start-up failures."""

from __future__ import annotations

import os
import socket
import subprocess
import sys
import time
from pathlib import Path

import httpx
import pytest

from tests.service.conftest import offset_deg

ROOT = Path(__file__).resolve().parents[2]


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
        deadline = time.monotonic() + 40
        while True:
            if proc.poll() is not None:
                pytest.fail(f"server exited early: {proc.stderr.read()}")
            try:
                if httpx.get(f"{base}/readyz", timeout=1).status_code == 200:
                    break
            except httpx.TransportError:
                pass
            if time.monotonic() > deadline:
                pytest.fail("server not ready within 40 s")
            time.sleep(0.2)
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
        proc.terminate()
        try:
            proc.wait(15)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(5)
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
