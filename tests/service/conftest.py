"""Fixtures for the service tests: a random-init checkpoint, a tiny Lanelet2 map, frames.

Everything is real: the checkpoint is a random-init ``EgoLaneNet(ModelConfig.lite())``
written with ``model.checkpoint.save_checkpoint``, the map a 3-lane one-way road written
as Lanelet2 OSM and loaded with ``HDMap.load``, the frames real JPEG/PNG from OpenCV.
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from pathlib import Path

import cv2
import numpy as np
import pytest

# Road of the test map: starts here and runs due north.
LAT0, LON0 = 49.0, 8.4
LANES = 3
LANE_W_M = 3.5
LENGTH_M = 400.0
_M_PER_DEG_LAT = 111_320.0


def offset_deg(east_m: float, north_m: float) -> tuple[float, float]:
    """(lat, lon) of a point ``east_m``/``north_m`` from the road start (small-area approx)."""
    lat = LAT0 + north_m / _M_PER_DEG_LAT
    lon = LON0 + east_m / (_M_PER_DEG_LAT * math.cos(math.radians(LAT0)))
    return lat, lon


def lane_center_east_m(lane_from_left: int) -> float:
    """East offset of a lane's centerline; travel is north, so the left lane is westmost."""
    return -LANES * LANE_W_M / 2 + (lane_from_left + 0.5) * LANE_W_M


def write_road_osm(path: Path) -> Path:
    """A one-way road of ``LANES`` lanes heading north, as a Lanelet2 OSM file."""
    nodes: list[str] = []
    ways: list[str] = []
    node_id = 1
    stations = np.linspace(0.0, LENGTH_M, 9)
    for b in range(LANES + 1):
        east = -LANES * LANE_W_M / 2 + b * LANE_W_M
        refs = []
        for s in stations:
            lat, lon = offset_deg(east, float(s))
            nodes.append(f'  <node id="{node_id}" visible="true" lat="{lat:.9f}" lon="{lon:.9f}"/>')
            refs.append(node_id)
            node_id += 1
        subtype = "solid" if b in (0, LANES) else "dashed"
        nd = "".join(f'<nd ref="{r}"/>' for r in refs)
        ways.append(
            f'  <way id="{1000 + b}" visible="true">{nd}'
            f'<tag k="type" v="line_thin"/><tag k="subtype" v="{subtype}"/></way>'
        )
    rels = []
    for k in range(LANES):
        rels.append(
            f'  <relation id="{2000 + k}" visible="true">'
            f'<member type="way" ref="{1000 + k}" role="left"/>'
            f'<member type="way" ref="{1000 + k + 1}" role="right"/>'
            '<tag k="type" v="lanelet"/><tag k="subtype" v="road"/>'
            '<tag k="location" v="urban"/><tag k="one_way" v="yes"/></relation>'
        )
    text = "\n".join(
        ['<?xml version="1.0" encoding="UTF-8"?>', '<osm version="0.6" generator="test">']
        + nodes
        + ways
        + rels
        + ["</osm>", ""]
    )
    path.write_text(text, encoding="utf-8")
    return path


def road_frame(seed: int = 0, size_wh: tuple[int, int] = (480, 320)) -> np.ndarray:
    """A road-like BGR frame: grey asphalt, sky, three lane lines converging."""
    w, h = size_wh
    rng = np.random.default_rng(seed)
    img = np.full((h, w, 3), 90, np.uint8)
    img[: h // 2] = (200, 170, 120)
    for x0 in (0.15, 0.5, 0.85):
        cv2.line(img, (int(x0 * w), h - 1), (w // 2, h // 2), (240, 240, 240), 3)
    noise = rng.integers(-10, 10, img.shape)
    return np.clip(img.astype(int) + noise, 0, 255).astype(np.uint8)


def encode(img: np.ndarray, ext: str = ".jpg") -> bytes:
    ok, buf = cv2.imencode(ext, img)
    assert ok
    return buf.tobytes()


@pytest.fixture(scope="session")
def checkpoint_path(tmp_path_factory: pytest.TempPathFactory) -> Path:
    import torch

    from model import EgoLaneNet, ModelConfig
    from model.checkpoint import save_checkpoint

    torch.manual_seed(0)
    cfg = ModelConfig.lite()
    net = EgoLaneNet(cfg).eval()
    path = tmp_path_factory.mktemp("weights") / "random_lite.pt"
    save_checkpoint(path, net, cfg, {"name": "egolanenet-test", "version": "random-0"})
    return path


@pytest.fixture(scope="session")
def map_path(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return write_road_osm(tmp_path_factory.mktemp("map") / "road3.osm")


@pytest.fixture(scope="session")
def predictor(checkpoint_path: Path):
    import torch

    from model import EgoLanePredictor

    torch.set_num_threads(1)
    return EgoLanePredictor.from_pretrained(checkpoint_path)


@pytest.fixture(scope="session")
def hdmap(map_path: Path):
    from mapmatch import HDMap

    return HDMap.load(map_path)


@pytest.fixture(scope="session")
def jpeg_bytes() -> bytes:
    return encode(road_frame(0), ".jpg")


@pytest.fixture(scope="session")
def png_bytes() -> bytes:
    return encode(road_frame(1), ".png")


def make_client(predictor, hdmap, **settings_kw):
    """A TestClient (httpx underneath) with the lifespan run; use as a context manager."""
    from fastapi.testclient import TestClient

    from service.http.app import create_app
    from service.settings import Settings

    # a generous deadline: the shared test machine can stall a request for many seconds
    kw = {"model_threads": 1, "queue_size": 4, "request_timeout_s": 120.0,
          "secret": "test-secret-of-enough-length"}  # fmt: skip
    kw.update(settings_kw)
    app = create_app(Settings(**kw), predictor=predictor, hdmap=hdmap)
    return TestClient(app, raise_server_exceptions=False)


@pytest.fixture()
def client(predictor, hdmap) -> Iterator:
    with make_client(predictor, hdmap) as c:
        yield c


def wait_ready(proc, base: str, within_s: float = 60) -> None:
    """Wait until the ``lanenav serve`` process ``proc`` answers ``/readyz`` at ``base``;
    fail the test with its output if it exits first or is not ready in ``within_s``."""
    import time

    import httpx

    deadline = time.monotonic() + within_s
    while True:
        if proc.poll() is not None:
            out = proc.stderr if proc.stderr is not None else proc.stdout
            pytest.fail(f"server exited early: {out.read() if out is not None else ''}")
        try:
            if httpx.get(f"{base}/readyz", timeout=1).status_code == 200:
                return
        except httpx.TransportError:
            pass
        if time.monotonic() > deadline:
            pytest.fail(f"server not ready within {within_s} s")
        time.sleep(0.2)


def stop_server(proc, within_s: float = 20) -> None:
    """Terminate a ``lanenav serve`` process; kill it if it has not exited in ``within_s``."""
    import subprocess

    proc.terminate()
    try:
        proc.wait(within_s)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait(5)
