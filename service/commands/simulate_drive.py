"""``lanenav simulate-drive``: render a drive with known true lanes on an HD map."""

from __future__ import annotations

import argparse
from pathlib import Path

from service.commands.args import add_look, add_map_origin, add_mount
from service.commands.errors import CommandError


def _size(text: str) -> tuple[int, int]:
    try:
        w, h = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"size must be WxH, got {text!r}") from None
    if w < 16 or h < 16:
        raise argparse.ArgumentTypeError(f"size must be at least 16x16, got {text!r}")
    return w, h


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--map",
        type=Path,
        default=None,
        help="HD map: Lanelet2 .osm/.osm_xy, OpenDRIVE .xodr, OpenStreetMap .osm/.osm.pbf or "
        "GeoJSON lanes, see docs/MAPS.md (default: the demo map)",
    )
    add_map_origin(parser)
    parser.add_argument(
        "--out",
        type=Path,
        required=True,
        help="output folder (track.csv, truth.csv, frames/, drive.mp4)",
    )
    parser.add_argument("--seconds", type=float, default=30.0, help="drive length, seconds")
    parser.add_argument(
        "--hz", type=float, default=5.0, help="frames and GNSS fixes per second, Hz"
    )
    parser.add_argument(
        "--seed", type=int, default=0, help="seed of the route, the GNSS noise and the rendering"
    )
    add_mount(
        parser,
        "camera mount: roof (2.2 m high), dashboard phone (1.25 m, hood in view), "
        "windscreen phone (1.35 m)",
    )
    parser.add_argument(
        "--size", type=_size, default=(384, 256), metavar="WxH", help="frame size, pixels"
    )
    parser.add_argument("--speed", type=float, default=12.0, help="vehicle speed, m/s")
    parser.add_argument(
        "--no-video", action="store_true", help="do not write drive.mp4 (frames and CSVs only)"
    )
    add_look(
        parser,
        "look family of the frames, one look drawn for the drive (plain is held out of "
        "training: the unseen-look test); default: the renderer's plain grey road",
    )


def run(args: argparse.Namespace) -> int:
    from mapmatch import load_map, parse_origin
    from mapmatch.errors import MapMatchError
    from service.datagen.drive import simulate_drive
    from service.datagen.errors import DatagenError
    from service.settings import DEFAULT_MAP_PATH

    try:
        origin = None if args.map_origin is None else parse_origin(args.map_origin)
        hdmap = load_map(args.map or DEFAULT_MAP_PATH, origin=origin)
        s = simulate_drive(
            hdmap,
            args.out,
            seconds=args.seconds,
            hz=args.hz,
            seed=args.seed,
            mount=args.mount,
            size_wh=args.size,
            speed_mps=args.speed,
            video=not args.no_video,
            look=args.look,
        )
    except (DatagenError, MapMatchError, OSError, ValueError) as e:
        raise CommandError(str(e)) from e
    print(
        f"wrote {args.out}: {s['frames']} frames ({s['seconds']:.1f} s), {s['fixes']} fixes "
        f"({s['dropped']} dropped), {s['lane_changes']} lane changes, "
        f"{s['lanes_visited']} lanes visited"
    )
    return 0
