"""``lanenav bench service``: the HTTP service against the direct call, and its scaling.

1. **The ratio.** ``lanenav serve`` (one process, a real uvicorn on 127.0.0.1) is sent
   real multipart ``POST /localize`` requests by one keep-alive client, in blocks that
   alternate with blocks of the direct call in this process on the same frame (decode +
   predict, the two stages the issue compares), so both see the same load on a shared
   machine. Printed: HTTP p50 / direct p50 (target <= 1.15), and where the difference
   goes (the server's own decode, model and map stages from ``timing_ms``; the rest is
   HTTP, multipart and the event loop).
2. **The table.** For each process count (``--processes``, ``lanenav serve --workers``)
   and each client count (``--concurrency``): throughput of answered requests, p50/p95
   latency of the 200s, and the share of 503 (overload: the queue, ``--queue-size``,
   is full; 503 answers do not enter the latency columns).

The clients are raw keep-alive sockets with the request bytes built once (an HTTP
library would spend more of the 2 shared cores than the server does per request).
"""

from __future__ import annotations

import argparse
import json
import os
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from service.commands.args import add_weights
from service.commands.errors import CommandError

BOUNDARY = "lanenav-bench-boundary-7f3a"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_weights(parser, onnx=True)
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
        "--backend",
        choices=("torch", "onnx"),
        default=None,
        help="inference runtime of the server (default: the service's, LANENAV_BACKEND or onnx)",
    )
    parser.add_argument("--requests", type=int, default=100, help="requests per table cell")
    parser.add_argument("--concurrency", default="1,4,16", help="comma-separated client counts")
    parser.add_argument("--processes", default="1,2", help="comma-separated server process counts")
    parser.add_argument(
        "--queue-size", type=int, default=8, help="server queue per process (LANENAV_QUEUE_SIZE)"
    )
    parser.add_argument(
        "--ratio-blocks", type=int, default=6, help="alternating blocks of HTTP and direct calls"
    )
    parser.add_argument("--block", type=int, default=20, help="calls per ratio block")
    parser.add_argument("--json", action="store_true", help="also print the results as JSON")
    parser.add_argument(
        "--thread-probe",
        action="store_true",
        help="only the torch threading probe: the same model on the main thread, on an "
        "executor thread after the main thread ran it, and on an executor thread alone "
        "(fresh process each; see service/inference.py)",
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


def build_request(port: int, fields: dict[str, str], image: bytes) -> bytes:
    """One complete ``POST /localize`` (multipart, keep-alive) as bytes."""
    parts = [
        f'--{BOUNDARY}\r\nContent-Disposition: form-data; name="{k}"\r\n\r\n{v}\r\n'.encode()
        for k, v in fields.items()
    ]
    parts.append(
        f'--{BOUNDARY}\r\nContent-Disposition: form-data; name="image"; filename="f.jpg"\r\n'
        "Content-Type: image/jpeg\r\n\r\n".encode()
        + image
        + b"\r\n"
    )
    parts.append(f"--{BOUNDARY}--\r\n".encode())
    body = b"".join(parts)
    head = (
        f"POST /localize HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\n"
        f"Content-Type: multipart/form-data; boundary={BOUNDARY}\r\n"
        f"Content-Length: {len(body)}\r\n\r\n"
    )
    return head.encode() + body


async def _exchange(reader, writer, request: bytes) -> tuple[int, bytes]:
    writer.write(request)
    head = await reader.readuntil(b"\r\n\r\n")
    lines = head.split(b"\r\n")
    status = int(lines[0].split()[1])
    length = 0
    for line in lines[1:]:
        if line[:15].lower() == b"content-length:":
            length = int(line[15:])
    return status, await reader.readexactly(length)


async def _load(port: int, request: bytes, n: int, conc: int) -> dict:
    """``n`` requests from ``conc`` keep-alive clients: latencies of the 200s, 503 count."""
    import asyncio

    latencies: list[float] = []
    stages: list[dict[str, float]] = []
    counts = {"ok": 0, "overloaded": 0, "other": 0}
    remaining = n

    async def client() -> None:
        nonlocal remaining
        reader, writer = await asyncio.open_connection("127.0.0.1", port)
        try:
            while remaining > 0:
                remaining -= 1
                t0 = time.perf_counter()
                status, body = await _exchange(reader, writer, request)
                ms = (time.perf_counter() - t0) * 1e3
                if status == 200:
                    counts["ok"] += 1
                    latencies.append(ms)
                    stages.append(json.loads(body)["timing_ms"])
                elif status == 503:
                    counts["overloaded"] += 1
                    await asyncio.sleep(0.001)  # a real client would honour Retry-After
                else:
                    counts["other"] += 1
        finally:
            writer.close()

    t0 = time.perf_counter()
    await asyncio.gather(*(client() for _ in range(conc)))
    wall = time.perf_counter() - t0
    return {"latencies": latencies, "stages": stages, "counts": counts, "wall_s": wall}


def _start_server(port: int, processes: int, args, map_path: Path, weights: Path | None):
    import httpx

    env = {
        **os.environ,
        "LANENAV_QUEUE_SIZE": str(args.queue_size),
        "LANENAV_SECRET": "bench-secret-0123456789abcdef",
    }
    cmd = [sys.executable, "-m", "service.cli", "serve", "--port", str(port),
           "--map", str(map_path), "--workers", str(processes)]  # fmt: skip
    if weights is not None:
        cmd += ["--weights", str(weights)]
    if args.backend:
        cmd += ["--backend", args.backend]
    proc = subprocess.Popen(
        cmd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True
    )
    deadline = time.monotonic() + 120
    while True:
        if proc.poll() is not None:
            raise RuntimeError(f"server exited: {proc.stderr.read().strip()[-300:]}")
        try:
            if httpx.get(f"http://127.0.0.1:{port}/readyz", timeout=1).status_code == 200:
                return proc
        except httpx.TransportError:
            pass
        if time.monotonic() > deadline:
            proc.kill()
            raise RuntimeError("server not ready in 120 s")
        time.sleep(0.3)


def _stop(proc) -> None:
    proc.terminate()
    try:
        proc.wait(20)
    except subprocess.TimeoutExpired:
        proc.kill()


# One fresh process per case: libgomp's spin policy depends on how many OpenMP threads
# the whole process holds, so the cases must not share a process.
_PROBE = """
import os, sys, time
from concurrent.futures import ThreadPoolExecutor
import numpy as np, torch
case, threads = sys.argv[1], int(sys.argv[2])
torch.set_num_threads(1 if case == "executor alone" else threads)
from model import EgoLanePredictor
p = EgoLanePredictor.from_pretrained(backend="torch")  # loaded on the main thread
x = np.random.default_rng(0).random((1, 3, p.config.input_height, p.config.input_width),
                                    dtype=np.float32)
def bench(set_threads=False, n=40):
    if set_threads:
        torch.set_num_threads(threads)
    for _ in range(5):
        p.run_raw(x)
    wall, c0 = [], time.process_time()
    for _ in range(n):
        t0 = time.perf_counter(); p.run_raw(x); wall.append((time.perf_counter() - t0) * 1e3)
    return float(np.median(wall)), (time.process_time() - c0) / n * 1e3
ex = ThreadPoolExecutor(1)
if case == "main thread":
    r = bench()
elif case == "executor after main":
    bench()
    r = ex.submit(bench).result()
else:
    r = ex.submit(bench, True).result()
print(f"{r[0]:.2f} {r[1]:.2f} {len(os.listdir('/proc/self/task'))}")
"""


def _thread_probe(threads: int) -> int:
    print(f"torch threading probe: shipped weights, backend torch, run_raw on one "
          f"batch-1 input, {threads} torch threads, median of 40 calls; load average "
          f"{os.getloadavg()[0]:.1f}")  # fmt: skip
    print(f"{'case':>22} {'wall ms':>8} {'CPU ms/call':>11} {'OS threads':>10}")
    for case in ("main thread", "executor after main", "executor alone"):
        out = subprocess.run([sys.executable, "-c", _PROBE, case, str(threads)],
                             capture_output=True, text=True, timeout=300)  # fmt: skip
        if out.returncode != 0:
            raise CommandError(f"probe failed: {out.stderr[-300:]}")
        wall, cpu, tasks = out.stdout.split()
        print(f"{case:>22} {float(wall):>8.2f} {float(cpu):>11.2f} {tasks:>10}")
    return 0


def run(args: argparse.Namespace) -> int:
    import asyncio

    from service.settings import available_cores

    if args.thread_probe:
        return _thread_probe(available_cores())

    from mapmatch import HDMap, MapMatchError
    from model import ModelError
    from model.preprocess import decode_image_scaled
    from service.inference import load_predictor, warm_up
    from service.settings import DEFAULT_MAP_PATH, Settings

    map_path = args.map or DEFAULT_MAP_PATH
    try:
        hdmap = HDMap.load(map_path)
    except (MapMatchError, OSError) as e:
        raise CommandError(f"cannot load the map: {e}") from e
    overrides = {"weights_path": args.weights, "backend": args.backend}
    settings = Settings(**{k: v for k, v in overrides.items() if v is not None})
    try:
        predictor = load_predictor(settings)  # the direct call: this thread, all cores
    except (ModelError, OSError, ValueError) as e:
        raise CommandError(f"cannot load the weights: {e}") from e
    warm_up(predictor, runs=5)
    image = args.image.read_bytes() if args.image else _synthetic_jpeg()
    lane = hdmap.lane_geometry(hdmap.lane_ids[0]).centerline_m  # every request on a road
    x, y = lane[len(lane) // 2]
    lat, lon = hdmap.to_wgs84(float(x), float(y))
    fields = {"lat": repr(lat), "lon": repr(lon)}
    cfg = predictor.config
    min_wh = (cfg.input_width, cfg.input_height)

    def direct_once() -> float:
        t0 = time.perf_counter()
        frame, size_wh = decode_image_scaled(image, min_wh)
        predictor.predict(frame, size_wh)
        return (time.perf_counter() - t0) * 1e3

    levels = [int(c) for c in args.concurrency.split(",") if c.strip()]
    process_counts = [int(p) for p in args.processes.split(",") if p.strip()]
    cores = available_cores()
    print(
        f"lanenav bench service: map {hdmap.name}, frame {len(image)} B, backend "
        f"{predictor.backend}, model {predictor.name} {predictor.version}, {cores} cores, "
        f"load average {os.getloadavg()[0]:.1f}"
    )
    results: dict = {"cores": cores, "backend": predictor.backend, "table": []}
    with tempfile.TemporaryDirectory(prefix="lanenav-bench-"):
        for processes in process_counts:
            port = _free_port()
            try:
                proc = _start_server(port, processes, args, map_path, args.weights)
            except RuntimeError as e:
                raise CommandError(str(e)) from e
            request = build_request(port, fields, image)
            try:
                asyncio.run(_load(port, request, 2 * processes * 5, processes))  # warm-up
                if processes == 1:
                    results["ratio"] = _ratio(args, port, request, direct_once)
                    _print_ratio(results["ratio"])
                for conc in levels:
                    r = asyncio.run(_load(port, request, args.requests, conc))
                    results["table"].append(_cell(processes, conc, r))
            finally:
                _stop(proc)
    _print_table(results["table"], cores, args.queue_size)
    if args.json:
        print(json.dumps(results, indent=2))
    return 0


def _ratio(args, port: int, request: bytes, direct_once) -> dict:
    """Alternating blocks: HTTP at concurrency 1, then the direct call, ``ratio_blocks``
    times; medians over all blocks."""
    import asyncio

    http, direct, stages = [], [], []
    for _ in range(args.ratio_blocks):
        r = asyncio.run(_load(port, request, args.block, 1))
        http += r["latencies"]
        stages += r["stages"]
        direct += [direct_once() for _ in range(args.block)]
    med = {k: _pct([s[k] for s in stages], 50) for k in ("decode", "model", "map", "total")}
    p50_http, p50_direct = _pct(http, 50), _pct(direct, 50)
    return {
        "http_p50_ms": p50_http,
        "direct_p50_ms": p50_direct,
        "ratio": p50_http / p50_direct,
        "server_stage_p50_ms": med,
        "calls": len(http),
    }


def _print_ratio(r: dict) -> None:
    m = r["server_stage_p50_ms"]
    print(
        f"concurrency 1, keep-alive, {r['calls']} calls each, alternating blocks:\n"
        f"  HTTP p50 {r['http_p50_ms']:.2f} ms / direct decode+predict p50 "
        f"{r['direct_p50_ms']:.2f} ms = {r['ratio']:.3f} (target <= 1.15)\n"
        f"  server stages p50: decode {m['decode']:.2f}, model {m['model']:.2f}, map "
        f"{m['map']:.2f}, total {m['total']:.2f} ms; HTTP + multipart + event loop "
        f"{r['http_p50_ms'] - m['total']:.2f} ms"
    )


def _cell(processes: int, conc: int, r: dict) -> dict:
    c = r["counts"]
    n = c["ok"] + c["overloaded"] + c["other"]
    return {
        "processes": processes,
        "clients": conc,
        "requests": n,
        "answered_per_s": c["ok"] / r["wall_s"],
        "p50_ms": _pct(r["latencies"], 50),
        "p95_ms": _pct(r["latencies"], 95),
        "share_503": c["overloaded"] / n if n else 0.0,
        "other_errors": c["other"],
        "server_model_p50_ms": _pct([s["model"] for s in r["stages"]], 50),
    }


def _print_table(table: list[dict], cores: int, queue: int) -> None:
    print(
        f"\nqueue {queue} per process, {cores} cores shared by the server processes and the clients"
    )
    print(f"{'processes':>9} {'clients':>7} {'requests':>8} {'200/s':>7} {'p50 ms':>8} "
          f"{'p95 ms':>8} {'503 share':>9} {'other':>5} {'srv model':>9}")  # fmt: skip
    for t in table:
        print(f"{t['processes']:>9} {t['clients']:>7} {t['requests']:>8} {t['answered_per_s']:>7.1f} "
              f"{t['p50_ms']:>8.1f} {t['p95_ms']:>8.1f} {100 * t['share_503']:>8.1f}% "
              f"{t['other_errors']:>5} {t['server_model_p50_ms']:>9.1f}")  # fmt: skip
