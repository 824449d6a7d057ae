"""``lanenav bench map``: map match + snap fixes per second, single fix and batch; with
``--read-rows N``, reading an N-row track CSV instead (bulk against row by row)."""

from __future__ import annotations

import argparse
import time

from service.commands.errors import CommandError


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
        "--read-rows",
        type=int,
        default=None,
        metavar="N",
        help="instead: seconds to read a track CSV of N rows (a standing car, ISO or numeric "
        "times), the bulk reader against the row-by-row one, and the whole read_track",
    )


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


def _bench_read(n: int) -> None:
    """Read the same N-row CSVs through ``read_csv`` row by row and in bulk (to its
    columns: row by row builds a ``TrackFix`` per row, bulk none), then whole
    (``read_track``: order, derived headings and speeds, one ``TrackFix`` per row), best of
    3 each."""
    import tempfile
    from pathlib import Path

    from service.batch.track_formats import ReadOptions, gc_paused, read_csv
    from service.batch.tracks import read_track
    from service.settings import default_track_limits

    limits = default_track_limits()
    opt = ReadOptions("wgs84", None, None, limits)

    def best(f) -> float:
        times = []
        for _ in range(3):
            t0 = time.perf_counter()
            with gc_paused():  # as read_track reads, for both readers
                f()
            times.append(time.perf_counter() - t0)
        return min(times)

    print(
        f"{'times':<8} {'rows':>7} {'by row s':>9} {'bulk s':>7} {'ratio':>6} {'read_track s':>13}"
    )
    with tempfile.TemporaryDirectory() as d:
        for kind in ("numeric", "iso"):
            p = Path(d) / f"standing_{kind}.csv"
            stamp = (
                (lambda i: f"{i * 0.1:.1f}")
                if kind == "numeric"
                # 0.1 s apart from midnight: distinct times for up to 864 000 rows
                else (
                    lambda i: (
                        f"2024-05-01T{i // 36000:02d}:{i // 600 % 60:02d}:{i % 600 / 10:04.1f}Z"
                    )
                )
            )
            lines = ["timestamp,lat,lon,accuracy"]
            lines += [f"{stamp(i)},50.93748,6.96186,3" for i in range(n)]
            p.write_text("\n".join(lines) + "\n")
            by_row = best(lambda p=p: read_csv(p, [], opt, bulk=False))
            bulk = best(lambda p=p: read_csv(p, [], opt))
            whole = best(lambda p=p: read_track(p, limits=limits))
            print(
                f"{kind:<8} {n:>7} {by_row:>9.2f} {bulk:>7.2f} {by_row / bulk:>6.1f} {whole:>13.2f}"
            )


def run(args: argparse.Namespace) -> int:
    import os

    if args.read_rows is not None:
        if not 1 <= args.read_rows <= 800_000:  # under the 1 000 000 fixes of a track
            raise CommandError("--read-rows must be in 1..800000")
        from service.batch.errors import TrackError

        try:
            _bench_read(args.read_rows)
        except TrackError as e:  # LANENAV_TRACK_MAX_FIXES below the rows asked for
            raise CommandError(str(e)) from e
        return 0

    import numpy as np

    from mapmatch import MapLoadError, load_map
    from mapmatch.demo_map import demo_map_path

    paths = args.map
    if not paths:
        paths = [demo_map_path()]
        shared = os.path.join("..", "shared", "data", "maps")
        for rel in (
            ("lanelet2", "fzi_lanelet2", "mapping_example.osm"),
            ("opendrive", "carla", "Town04.xodr"),  # a large OpenDRIVE map: 1306 lanes
            ("osm", "helsinki.osm.pbf"),  # OpenStreetMap lanes
        ):
            if os.path.exists(os.path.join(shared, *rel)):
                paths.append(os.path.join(shared, *rel))
    if args.fixes < 100:
        raise CommandError("--fixes must be >= 100")
    print(f"{'map':<22} {'lanes':>5} {'load s':>7} {'mode':<7} {'fixes/s':>10} {'matched':>8}")
    for p in paths:
        try:
            t0 = time.perf_counter()
            m = load_map(p)
            load_s = time.perf_counter() - t0
        except MapLoadError as e:
            raise CommandError(str(e)) from e
        rng = np.random.default_rng(args.seed)
        fixes = _fixes(m, args.fixes, rng)
        n_single = min(len(fixes), 3000)
        t0 = time.perf_counter()
        ok = 0
        for f in fixes[:n_single]:
            r = m.match(f)
            if r is not None:
                m.snap(r, r.nearest_lane_index)
                ok += 1
        single = n_single / (time.perf_counter() - t0)
        t0 = time.perf_counter()
        rs = m.match_batch(fixes)
        good = [r for r in rs if r is not None]
        m.snap_batch(good, [r.nearest_lane_index for r in good])
        batch = len(fixes) / (time.perf_counter() - t0)
        head = f"{m.name:<22} {len(m.lane_ids):>5} {load_s:>7.2f}"
        print(f"{head} {'single':<7} {single:>10.0f} {ok / n_single:>8.3f}")
        print(f"{head} {'batch':<7} {batch:>10.0f} {len(good) / len(rs):>8.3f}")
    return 0
