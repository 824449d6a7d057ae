"""``lanenav map-info FILE``: what a map file holds, as the service would load it.

Format, origin of the local metric frame and bounds in lat/lon, lanes, carriageways, the
largest lane count and precision, then every load warning (the log shows only the first
few).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from service.commands.args import add_map_origin
from service.commands.errors import CommandError


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("map", type=Path, help="HD map file (any format of docs/MAPS.md)")
    add_map_origin(parser)
    parser.add_argument("--json", action="store_true", help="print the summary as JSON")
    parser.add_argument(
        "--max-warnings",
        type=int,
        default=None,
        metavar="N",
        help="print at most N warnings (default: all)",
    )


def summary(hdmap) -> dict:
    """The figures ``map-info`` prints, of a loaded :class:`~mapmatch.HDMap`."""
    w, s, e, n = hdmap.bounds_deg
    lat0, lon0 = hdmap.origin_latlon
    return {
        "name": hdmap.name,
        "format": hdmap.format or "unknown",
        "origin": {"lat": lat0, "lon": lon0, "frame": hdmap.frame_kind},
        "bounds": {"south": s, "west": w, "north": n, "east": e},
        "lanes": len(hdmap.lane_ids),
        "carriageways": len(hdmap.road_ids),
        "max_lane_count": int(hdmap.max_lane_count),
        "map_precision": hdmap.map_precision,
        "warnings": list(hdmap.warnings),
    }


def run(args: argparse.Namespace) -> int:
    from mapmatch import load_map, parse_origin
    from mapmatch.errors import MapMatchError

    if args.max_warnings is not None and args.max_warnings < 0:
        raise CommandError("--max-warnings must be >= 0")
    try:
        origin = None if args.map_origin is None else parse_origin(args.map_origin)
        hdmap = load_map(args.map, origin=origin)
    except (MapMatchError, ValueError, OSError) as e:
        raise CommandError(str(e)) from e
    info = summary(hdmap)
    if args.json:
        print(json.dumps(info, indent=2))
        return 0
    b, o = info["bounds"], info["origin"]
    print(f"map            {args.map}")
    print(f"format         {info['format']} ({info['map_precision']} lane geometry)")
    print(f"origin         lat {o['lat']:.7f}, lon {o['lon']:.7f} ({o['frame']} frame)")
    print(
        f"bounds         lat {b['south']:.6f}..{b['north']:.6f}, lon {b['west']:.6f}..{b['east']:.6f}"
    )
    print(f"lanes          {info['lanes']} in {info['carriageways']} carriageways "
          f"(up to {info['max_lane_count']} side by side)")  # fmt: skip
    warnings = info["warnings"]
    print(f"warnings       {len(warnings)}")
    shown = warnings if args.max_warnings is None else warnings[: args.max_warnings]
    for line in shown:
        print(f"  {line}")
    if len(shown) < len(warnings):
        print(f"  ... {len(warnings) - len(shown)} more (without --max-warnings: all)")
    return 0
