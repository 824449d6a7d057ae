"""``lanenav bench service``: HTTP latency and throughput against a local server.

Starts ``lanenav serve`` on 127.0.0.1 (a real uvicorn process), sends real multipart
``POST /localize`` requests from 1, 4 and 16 concurrent clients (a bounded count each),
and prints p50/p95/p99 latency, requests per second and errors, beside the direct
``predictor.predict`` time measured in this process on the same frame. The overhead of
HTTP + decode + map at concurrency 1 is ``p50(HTTP) - p50(predict)``, given as a share
of the model time.
"""

from __future__ import annotations

import argparse
import os
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--weights",
        type=Path,
        default=None,
        help="checkpoint (default: trained default, else random-init lite)",
    )
    parser.add_argument(
        "--map", type=Path, default=None, help="HD map (default mapmatch/data/demo_city.osm)"
    )
    parser.add_argument(
        "--image",
        type=Path,
        default=None,
        help="JPEG/PNG frame (default: a synthetic 1280x720 JPEG)",
    )
    parser.add_argument(
        "--lat", type=float, default=None, help="fix latitude (default: centre of the map)"
    )
    parser.add_argument(
        "--lon", type=float, default=None, help="fix longitude (default: centre of the map)"
    )
    parser.add_argument("--requests", type=int, default=200, help="requests per concurrency level")
    parser.add_argument(
        "--concurrency", default="1,4,16", help="comma-separated numbers of concurrent clients"
    )
    parser.add_argument(
        "--workers", type=int, default=None, help="server inference threads (default: one per core)"
    )
    parser.add_argument(
        "--config",
        choices=("lite", "paper"),
        default="lite",
        help="network of the random-init checkpoint used when no trained weights exist",
    )
    parser.add_argument(
        "--predict-runs", type=int, default=50, help="timed direct predictor calls (no HTTP)"
    )


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _pct(values: list[float], q: float) -> float:
    import numpy as np

    return float(np.percentile(np.asarray(values), q)) if values else float("nan")


def _synthetic_jpeg() -> bytes:
    import cv2
    import numpy as np

    w, h = 1280, 720
    rng = np.random.default_rng(0)
    img = np.full((h, w, 3), 90, np.uint8)
    img[: h // 2] = (200, 170, 120)
    for x0 in (0.1, 0.37, 0.63, 0.9):
        cv2.line(img, (int(x0 * w), h - 1), (w // 2, h // 2), (240, 240, 240), 6)
    img = np.clip(img.astype(int) + rng.integers(-12, 12, img.shape), 0, 255).astype(np.uint8)
    ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, 90])
    assert ok
    return buf.tobytes()


async def _load(base: str, n: int, conc: int, image: bytes, fields: dict[str, str]):
    import asyncio

    import httpx

    latencies: list[float] = []
    stages: list[dict[str, float]] = []
    errors = 0
    remaining = n
    limits = httpx.Limits(max_connections=conc, max_keepalive_connections=conc)
    async with httpx.AsyncClient(base_url=base, timeout=60, limits=limits) as client:

        async def worker() -> None:
            nonlocal remaining, errors
            while remaining > 0:
                remaining -= 1
                t0 = time.perf_counter()
                try:
                    r = await client.post(
                        "/localize",
                        data=fields,
                        files={"image": ("frame.jpg", image, "image/jpeg")},
                    )
                    ok = r.status_code == 200
                except httpx.HTTPError:
                    ok = False
                    r = None
                latencies.append((time.perf_counter() - t0) * 1e3)
                if ok:
                    stages.append(r.json()["timing_ms"])
                else:
                    errors += 1

        t_start = time.perf_counter()
        await asyncio.gather(*(worker() for _ in range(conc)))
        wall = time.perf_counter() - t_start
    return latencies, stages, errors, wall


def run(args: argparse.Namespace) -> int:
    import asyncio

    import cv2
    import httpx
    import numpy as np
    import torch

    from mapmatch import HDMap, MapMatchError
    from model import EgoLaneNet, EgoLanePredictor, ModelConfig, ModelError, decode_image
    from model.checkpoint import save_checkpoint
    from model.predictor import DEFAULT_WEIGHTS
    from service.settings import DEFAULT_MAP_PATH, default_workers

    map_path = args.map or DEFAULT_MAP_PATH
    try:
        hdmap = HDMap.load(map_path)
    except (MapMatchError, OSError) as e:
        print(f"lanenav bench service: cannot load the map: {e}", file=sys.stderr)
        return 2
    tmp = tempfile.TemporaryDirectory(prefix="lanenav-bench-")
    weights = args.weights
    note = ""
    if weights is None:
        try:
            EgoLanePredictor.from_pretrained(None)
            weights = DEFAULT_WEIGHTS
        except ModelError:
            torch.manual_seed(0)
            cfg = ModelConfig.lite() if args.config == "lite" else ModelConfig.paper()
            weights = save_checkpoint(
                Path(tmp.name) / "random_lite.pt",
                EgoLaneNet(cfg).eval(),
                cfg,
                {"name": f"egolanenet-{args.config}", "version": "random-init"},
            )
            note = f" (no trained weights: random-init ModelConfig.{args.config}(), timing only)"
    workers = args.workers or default_workers()
    threads = max(1, torch.get_num_threads() // workers)
    torch.set_num_threads(threads)
    try:
        predictor = EgoLanePredictor.from_pretrained(weights, intra_op_threads=threads)
    except (ModelError, OSError) as e:
        print(f"lanenav bench service: cannot load the weights: {e}", file=sys.stderr)
        return 2

    image = args.image.read_bytes() if args.image else _synthetic_jpeg()
    min_lon, min_lat, max_lon, max_lat = hdmap.bounds_deg
    lat = args.lat if args.lat is not None else None
    lon = args.lon if args.lon is not None else None
    if lat is None or lon is None:
        # centre of some lane, so that every request matches a road
        lane_id = hdmap.lane_ids[0]
        c = hdmap.lane_geometry(lane_id).centerline_m
        x, y = c[len(c) // 2]
        lat, lon = hdmap.to_wgs84(float(x), float(y))
    fields = {"lat": repr(lat), "lon": repr(lon)}

    # direct predict on the decoded frame, in this process, before the server loads
    frame = decode_image(
        image, min_size_wh=(predictor.config.input_width, predictor.config.input_height)
    )
    for _ in range(5):
        predictor.predict(frame)
    direct = []
    for _ in range(args.predict_runs):
        t0 = time.perf_counter()
        predictor.predict(frame)
        direct.append((time.perf_counter() - t0) * 1e3)
    t0 = time.perf_counter()
    for _ in range(20):
        decode_image(
            image, min_size_wh=(predictor.config.input_width, predictor.config.input_height)
        )
    decode_ms = (time.perf_counter() - t0) / 20 * 1e3
    del predictor

    port = _free_port()
    base = f"http://127.0.0.1:{port}"
    env = {**os.environ, "LANENAV_QUEUE_SIZE": "64", "LANENAV_SECRET": "bench-secret-0123456789"}
    cmd = [sys.executable, "-m", "service.cli", "serve", "--port", str(port), "--map", str(map_path),
           "--weights", str(weights), "--workers", str(workers)]  # fmt: skip
    proc = subprocess.Popen(
        cmd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True
    )
    try:
        deadline = time.monotonic() + 60
        while True:
            if proc.poll() is not None:
                print(
                    f"lanenav bench service: server exited: {proc.stderr.read().strip()[-300:]}",
                    file=sys.stderr,
                )
                return 2
            try:
                if httpx.get(f"{base}/readyz", timeout=1).status_code == 200:
                    break
            except httpx.TransportError:
                pass
            if time.monotonic() > deadline:
                print("lanenav bench service: server not ready in 60 s", file=sys.stderr)
                return 2
            time.sleep(0.2)
        asyncio.run(_load(base, 10, 1, image, fields))  # warm-up
        levels = [int(c) for c in args.concurrency.split(",") if c.strip()]
        h, w = cv2.imdecode(np.frombuffer(image, np.uint8), cv2.IMREAD_REDUCED_GRAYSCALE_8).shape
        print(f"lanenav bench service: map {hdmap.name}, frame {len(image)} B JPEG, "
              f"{workers} inference workers x {threads} torch threads, {os.cpu_count()} CPUs{note}")  # fmt: skip
        p50_direct = _pct(direct, 50)
        print(f"direct predict (in process): p50 {p50_direct:.1f} ms, p95 {_pct(direct, 95):.1f} ms; "
              f"decode {decode_ms:.1f} ms")  # fmt: skip
        print(f"{'clients':>7} {'requests':>8} {'p50 ms':>8} {'p95 ms':>8} {'p99 ms':>8} "
              f"{'req/s':>7} {'errors':>6} {'srv model':>9} {'srv decode':>10} {'srv map':>7}")  # fmt: skip
        first_p50 = None
        for conc in levels:
            lat_ms, stages, errs, wall = asyncio.run(
                _load(base, args.requests, conc, image, fields)
            )
            med = {k: _pct([s[k] for s in stages], 50) for k in ("model", "decode", "map", "total")}
            p50 = _pct(lat_ms, 50)
            if first_p50 is None:
                first_p50 = (p50, med)
            print(f"{conc:>7} {len(lat_ms):>8} {p50:>8.1f} {_pct(lat_ms, 95):>8.1f} "
                  f"{_pct(lat_ms, 99):>8.1f} {len(lat_ms) / wall:>7.1f} {errs:>6} "
                  f"{med['model']:>9.1f} {med['decode']:>10.1f} {med['map']:>7.2f}")  # fmt: skip
        if first_p50 is not None:
            p50, med = first_p50
            over = p50 - p50_direct
            print(f"overhead at concurrency {levels[0]} (HTTP + decode + map): p50 {p50:.1f} ms - "
                  f"direct predict {p50_direct:.1f} ms = {over:.1f} ms = "
                  f"{100 * over / p50_direct:.0f} % of the model time "
                  f"(server-side: decode {med['decode']:.1f} ms, map {med['map']:.2f} ms, "
                  f"HTTP+multipart {p50 - med['total']:.1f} ms)")  # fmt: skip
            # same run, same process: immune to noise between direct and server timings
            srv = p50 - med["model"]
            print(
                f"overhead vs the server's own model stage: p50 {p50:.1f} ms - model "
                f"{med['model']:.1f} ms = {srv:.1f} ms = {100 * srv / med['model']:.0f} % of it"
            )
    finally:
        proc.terminate()
        try:
            proc.wait(15)
        except subprocess.TimeoutExpired:
            proc.kill()
        tmp.cleanup()
    return 0
