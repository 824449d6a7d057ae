"""``lanenav bench service``: the HTTP service against the direct call, and its scaling.

Both kinds of ``POST /localize`` are measured: the multipart form and the multipart-free
request (the frame as an ``image/jpeg`` body, the fix in the query).

1. **The ratio.** ``lanenav serve`` (one process, a real uvicorn on 127.0.0.1) is sent
   real ``POST /localize`` requests by one keep-alive client, in blocks of each kind that
   alternate with blocks of the direct call on the same frame (decode + predict, the two
   stages the issue compares) in a process of its own, with the server's threads, so all
   see the same load on a shared machine. Printed: HTTP p50 / direct p50 per kind (target <= 1.15).
2. **The profile** (``--profile``: the ratio and this only): where one request's time
   goes, p50 per stage and kind, from the server's own clock (the answer's ``timing_ms``
   and its ``Server-Timing`` header, ``service/http/timing.py``) and the client's.
3. **The table.** For each process count (``--processes``, ``lanenav serve --workers``)
   the throughput of as many processes calling decode + predict directly (the
   reference, ``cores / N`` threads each as in the server), then for each client count
   (``--concurrency``) and kind: throughput of answered requests and its ratio to the
   reference, p50/p95 latency of the 200s, and the share of 503 (overload: the queue,
   ``--queue-size``, is full; 503 answers do not enter the latency columns).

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

from service.commands.args import add_weights, on_off_values
from service.commands.errors import CommandError

BOUNDARY = "lanenav-bench-boundary-7f3a"
SPINNING_ENV = "LANENAV_MODEL_SPINNING"
#: How long a server may take to be ready (N model loads on a shared, busy machine).
READY_WITHIN_S = 900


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
        "--profile",
        action="store_true",
        help="only the ratio and the per-stage profile of one request (server's and "
        "client's clock), one server process",
    )
    parser.add_argument(
        "--http-variants",
        action="store_true",
        help="only the HTTP fast paths: the ratio of each request kind for uvicorn with "
        "h11 (the service's protocol, with its read deadline) or httptools (uvicorn's "
        "own, without it) on the asyncio or uvloop event loop, one server each, "
        "alternating blocks (httptools and uvloop must be installed)",
    )
    parser.add_argument(
        "--spinning",
        default=None,
        metavar="1,0",
        help="ONNX Runtime's pool threads spinning between runs (LANENAV_MODEL_SPINNING) in "
        "the servers and the direct processes: one value for the whole run or, with "
        "--profile, several (1,0): one server and one direct process per value, all their "
        "blocks alternating (default: the service's setting)",
    )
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


def build_image_request(port: int, fields: dict[str, str], image: bytes) -> bytes:
    """One complete multipart-free ``POST /localize`` (the JPEG as the body, the fields
    in the query, keep-alive) as bytes."""
    from urllib.parse import urlencode

    head = (
        f"POST /localize?{urlencode(fields)} HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\n"
        f"Content-Type: image/jpeg\r\nContent-Length: {len(image)}\r\n\r\n"
    )
    return head.encode() + image


#: The request kinds, in the order they are measured and printed.
KINDS = {"multipart": build_request, "image body": build_image_request}


def server_timing(value: bytes) -> dict[str, float]:
    """``{stage: ms}`` of a ``Server-Timing`` header value (``name;dur=ms, ...``)."""
    stages = {}
    for part in value.decode("ascii").split(","):
        name, _, dur = part.strip().partition(";dur=")
        if dur:
            stages[name] = float(dur)
    return stages


async def _exchange(reader, writer, request: bytes) -> tuple[int, dict[str, float], bytes]:
    """``(status, Server-Timing stages, body)`` of one request on a kept-alive connection."""
    writer.write(request)
    head = await reader.readuntil(b"\r\n\r\n")
    lines = head.split(b"\r\n")
    status = int(lines[0].split()[1])
    length = 0
    stages: dict[str, float] = {}
    for line in lines[1:]:
        name = line[:15].lower()
        if name == b"content-length:":
            length = int(line[15:])
        elif name == b"server-timing: ":
            stages = server_timing(line[15:])
    return status, stages, await reader.readexactly(length)


async def _load(port: int, request: bytes, n: int, conc: int) -> dict:
    """``n`` requests from ``conc`` keep-alive clients: latencies of the 200s, 503 count."""
    import asyncio

    latencies: list[float] = []
    stages: list[dict[str, float]] = []  # timing_ms and Server-Timing of each 200
    counts = {"ok": 0, "overloaded": 0, "other": 0}
    # per connection: requests it made and its latencies (the clients share the n requests,
    # so a connection a less busy server process accepted makes more of them)
    per_conn: list[list[float]] = [[] for _ in range(conc)]
    remaining = n

    async def client(k: int) -> None:
        nonlocal remaining
        reader, writer = await asyncio.open_connection("127.0.0.1", port)
        try:
            while remaining > 0:
                remaining -= 1
                t0 = time.perf_counter()
                status, header, body = await _exchange(reader, writer, request)
                ms = (time.perf_counter() - t0) * 1e3
                per_conn[k].append(ms)
                if status == 200:
                    counts["ok"] += 1
                    latencies.append(ms)
                    stages.append({**json.loads(body)["timing_ms"], **header, "client": ms})
                elif status == 503:
                    counts["overloaded"] += 1
                    await asyncio.sleep(0.001)  # a real client would honour Retry-After
                else:
                    counts["other"] += 1
        finally:
            writer.close()

    t0 = time.perf_counter()
    await asyncio.gather(*(client(k) for k in range(conc)))
    wall = time.perf_counter() - t0
    return {"latencies": latencies, "stages": stages, "counts": counts, "wall_s": wall,
            "per_connection": per_conn}  # fmt: skip


def _start_server(
    port: int, processes: int, args, map_path: Path, weights: Path | None, env_extra=None
):
    env = {
        **os.environ,
        **(env_extra or {}),
        "LANENAV_QUEUE_SIZE": str(args.queue_size),
        "LANENAV_SECRET": "bench-secret-0123456789abcdef",
    }
    cmd = [sys.executable, "-m", "service.cli", "serve", "--port", str(port),
           "--map", str(map_path), "--workers", str(processes)]  # fmt: skip
    if weights is not None:
        cmd += ["--weights", str(weights)]
    if args.backend:
        cmd += ["--backend", args.backend]
    # its own process group: --workers N children go with it when it has to be killed
    proc = subprocess.Popen(cmd, env=env, stdout=subprocess.DEVNULL, stderr=_log_file(),
                            text=True, start_new_session=True)  # fmt: skip
    _wait_ready(proc, port)
    return proc


def _log_file():
    # a file, not a pipe: nobody reads a pipe while the server logs a line per request,
    # and a full pipe would stall it
    return tempfile.TemporaryFile("w+")


def _tail(proc) -> str:
    proc.stderr.seek(0)
    return proc.stderr.read().strip()[-300:]


def _wait_ready(proc, port: int) -> None:
    import httpx

    deadline = time.monotonic() + READY_WITHIN_S
    while True:
        if proc.poll() is not None:
            raise RuntimeError(f"server exited: {_tail(proc)}")
        try:
            if httpx.get(f"http://127.0.0.1:{port}/readyz", timeout=1).status_code == 200:
                return
        except httpx.TransportError:
            pass
        if time.monotonic() > deadline:
            _kill(proc)
            raise RuntimeError(f"server not ready in {READY_WITHIN_S} s")
        time.sleep(0.3)


def _kill(proc) -> None:
    """The server and every process it started (its process group)."""
    import signal

    try:
        os.killpg(proc.pid, signal.SIGKILL)
    except ProcessLookupError:
        pass
    proc.wait()


def _stop(proc) -> None:
    proc.terminate()
    try:
        proc.wait(20)
    except subprocess.TimeoutExpired:
        _kill(proc)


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


# One server of --http-variants: built as `lanenav serve` builds its one process, run
# with the given HTTP protocol and event loop.
_VARIANT_SERVER = """
import sys, uvicorn
from mapmatch import load_map
from service.http.app import create_app
from service.http.server import configure_process, uvicorn_options
from service.inference import InferencePool, load_predictor, warm_up
from service.settings import Settings
port, map_path, weights, backend, http, loop = sys.argv[1:7]
kw = {"port": int(port), "map_path": map_path}
kw.update({k: v for k, v in (("weights_path", weights), ("backend", backend)) if v})
settings = Settings(**kw)
configure_process(settings)
pool = InferencePool(settings.queue_size, settings.retry_after_s, settings.threads_per_process())
predictor = pool.call(load_predictor, settings)
pool.call(warm_up, predictor)
app = create_app(settings, predictor=predictor, hdmap=load_map(settings.map_path), pool=pool)
options = {**uvicorn_options(settings), "loop": loop, "log_level": "warning"}
if http == "httptools":
    options["http"] = "httptools"
    del options["h11_max_incomplete_event_size"]
uvicorn.run(app, **options)
"""
#: (HTTP protocol, event loop) of --http-variants; the first is the service's default.
HTTP_VARIANTS = (("h11", "asyncio"), ("h11", "uvloop"), ("httptools", "asyncio"),
                 ("httptools", "uvloop"))  # fmt: skip


def _start_variant(port: int, http: str, loop: str, args, map_path: Path):
    env = {**os.environ, "LANENAV_SECRET": "bench-secret-0123456789abcdef"}
    argv = [sys.executable, "-c", _VARIANT_SERVER, str(port), str(map_path),
            str(args.weights or ""), args.backend or "", http, loop]  # fmt: skip
    proc = subprocess.Popen(argv, env=env, stdout=subprocess.DEVNULL, stderr=_log_file(),
                            text=True, start_new_session=True)  # fmt: skip
    try:
        _wait_ready(proc, port)
    except RuntimeError as e:
        raise CommandError(f"{http} on {loop}: {e}") from e
    return proc


def _http_variants(args, map_path: Path, fields, image: bytes, direct_once) -> int:
    """The ratio of each (protocol, loop) variant, all servers up at once, blocks of each
    variant and kind alternating with blocks of the direct call."""
    import asyncio
    import importlib.util

    missing = [m for m in ("httptools", "uvloop") if importlib.util.find_spec(m) is None]
    if missing:
        raise CommandError(f"--http-variants needs {' and '.join(missing)} installed")
    servers = {}
    try:
        for http, loop in HTTP_VARIANTS:
            port = _free_port()
            servers[(http, loop)] = (port, _start_variant(port, http, loop, args, map_path))
        requests = {
            (variant, kind): build(port, fields, image)
            for variant, (port, _) in servers.items()
            for kind, build in KINDS.items()
        }
        for (variant, _), request in requests.items():  # warm-up
            asyncio.run(_load(servers[variant][0], request, 10, 1))
        client: dict = {key: [] for key in requests}
        direct: list[float] = []
        for _ in range(args.ratio_blocks):
            for (variant, kind), request in requests.items():
                r = asyncio.run(_load(servers[variant][0], request, args.block, 1))
                client[(variant, kind)] += r["stages"]
            direct += [direct_once() for _ in range(args.block)]
    finally:
        for _, proc in servers.values():
            _stop(proc)
    p50_direct = _pct(direct, 50)
    print(f"HTTP fast paths: one server per variant, concurrency 1, "
          f"{len(direct)} calls each, alternating blocks; direct decode+predict p50 "
          f"{p50_direct:.2f} ms")  # fmt: skip
    print(
        "p50 ms; not inference = round trip - timing_ms.total; edge = head + body + parse "
        "(Server-Timing); outside = round trip - head - app"
    )
    print(f"{'protocol':>10} {'loop':>8} {'kind':>10} {'HTTP':>8} {'ratio':>6} "
          f"{'not inference':>13} {'hand-off':>8} {'edge':>6} {'respond':>7} "
          f"{'outside':>7}")  # fmt: skip
    for (variant, kind), rows in client.items():
        p50 = _pct([r["client"] for r in rows], 50)
        rest = _pct([r["client"] - r["total"] for r in rows], 50)
        handoff = _pct([r["handoff"] for r in rows], 50)
        edge = _pct([r.get("head", 0.0) + r["body"] + r["parse"] for r in rows], 50)
        respond = _pct([r["respond"] for r in rows], 50)
        outside = _pct([r["client"] - r.get("head", 0.0) - r["app"] for r in rows], 50)
        print(f"{variant[0]:>10} {variant[1]:>8} {kind:>10} {p50:>8.2f} {p50 / p50_direct:>6.3f} "
              f"{rest:>13.2f} {handoff:>8.2f} {edge:>6.2f} {respond:>7.2f} "
              f"{outside:>7.2f}")  # fmt: skip
    return 0


# One process of the direct-throughput reference: decode + predict in a loop, ``threads``
# model threads, started on "go" from stdin so that all processes run at once.
_DIRECT = """
import sys, time
from service.inference import load_predictor, warm_up
from service.settings import Settings
from model.preprocess import decode_image_scaled
weights, backend, threads, calls, image = sys.argv[1:6]
kw = {"model_threads": int(threads), "backend": backend}
if weights:
    kw["weights_path"] = weights
p = load_predictor(Settings(**kw))
warm_up(p, runs=5)
data = open(image, "rb").read()
min_wh = (p.config.input_width, p.config.input_height)
print("ready", flush=True)
sys.stdin.readline()
t0 = time.perf_counter()
for _ in range(int(calls)):
    frame, size_wh = decode_image_scaled(data, min_wh)
    p.predict(frame, size_wh)
print(time.perf_counter() - t0, flush=True)
"""


# The direct call of the ratio: its own process, like the server's (in the bench process,
# beside the clients and a child server, the same call once ran 5x slower than in a fresh
# process a minute later). Blocks of calls on request: a line "N" in, N latencies (ms) out.
_DIRECT_BLOCKS = """
import sys, time
from service.inference import load_predictor, warm_up
from service.settings import Settings
from model.preprocess import decode_image_scaled
weights, backend, image = sys.argv[1:4]
kw = {k: v for k, v in (("weights_path", weights), ("backend", backend)) if v}
p = load_predictor(Settings(**kw))
warm_up(p, runs=5)
data = open(image, "rb").read()
min_wh = (p.config.input_width, p.config.input_height)
print("ready", flush=True)
for line in sys.stdin:
    ms = []
    for _ in range(int(line)):
        t0 = time.perf_counter()
        frame, size_wh = decode_image_scaled(data, min_wh)
        p.predict(frame, size_wh)
        ms.append((time.perf_counter() - t0) * 1e3)
    print(" ".join(f"{m:.4f}" for m in ms), flush=True)
"""


class DirectCalls:
    """A process calling decode + predict in blocks (the reference of the ratio), with the
    threads of one ``lanenav serve`` process."""

    def __init__(self, args, image_path: Path, backend: str, env_extra=None) -> None:
        argv = [sys.executable, "-c", _DIRECT_BLOCKS, str(args.weights or ""), backend,
                str(image_path)]  # fmt: skip
        env = {**os.environ, **(env_extra or {})}
        self.proc = subprocess.Popen(argv, stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                     stderr=_log_file(), text=True, env=env)  # fmt: skip
        if self.proc.stdout.readline().strip() != "ready":
            self.close()
            raise CommandError(f"direct process failed: {_tail(self.proc)}")

    def block(self, n: int) -> list[float]:
        self.proc.stdin.write(f"{n}\n")
        self.proc.stdin.flush()
        return [float(v) for v in self.proc.stdout.readline().split()]

    def close(self) -> None:
        self.proc.kill()
        self.proc.wait()


def _direct_throughput(processes: int, calls: int, args, image_path: Path, backend: str) -> dict:
    """``processes`` processes calling decode + predict ``calls`` times each, at once, with
    ``cores / processes`` model threads each (as ``lanenav serve --workers``)."""
    from service.settings import available_cores

    threads = max(1, available_cores() // processes)
    argv = [sys.executable, "-c", _DIRECT, str(args.weights or ""), backend, str(threads),
            str(calls), str(image_path)]  # fmt: skip
    procs = [
        subprocess.Popen(
            argv, stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
        )  # fmt: skip
        for _ in range(processes)
    ]
    try:
        for proc in procs:
            if proc.stdout.readline().strip() != "ready":
                raise CommandError(f"direct process failed: {proc.stderr.read()[-300:]}")
        for proc in procs:
            proc.stdin.write("go\n")
            proc.stdin.flush()
        walls = [float(proc.stdout.readline()) for proc in procs]
    finally:
        for proc in procs:
            proc.kill()
            proc.wait()
    return {"processes": processes, "threads": threads, "calls": calls * processes,
            "per_s": calls * processes / max(walls)}  # fmt: skip


def run(args: argparse.Namespace) -> int:
    import asyncio

    from service.settings import available_cores

    if args.thread_probe:
        return _thread_probe(available_cores())
    spinning = _spinning_values(args)
    if len(spinning) == 1:  # the bench's own predictor and every child process
        os.environ[SPINNING_ENV] = spinning[0]

    from mapmatch import HDMap, MapMatchError
    from model import ModelError
    from model.preprocess import decode_image_scaled
    from service.inference import load_predictor, warm_up
    from service.settings import DEFAULT_MAP_PATH, Settings

    # the frame first: a wrong --image path should not wait for the map and the model
    try:
        image = args.image.read_bytes() if args.image else _synthetic_jpeg()
    except OSError as e:
        raise CommandError(f"cannot read the image: {e}") from e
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
    scratch = tempfile.TemporaryDirectory(prefix="lanenav-bench-")  # removed at exit
    if predictor.backend == "onnx" and (args.weights is None or args.weights.suffix != ".onnx"):
        # one ONNX file for every server and direct process: each loads it in seconds
        # instead of exporting the network again (`lanenav serve --workers N` does the
        # same for its children)
        args.weights = Path(scratch.name) / "model.onnx"
        args.weights.write_bytes(predictor.onnx_bytes())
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

    if args.http_variants:
        return _http_variants(args, map_path, fields, image, direct_once)
    if len(spinning) > 1:
        image_path = Path(scratch.name) / "frame.jpg"
        image_path.write_bytes(image)
        return _profile_spinning(args, spinning, map_path, fields, image, image_path,
                                 predictor.backend)  # fmt: skip
    levels = [int(c) for c in args.concurrency.split(",") if c.strip()]
    process_counts = (
        [1] if args.profile else [int(p) for p in args.processes.split(",") if p.strip()]
    )
    cores = available_cores()
    print(
        f"lanenav bench service: map {hdmap.name}, frame {len(image)} B, backend "
        f"{predictor.backend}, model {predictor.name} {predictor.version}, {cores} cores, "
        f"load average {os.getloadavg()[0]:.1f}"
    )
    results: dict = {"cores": cores, "backend": predictor.backend, "table": [], "direct": []}
    image_path = Path(scratch.name) / "frame.jpg"
    image_path.write_bytes(image)
    for processes in process_counts:
        if not args.profile:
            direct = _direct_throughput(processes, args.requests // processes + 1, args,
                                        image_path, predictor.backend)  # fmt: skip
            results["direct"].append(direct)
            _print_direct(direct)
        port = _free_port()
        try:
            proc = _start_server(port, processes, args, map_path, args.weights)
        except RuntimeError as e:
            raise CommandError(str(e)) from e
        requests = {kind: build(port, fields, image) for kind, build in KINDS.items()}
        try:
            for request in requests.values():  # warm-up
                asyncio.run(_load(port, request, 2 * processes * 5, processes))
            if processes == 1:
                direct_calls = DirectCalls(args, image_path, predictor.backend)
                try:
                    results["ratio"] = _ratio(args, port, requests, direct_calls)
                finally:
                    direct_calls.close()
                _print_ratio(results["ratio"])
                if args.profile:
                    _print_profile(results["ratio"])
                    break
            for conc in levels:
                for kind, request in requests.items():
                    r = asyncio.run(_load(port, request, args.requests, conc))
                    cell = _cell(processes, conc, kind, r)
                    cell["of_direct"] = cell["answered_per_s"] / direct["per_s"]
                    results["table"].append(cell)
        finally:
            _stop(proc)
    if not args.profile:
        _print_table(results["table"], results["direct"], cores, args.queue_size)
    if args.json:
        print(json.dumps(results, indent=2))
    return 0


#: Rows of the profile: (label, stage key), p50 of each over the 200s of a kind.
_PROFILE_ROWS = (
    ("client: round trip", "client"),
    ("server: HTTP head (first byte to app)", "head"),
    ("server: body received", "body"),
    ("server: parse (multipart, fields, deps)", "parse"),
    ("server: hand-off to inference and back", "handoff"),
    ("server: decode (timing_ms)", "decode"),
    ("server: model (timing_ms)", "model"),
    ("server: map (timing_ms)", "map"),
    ("server: respond (token, answer, JSON)", "respond"),
    ("server: app (app call to response start)", "app"),
    ("outside the server's clock", "outside"),
)


def _ratio(args, port: int, requests: dict[str, bytes], direct_calls: DirectCalls) -> dict:
    """Alternating blocks: each request kind at concurrency 1, then the direct call,
    ``ratio_blocks`` times; medians over all blocks."""
    return _ratios(args, {None: (port, requests, direct_calls)})[None]


def _ratios(args, targets: dict) -> dict:
    """:func:`_ratio` of several (server, direct process) pairs, ``targets[label] = (port,
    requests, direct_calls)``: in each round every pair's blocks in turn, so that all see
    the same load."""
    import asyncio

    stages = {label: {kind: [] for kind in t[1]} for label, t in targets.items()}
    direct: dict = {label: [] for label in targets}
    for _ in range(args.ratio_blocks):
        for label, (port, requests, direct_calls) in targets.items():
            for kind, request in requests.items():
                stages[label][kind] += asyncio.run(_load(port, request, args.block, 1))["stages"]
            direct[label] += direct_calls.block(args.block)
    return {label: _ratio_result(stages[label], direct[label]) for label in targets}


def _ratio_result(stages: dict[str, list[dict[str, float]]], direct: list[float]) -> dict:
    """p50 of each stage per request kind, and the ratio to the direct call's p50."""
    p50_direct = _pct(direct, 50)
    out: dict = {"direct_p50_ms": p50_direct, "calls": len(direct), "kinds": {}}
    for kind, rows in stages.items():
        for row in rows:  # the client's time the server's clock does not see
            row["outside"] = row["client"] - row.get("head", 0.0) - row.get("app", 0.0)
        p50 = {key: _pct([r[key] for r in rows if key in r], 50) for _, key in _PROFILE_ROWS}
        out["kinds"][kind] = {"http_p50_ms": p50["client"],
                              "ratio": p50["client"] / p50_direct, "stage_p50_ms": p50}  # fmt: skip
    return out


def _spinning_values(args) -> list[str]:
    """``--spinning`` as ``LANENAV_MODEL_SPINNING`` values ("1", "0"), [] when not given."""
    if args.spinning is None:
        return []
    values = ["1" if on else "0" for on in on_off_values(args.spinning, "--spinning")]
    if len(values) > 1 and not args.profile:
        raise CommandError("--spinning with several values needs --profile")
    if len(values) > 1 and args.http_variants:
        raise CommandError("--spinning with several values and --http-variants: one at a time")
    return values


def _profile_spinning(args, values, map_path, fields, image, image_path, backend) -> int:
    """``--profile`` with one server and one direct process per ``--spinning`` value, up at
    once, their blocks alternating (:func:`_ratios`)."""
    import asyncio

    servers: dict = {}
    directs: dict = {}
    targets: dict = {}
    try:
        for v in values:
            env = {SPINNING_ENV: v}
            port = _free_port()
            try:
                servers[v] = _start_server(port, 1, args, map_path, args.weights, env)
            except RuntimeError as e:
                raise CommandError(str(e)) from e
            directs[v] = DirectCalls(args, image_path, backend, env)
            requests = {kind: build(port, fields, image) for kind, build in KINDS.items()}
            for request in requests.values():  # warm-up
                asyncio.run(_load(port, request, 10, 1))
            targets[v] = (port, requests, directs[v])
        results = _ratios(args, targets)
    finally:
        for d in directs.values():
            d.close()
        for proc in servers.values():
            _stop(proc)
    for v, r in results.items():
        print(f"\n{SPINNING_ENV}={v} ({'spinning' if v == '1' else 'sleeping'} between runs), "
              f"server and direct process alike:")  # fmt: skip
        _print_ratio(r)
        _print_profile(r)
    if args.json:
        print(json.dumps({"spinning": results}, indent=2))
    return 0


def _print_ratio(r: dict) -> None:
    print(f"concurrency 1, keep-alive, {r['calls']} calls each, alternating blocks:")
    for kind, k in r["kinds"].items():
        print(
            f"  {kind:>10}: HTTP p50 {k['http_p50_ms']:.2f} ms / direct decode+predict p50 "
            f"{r['direct_p50_ms']:.2f} ms = {k['ratio']:.3f} (target <= 1.15)"
        )


def _print_profile(r: dict) -> None:
    kinds = list(r["kinds"])
    print("\nwhere the time goes, p50 ms per stage (the p50s of the parts need not add up):")
    print(f"{'stage':<44}" + "".join(f"{k:>12}" for k in kinds))
    for label, key in _PROFILE_ROWS:
        values = "".join(f"{r['kinds'][k]['stage_p50_ms'][key]:>12.2f}" for k in kinds)
        print(f"{label:<44}{values}")
    print(f"{'direct decode + predict (its own process)':<44}{r['direct_p50_ms']:>12.2f}")


def _cell(processes: int, conc: int, kind: str, r: dict) -> dict:
    c = r["counts"]
    n = c["ok"] + c["overloaded"] + c["other"]
    return {
        "processes": processes,
        "clients": conc,
        "kind": kind,
        "requests": n,
        "answered_per_s": c["ok"] / r["wall_s"],
        "p50_ms": _pct(r["latencies"], 50),
        "p95_ms": _pct(r["latencies"], 95),
        "share_503": c["overloaded"] / n if n else 0.0,
        "other_errors": c["other"],
        "server_model_p50_ms": _pct([s["model"] for s in r["stages"]], 50),
        # requests and p50 ms of each connection, busiest first: with several server
        # processes, how the kernel and the processes' accept loops spread the connections
        "connections": sorted(
            ([len(ms), _pct(ms, 50) if ms else 0.0] for ms in r["per_connection"]),
            key=lambda c: -c[1],
        ),
    }


def _print_direct(d: dict) -> None:
    print(f"direct reference: {d['processes']} processes x {d['threads']} threads calling "
          f"decode + predict: {d['per_s']:.1f} calls/s ({d['calls']} calls)", flush=True)  # fmt: skip


def _print_table(table: list[dict], direct: list[dict], cores: int, queue: int) -> None:
    print(
        f"\nqueue {queue} per process, {cores} cores shared by the server processes and the clients"
    )
    for d in direct:
        _print_direct(d)
    print(f"{'processes':>9} {'clients':>7} {'kind':>10} {'requests':>8} {'200/s':>7} "
          f"{'of direct':>9} {'p50 ms':>8} {'p95 ms':>8} {'503 share':>9} {'other':>5} "
          f"{'srv model':>9}  requests@p50 ms per connection")  # fmt: skip
    for t in table:
        print(f"{t['processes']:>9} {t['clients']:>7} {t['kind']:>10} {t['requests']:>8} "
              f"{t['answered_per_s']:>7.1f} {t['of_direct']:>9.2f} {t['p50_ms']:>8.1f} "
              f"{t['p95_ms']:>8.1f} {100 * t['share_503']:>8.1f}% {t['other_errors']:>5} "
              f"{t['server_model_p50_ms']:>9.1f}  "
              + " ".join(f"{c[0]}@{c[1]:.0f}" for c in t["connections"]))  # fmt: skip
