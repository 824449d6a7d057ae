"""``lanenav bench map``: map match + snap fixes per second, single fix and batch."""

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


def run(args: argparse.Namespace) -> int:
    import os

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
