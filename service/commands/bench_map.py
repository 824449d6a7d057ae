"""``lanenav bench map``: the map side of the service and of batch correction, per map.

Rows (one process, one thread; fixes on the map, see below):

* ``single`` / ``batch``: match + snap of random fixes, one call per fix / one
  ``match_batch`` + ``snap_batch`` over all of them (fixes/s);
* ``stage``: the ``/localize`` map stage of one fix (ms, p50 and p95): the track token
  decoded, match, the lane model's forward step, snap, guidance, the next token encoded;
  ``Localizer.localize`` on a fixed camera prediction (the network is not what is timed),
  fix after fix along simulated drives, each request sending the previous answer's token;
* ``parts`` (this tree alone, not in the default modes): the ``stage`` again, with the p50
  of each of its parts (token decode, match, lane model step, camera likelihood, snap,
  guidance, token encode), timed by wrapping those methods of this map, lane model,
  localizer and token codec (the wrappers add about a microsecond a part to the total);
* ``snap``: batch snapping of a long track (``match_batch`` + ``snap_batch`` of the drives'
  fixes, fixes/s);
* ``decode``: the lane model's offline decode of that track (``LaneModel.decode``: Viterbi
  and forward-backward, the lane model of the settings; fixes/s).

The drives are ``service.datagen.drive.DriveSimulator`` routes (12 m/s, lane changes) at
10 Hz, 60 s each, laid end to end in time, with the drive simulator's GNSS error.

``--baseline DIR``: the same measurements on the code of another source tree (``git
worktree add DIR <commit>``), in the same run: two worker processes, one importing
``mapmatch``/``service`` from ``DIR`` and one from this tree, each loading the maps once,
and every measurement taken alternately in one and then the other (``--rounds`` times,
the best kept) so that both meet the same load on a shared machine. The workers use only
APIs that both trees have.

Rates in fixes/s are given per wall second and, as ``cpu``, per CPU second of the
measuring process (on a shared machine the closer figure for one core: the wall time also
counts the time other processes ran); ``--baseline`` gives the speed-up of both.

``--read-rows N``: instead, reading an N-row track CSV (bulk against row by row); with
``--baseline DIR``, the whole ``read_track`` of DIR's code against this tree's, alternately.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

from service.commands.errors import CommandError

MODES = ("single", "batch", "stage", "snap", "decode")
#: Modes run only when asked for (``--mode``), on this tree alone.
EXTRA_MODES = ("parts",)
#: Unit of each mode's figure; "ms" rows are better when lower.
UNITS = {
    "single": "fixes/s",
    "batch": "fixes/s",
    "stage": "ms",
    "parts": "ms",
    "snap": "fixes/s",
    "decode": "fixes/s",
}
DRIVE_S = 60.0
DRIVE_HZ = 10.0


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--fixes", type=int, default=20000, help="random fixes matched and snapped per map"
    )
    parser.add_argument("--seed", type=int, default=0, help="seed of the random fixes")
    parser.add_argument(
        "--map",
        action="append",
        default=None,
        help="HD map file, repeatable (default: the demo map, and from ../shared if present: "
        "mapping_example.osm, CARLA Town04.xodr, helsinki.osm.pbf)",
    )
    parser.add_argument(
        "--mode",
        action="append",
        choices=MODES + EXTRA_MODES,
        default=None,
        help="rows to measure, repeatable (default: all but parts)",
    )
    parser.add_argument(
        "--track-fixes",
        type=int,
        default=20000,
        help="fixes of the long track of the snap and decode rows (default 20000)",
    )
    parser.add_argument(
        "--stage-fixes",
        type=int,
        default=600,
        help="requests timed for the stage row (default 600)",
    )
    parser.add_argument(
        "--baseline",
        type=Path,
        default=None,
        metavar="DIR",
        help="also measure the code of the source tree DIR, alternately in the same run",
    )
    parser.add_argument(
        "--rounds", type=int, default=3, help="alternations with --baseline, best kept"
    )
    parser.add_argument(
        "--profile",
        action="store_true",
        help="print a cProfile of each measurement (top 25 by cumulative time; with "
        "--read-rows, of one more read_track of each track in each tree, by internal time)",
    )
    parser.add_argument(
        "--read-rows",
        type=int,
        default=None,
        metavar="N",
        help="instead: seconds to read a track CSV of N rows (a standing car, ISO or numeric "
        "times), the bulk reader against the row-by-row one, and the whole read_track",
    )


# ------------------------------------------------------------------ inputs


def _fixes(hdmap, n: int, rng):
    """Fixes on random lanes: centerline point + N(0, 1.5 m) noise, lane heading + N(0, 5 deg)."""
    import numpy as np

    from mapmatch import GnssFix

    ids = hdmap.lane_ids
    out = []
    for _ in range(n):
        g = hdmap.lane_geometry(ids[int(rng.integers(len(ids)))])
        c = g.centerline_m
        k = int(rng.integers(len(c) - 1))
        d = c[k + 1] - c[k]
        x, y = c[k] + rng.normal(0.0, 1.5, 2)
        lat, lon = hdmap.to_wgs84(float(x), float(y))
        h = float(np.degrees(np.arctan2(d[0], d[1])) + rng.normal(0.0, 5.0))
        out.append(GnssFix(lat, lon, heading_deg=h, accuracy_m=3.0))
    return out


def _drive_fixes(hdmap, n: int, seed: int):
    """``n`` timed fixes of simulated drives laid end to end (see the module docstring)."""
    import math

    import numpy as np

    from mapmatch import GnssFix
    from service.datagen.drive import DriveSimulator, GnssErrorModel, gnss_errors

    rng = np.random.default_rng(seed)
    model = GnssErrorModel()
    acc = 1.5 * math.sqrt(model.lateral_bias_sigma_m**2 + model.walk_sigma_m**2 + model.white_sigma_m**2)  # fmt: skip
    out: list = []
    t0 = 0.0
    failed = 0
    while len(out) < n:
        poses = DriveSimulator(hdmap, rng).plan(DRIVE_S, DRIVE_HZ)
        if len(poses) < 2:
            failed += 1
            if failed > 50:
                raise CommandError(f"{hdmap.name}: could not plan drives (lane graph too short)")
            continue
        dx, dy, _keep = gnss_errors(poses, model, DRIVE_HZ, rng)
        base = t0 - poses[0].t_s
        for k, p in enumerate(poses):
            lat, lon = hdmap.to_wgs84(p.x_m + float(dx[k]), p.y_m + float(dy[k]))
            head = (p.heading_deg + float(rng.normal(0.0, model.heading_sigma_deg))) % 360.0
            out.append(GnssFix(lat, lon, head, acc, t_s=base + p.t_s))
        t0 = out[-1].t_s + 5.0  # the next drive starts 5 s later: a new track
    return out[:n]


# ------------------------------------------------------------------ measurements


class _Clock:
    """Wall and CPU time of this process from now: on a shared machine the CPU time is
    the closer measure of what the code costs one core (the wall time also counts the
    time the scheduler gave to other processes)."""

    def __init__(self) -> None:
        self.wall, self.cpu = time.perf_counter(), time.process_time()

    def rates(self, n: int) -> dict:
        """``value``: ``n`` per wall second; ``cpu``: ``n`` per CPU second."""
        wall = time.perf_counter() - self.wall
        cpu = max(time.process_time() - self.cpu, 1e-9)
        return {"value": n / wall, "cpu": n / cpu}


class _Bench:
    """The inputs of one map, built once; each ``measure_*`` returns its figure."""

    def __init__(self, path: str, args: dict) -> None:
        import numpy as np

        from mapmatch import load_map

        t0 = time.perf_counter()
        self.hdmap = load_map(path)
        self.load_s = time.perf_counter() - t0
        self.args = args
        self.random = _fixes(self.hdmap, args["fixes"], np.random.default_rng(args["seed"]))
        self.track = _drive_fixes(self.hdmap, args["track_fixes"], args["seed"])

    def head(self) -> dict:
        return {"map": self.hdmap.name, "lanes": len(self.hdmap.lane_ids), "load_s": self.load_s}

    def measure_single(self) -> dict:
        m = self.hdmap
        fixes = self.random[:3000]
        clock = _Clock()
        ok = 0
        for f in fixes:
            r = m.match(f)
            if r is not None:
                m.snap(r, r.nearest_lane_index)
                ok += 1
        return {**clock.rates(len(fixes)), "matched": ok / len(fixes)}

    def _batch(self, fixes) -> dict:
        m = self.hdmap
        clock = _Clock()
        rs = m.match_batch(fixes)
        good = [r for r in rs if r is not None]
        m.snap_batch(good, [r.nearest_lane_index for r in good])
        return {**clock.rates(len(fixes)), "matched": len(good) / len(rs)}

    def measure_batch(self) -> dict:
        return self._batch(self.random)

    def measure_snap(self) -> dict:
        return self._batch(self.track)

    def measure_decode(self) -> dict:
        from mapmatch.lanemodel import LaneObservation
        from service.localize import lane_model_on
        from service.settings import default_lane_model_params

        ms = self.hdmap.match_batch(self.track)
        obs = [
            LaneObservation.from_match(m, f.accuracy_m, f.t_s)
            for f, m in zip(self.track, ms, strict=True)
            if m is not None
        ]
        model = lane_model_on(self.hdmap, default_lane_model_params())
        clock = _Clock()
        model.decode(obs)
        return {**clock.rates(len(obs)), "matched": len(obs) / len(ms)}

    def _stage_parts(self):
        """The fixed camera prediction, a ``Localizer`` and a ``TrackCodec`` of the stage."""
        from model import LanePrediction
        from service.localize import Localizer
        from service.track_token import TrackCodec

        class _Fixed:  # never called: the prediction is passed in
            threshold = 0.5
            meta = None

        flat = (0.2, 0.5, 0.3)
        pred = LanePrediction("left", 1, {"left": flat, "right": flat}, {"left": 0.3, "right": 0.4}, True, (0.0, 0.0), (0.0, 1.0, -100.0))  # fmt: skip
        loc = Localizer(_Fixed(), self.hdmap)
        return pred, loc, TrackCodec(b"bench-map-stage-secret", loc.map_id, 60.0)

    def _run_stage(self, pred, loc, codec) -> list[float]:
        """Seconds of each fix's stage, the first 50 (warming the caches) left out."""
        n = self.args["stage_fixes"]
        times = []
        token = None
        for f in self.track[: n + 50]:
            t0 = time.perf_counter()
            prior = None if token is None else codec.decode(token, f.t_s)[0]
            r = loc.localize(pred, f, prior=prior, t_s=f.t_s, maneuver="straight")
            token = None if r.track is None else codec.encode(r.track)
            times.append(time.perf_counter() - t0)
        return times[50:]

    def measure_stage(self) -> dict:
        import numpy as np

        ms = np.array(self._run_stage(*self._stage_parts())) * 1e3
        return {"value": float(np.median(ms)), "p95": float(np.percentile(ms, 95))}

    def measure_parts(self) -> dict:
        import numpy as np

        pred, loc, codec = self._stage_parts()
        spent: dict[str, list[float]] = {}
        installed: list = []

        def timed(obj, method: str, part: str) -> None:
            inner = getattr(obj, method)
            spent[part] = []

            def wrapper(*a, **k):
                t0 = time.perf_counter()
                try:
                    return inner(*a, **k)
                finally:
                    spent[part].append(time.perf_counter() - t0)

            setattr(obj, method, wrapper)  # on this instance only
            installed.append((obj, method))

        timed(codec, "decode", "token decode")
        timed(loc.hdmap, "match_with_reason", "match")
        timed(loc.lane_model, "step", "lane model step")
        timed(loc, "camera_likelihood", "camera likelihood")
        timed(loc.hdmap, "snap", "snap")
        timed(loc.hdmap, "guidance", "guidance")
        timed(codec, "encode", "token encode")
        try:
            ms = np.array(self._run_stage(pred, loc, codec)) * 1e3
        finally:  # the class's methods again (the map serves the other modes)
            for obj, method in installed:
                del vars(obj)[method]
        skip = {part: max(0, len(t) - len(ms)) for part, t in spent.items()}
        parts = {p: float(np.median(t[skip[p] :])) * 1e3 for p, t in spent.items() if t}
        return {"value": float(np.median(ms)), "p95": float(np.percentile(ms, 95)), "parts": parts}

    def measure(self, mode: str, profile: bool = False) -> dict:
        fn = getattr(self, f"measure_{mode}")
        if not profile:
            return fn()
        import cProfile
        import io
        import pstats

        pr = cProfile.Profile()
        out = pr.runcall(fn)
        s = io.StringIO()
        pstats.Stats(pr, stream=s).sort_stats("cumulative").print_stats(25)
        print(s.getvalue(), file=sys.stderr)
        return out


def _worker() -> None:
    """Line protocol of a ``--baseline`` worker: ``{"map": path}`` loads, ``{"mode": m}``
    measures, ``{"read": path}`` times a ``read_track``; one JSON answer per line on
    stdout."""
    bench = None
    cfg = json.loads(sys.stdin.readline())
    for line in sys.stdin:
        req = json.loads(line)
        if "map" in req:
            bench = _Bench(req["map"], cfg)
            print(json.dumps(bench.head()), flush=True)
        elif "profile" in req:
            _profile_read_track(req["profile"], req["label"])
            print("{}", flush=True)
        elif "read" in req:
            print(json.dumps({"value": _time_read_track(req["read"])}), flush=True)  # [wall, cpu]
        else:
            assert bench is not None
            print(json.dumps(bench.measure(req["mode"])), flush=True)


# The worker imports this file by path with ``mapmatch``/``service`` from its own tree.
_WORKER_MAIN = """
import importlib.util, sys
sys.path.insert(0, sys.argv[1])
spec = importlib.util.spec_from_file_location("_lanenav_bench_map", sys.argv[2])
mod = importlib.util.module_from_spec(spec)
spec.loader.exec_module(mod)
mod._worker()
"""


class _Worker:
    def __init__(self, src: Path, cfg: dict) -> None:
        env = dict(os.environ, PYTHONPATH=str(src))
        self.p = subprocess.Popen(
            [sys.executable, "-c", _WORKER_MAIN, str(src), __file__],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            text=True,
            env=env,
        )
        self._send(cfg, answer=False)

    def _send(self, req: dict, answer: bool = True) -> dict:
        assert self.p.stdin is not None and self.p.stdout is not None
        self.p.stdin.write(json.dumps(req) + "\n")
        self.p.stdin.flush()
        if not answer:
            return {}
        line = self.p.stdout.readline()
        if not line:
            raise CommandError(f"bench worker of {self.src_name()} stopped (see above)")
        return json.loads(line)

    def src_name(self) -> str:
        return str(self.p.args[3])

    def load(self, path: str) -> dict:
        return self._send({"map": path})

    def measure(self, mode: str) -> dict:
        return self._send({"mode": mode})

    def profile(self, path: str, label: str) -> None:
        """A cProfile of a ``read_track`` of ``path``, printed on the worker's stderr."""
        self._send({"profile": path, "label": label})

    def read(self, path: str) -> list[float]:
        """Wall and CPU seconds of a ``read_track`` of ``path``."""
        return self._send({"read": path})["value"]

    def close(self) -> None:
        if self.p.stdin is not None:
            self.p.stdin.close()
        self.p.wait(timeout=60)


def _best(mode: str, results: list[dict]) -> dict:
    key = (lambda r: r["value"]) if UNITS.get(mode, "fixes/s") == "ms" else (lambda r: -r["value"])
    best = dict(min(results, key=key))
    if "cpu" in best:  # the best CPU rate of the rounds, independently
        best["cpu"] = max(r["cpu"] for r in results)
    return best


def _fmt(mode: str, r: dict) -> str:
    if "parts" in r:
        each = ", ".join(f"{p} {v:.3f}" for p, v in r["parts"].items())
        return f"{r['value']:>9.3f} ms (p95 {r['p95']:.3f}); p50 ms of each part: {each}"
    if UNITS.get(mode, "fixes/s") == "ms":
        return f"{r['value']:>9.3f} ms (p95 {r['p95']:.3f})"
    return f"{r['value']:>9.0f} fixes/s (cpu {r['cpu']:.0f}/s, {r['matched']:.3f} matched)"


def _write_read_tracks(d: Path, n: int) -> list[tuple[str, Path]]:
    """The N-row track CSVs of ``--read-rows`` (a standing car), numeric and ISO times."""
    out = []
    for kind in ("numeric", "iso"):
        p = d / f"standing_{kind}.csv"
        stamp = (
            (lambda i: f"{i * 0.1:.1f}")
            if kind == "numeric"
            # 0.1 s apart from midnight: distinct times for up to 864 000 rows
            else (
                lambda i: f"2024-05-01T{i // 36000:02d}:{i // 600 % 60:02d}:{i % 600 / 10:04.1f}Z"
            )
        )
        lines = ["timestamp,lat,lon,accuracy"]
        lines += [f"{stamp(i)},50.93748,6.96186,3" for i in range(n)]
        p.write_text("\n".join(lines) + "\n")
        out.append((kind, p))
    return out


def _time_read_track(path: str) -> tuple[float, float]:
    """Wall and CPU seconds of one whole ``read_track`` of ``path`` (the settings'
    limits). CPU time leaves out the waits for a core on a loaded machine."""
    from service.batch.tracks import read_track
    from service.settings import default_track_limits

    limits = default_track_limits()
    t0, c0 = time.perf_counter(), time.process_time()
    read_track(path, limits=limits)
    return time.perf_counter() - t0, time.process_time() - c0


def _bench_read(n: int, profile: bool = False) -> None:
    """Read the same N-row CSVs through ``read_csv`` row by row and in bulk (to its
    columns: row by row builds a ``TrackFix`` per row, bulk none), then whole
    (``read_track``: order, derived headings and speeds, one ``TrackFix`` per row), best of
    3 each. ``profile``: then a cProfile of one more ``read_track`` of each (stderr, top
    25 by internal time, the cyclic collector paused as ``read_track`` pauses it)."""
    import tempfile

    from mapmatch.nogc import no_cyclic_gc
    from service.batch.track_formats import ReadOptions, read_csv
    from service.settings import default_track_limits

    opt = ReadOptions("wgs84", None, None, default_track_limits())

    def best(f) -> float:
        times = []
        for _ in range(3):
            t0 = time.perf_counter()
            with no_cyclic_gc():  # as read_track reads, for both readers
                f()
            times.append(time.perf_counter() - t0)
        return min(times)

    print(
        f"{'times':<8} {'rows':>7} {'by row s':>9} {'bulk s':>7} {'ratio':>6} {'read_track s':>13}"
    )
    with tempfile.TemporaryDirectory() as d:
        for kind, p in _write_read_tracks(Path(d), n):
            by_row = best(lambda p=p: read_csv(p, [], opt, bulk=False))
            bulk = best(lambda p=p: read_csv(p, [], opt))
            whole = min(_time_read_track(str(p))[0] for _ in range(3))
            print(
                f"{kind:<8} {n:>7} {by_row:>9.2f} {bulk:>7.2f} {by_row / bulk:>6.1f} {whole:>13.2f}",
                flush=True,
            )
            if profile:
                _profile_read_track(str(p), f"{kind} times")


def _profile_read_track(path: str, kind: str) -> None:
    import cProfile
    import io
    import pstats

    from service.batch.tracks import read_track
    from service.settings import default_track_limits

    limits = default_track_limits()
    pr = cProfile.Profile()
    pr.runcall(read_track, path, limits=limits)
    s = io.StringIO()
    pstats.Stats(pr, stream=s).sort_stats("tottime").print_stats(25)
    print(f"read_track, {kind}:\n{s.getvalue()}", file=sys.stderr, flush=True)


def _bench_read_baseline(n: int, baseline: Path, rounds: int, profile: bool = False) -> None:
    """``read_track`` of the same N-row CSVs by the code of ``baseline`` and of this tree,
    alternately (``--rounds`` times each, the best kept; see the module docstring).
    ``profile``: then a cProfile of one more ``read_track`` of each track in each tree."""
    import tempfile

    here = Path(__file__).resolve().parents[2]
    print(
        f"{'times':<8} {'rows':>7} {'baseline s':>11} {'this tree s':>12} {'ratio':>6} "
        f"{'baseline cpu s':>15} {'this tree cpu s':>16} {'cpu ratio':>9}"
    )
    workers = {"baseline": _Worker(baseline.resolve(), {}), "this": _Worker(here, {})}
    try:
        with tempfile.TemporaryDirectory() as d:
            for kind, p in _write_read_tracks(Path(d), n):
                res: dict[str, list[list[float]]] = {k: [] for k in workers}
                for _ in range(rounds):
                    for k, w in workers.items():
                        res[k].append(w.read(str(p)))
                # the best of the rounds, wall and CPU each
                (base, base_cpu), (new, new_cpu) = (
                    [min(r[j] for r in res[k]) for j in (0, 1)] for k in ("baseline", "this")
                )
                print(
                    f"{kind:<8} {n:>7} {base:>11.3f} {new:>12.3f} {new / base:>6.2f} "
                    f"{base_cpu:>15.3f} {new_cpu:>16.3f} {new_cpu / base_cpu:>9.2f}",
                    flush=True,
                )
                if profile:
                    for k, w in workers.items():
                        w.profile(str(p), f"{kind} times, {k} tree")
    finally:
        for w in workers.values():
            w.close()


def _default_maps() -> list[str]:
    from mapmatch.demo_map import demo_map_path

    paths = [str(demo_map_path())]
    shared = os.path.join("..", "shared", "data", "maps")
    for rel in (
        ("lanelet2", "fzi_lanelet2", "mapping_example.osm"),
        ("opendrive", "carla", "Town04.xodr"),  # a large OpenDRIVE map: 1306 lanes
        ("osm", "helsinki.osm.pbf"),  # OpenStreetMap lanes
    ):
        if os.path.exists(os.path.join(shared, *rel)):
            paths.append(os.path.join(shared, *rel))
    return paths


def run(args: argparse.Namespace) -> int:
    if args.read_rows is not None:
        if not 1 <= args.read_rows <= 800_000:  # under the 1 000 000 fixes of a track
            raise CommandError("--read-rows must be in 1..800000")
        if args.rounds < 1:
            raise CommandError("--rounds must be >= 1")
        tree = args.baseline
        if tree is not None and not (tree / "service" / "batch" / "tracks.py").is_file():
            raise CommandError(f"--baseline {tree}: not a lanenav source tree")
        from service.batch.errors import TrackError
        from service.settings import default_track_limits

        max_fixes = default_track_limits().max_fixes
        if args.read_rows > max_fixes:  # checked here, not in a worker's traceback
            raise CommandError(
                f"--read-rows {args.read_rows}: over LANENAV_TRACK_MAX_FIXES ({max_fixes})"
            )

        try:
            if args.baseline is None:
                _bench_read(args.read_rows, profile=args.profile)
            else:
                _bench_read_baseline(args.read_rows, args.baseline, args.rounds, args.profile)
        except TrackError as e:  # a track the bench wrote and cannot read
            raise CommandError(str(e)) from e
        return 0

    from mapmatch import MapLoadError

    if args.fixes < 100:
        raise CommandError("--fixes must be >= 100")
    if args.track_fixes < 100 or args.stage_fixes < 10:
        raise CommandError("--track-fixes must be >= 100 and --stage-fixes >= 10")
    if args.rounds < 1:
        raise CommandError("--rounds must be >= 1")
    if args.profile and args.baseline is not None:
        raise CommandError("--profile profiles this tree alone: leave out --baseline")
    if args.baseline is not None and not (args.baseline / "mapmatch" / "hdmap.py").is_file():
        raise CommandError(f"--baseline {args.baseline}: not a lanenav source tree")
    modes = args.mode or list(MODES)
    if args.baseline is not None and set(modes) & set(EXTRA_MODES):
        raise CommandError("--mode parts: this tree alone, leave out --baseline")
    paths = args.map or _default_maps()
    for p in paths:
        if not os.path.isfile(p):
            raise CommandError(f"{p}: no such map file")
    cfg = {
        "fixes": args.fixes,
        "seed": args.seed,
        "track_fixes": args.track_fixes,
        "stage_fixes": args.stage_fixes,
    }
    if args.baseline is None:
        print(f"{'map':<22} {'lanes':>5} {'load s':>7} {'mode':<7} figure")
        for p in paths:
            try:
                b = _Bench(p, cfg)
            except MapLoadError as e:
                raise CommandError(str(e)) from e
            h = b.head()
            for mode in modes:
                r = b.measure(mode, profile=args.profile)
                print(
                    f"{h['map']:<22} {h['lanes']:>5} {h['load_s']:>7.2f} {mode:<7} {_fmt(mode, r)}"
                )
        return 0

    here = Path(__file__).resolve().parents[2]
    print(
        f"{'map':<22} {'lanes':>5} {'mode':<7} {'baseline':>48} {'this tree':>48} "
        f"{'speed-up':>8} {'cpu':>6}"
    )
    workers = {"baseline": _Worker(args.baseline.resolve(), cfg), "this": _Worker(here, cfg)}
    try:
        for p in paths:
            h = {k: w.load(os.path.abspath(p)) for k, w in workers.items()}["this"]
            for mode in modes:
                res: dict[str, list[dict]] = {k: [] for k in workers}
                for _ in range(args.rounds):
                    for k, w in workers.items():
                        res[k].append(w.measure(mode))
                base, new = _best(mode, res["baseline"]), _best(mode, res["this"])
                ms = UNITS.get(mode, "fixes/s") == "ms"
                up = base["value"] / new["value"] if ms else new["value"] / base["value"]
                cpu = "" if ms else f" {new['cpu'] / base['cpu']:>5.2f}x"
                print(
                    f"{h['map']:<22} {h['lanes']:>5} {mode:<7} {_fmt(mode, base):>48} "
                    f"{_fmt(mode, new):>48} {up:>7.2f}x{cpu}",
                    flush=True,
                )
    finally:
        for w in workers.values():
            w.close()
    return 0
