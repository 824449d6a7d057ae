"""``lanenav correct``: correct a recorded drive (or a folder of drives) offline.

The tracks' CSV headers are checked before the map loads (a missing column is reported at
once, not after seconds of map loading). Tracks are then read here, with the map (a track in map metres needs it) and checked against the
map's extent before any correction: a track wholly off the map stops with exit code 2, the
map's bounds and the track's extent (instead of "0 matched"). Their frames are planned
next (images folder, image column, video), still before the model loads, so that a wrong
frame source is reported at once.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from service.commands.args import add_frame_sources, add_map_origin, add_weights
from service.commands.errors import CommandError


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "track",
        type=Path,
        help="track file, or a folder of drives (sub-folders with track.csv). CSV with a header: "
        "timestamp (ISO 8601, or seconds such as Unix time), lat, lon (degrees) and optionally "
        "heading (degrees clockwise from north), accuracy (metres, the 68 %% horizontal radius phones report), image "
        "(frame file); aliases such as time, latitude, lng, course, hacc, frame are accepted. "
        "Or GPX (trkpt, else rtept/wpt, with time, course, hdop), GeoJSON points or lines, "
        "barefoot JSON; a track without any time is taken at --assume-speed; see docs/TRACKS.md",
    )
    parser.add_argument(
        "--map",
        type=Path,
        default=None,
        help="HD map: Lanelet2 .osm/.osm_xy, OpenDRIVE .xodr, OpenStreetMap .osm/.osm.pbf or "
        "GeoJSON lanes, see docs/MAPS.md (default: the bundled demo map)",
    )
    add_map_origin(parser)
    parser.add_argument(
        "--frame",
        choices=("wgs84", "map"),
        default="wgs84",
        help="track positions: lat/lon columns (wgs84) or x/y columns in metres of the map's "
        "frame (map; INTERACTION tracks on a .osm_xy or .osm map)",
    )
    parser.add_argument(
        "--track-id",
        default=None,
        metavar="ID",
        help="the vehicle to correct in a CSV of several (its track_id; CASE:TRACK where the "
        "file has a case_id column)",
    )
    parser.add_argument(
        "--assume-speed",
        type=float,
        default=10.0,
        metavar="M/S",
        help="speed in m/s assumed between the points of a track without any time",
    )
    parser.add_argument(
        "--out", type=Path, required=True, help="output CSV (a folder for many drives)"
    )
    add_frame_sources(
        parser,
        images_help="folder of frames: the files the track's image column names, or, without that "
        "column, frames named by their time in seconds (1714564800.250.jpg)",
        video_help="video whose frames are sampled at the fix times",
    )
    parser.add_argument("--geojson", type=Path, help="also write raw + corrected tracks as GeoJSON")
    parser.add_argument("--gpx", type=Path, help="also write raw + corrected tracks as GPX")
    parser.add_argument(
        "--plot",
        type=Path,
        help="also write a PNG of the lanes and both tracks (raw orange, corrected blue; "
        "rings: fixes with a frame, low-confidence corrections)",
    )
    parser.add_argument(
        "--plot-grid", action="store_true", help="draw a lat/lon grid on the --plot (no basemap)"
    )
    parser.add_argument(
        "--engine",
        choices=("local", "ray"),
        default="local",
        help="local: this process; ray: Ray actors (needs pip install -e '.[ray]')",
    )
    add_weights(parser)
    parser.add_argument(
        "--threshold",
        type=float,
        default=None,
        help="uncertainty threshold in [0, 1]: a frame's lane is accepted when the chosen "
        "head's uncertainty is <= it (default: the checkpoint's, 0.5 for the shipped model)",
    )
    parser.add_argument(
        "--batch-size",
        type=int,
        default=16,
        help="frames per model call (larger: faster, more memory)",
    )
    parser.add_argument(
        "--actors", type=int, default=2, help="Ray actors, one model each (--engine ray)"
    )
    parser.add_argument(
        "--ray-address", default=None, help="Ray cluster address (default: start a local Ray)"
    )
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")


def run(args: argparse.Namespace) -> int:
    from dataclasses import replace

    from mapmatch import load_map, parse_origin
    from mapmatch.errors import MapMatchError
    from model.errors import ModelError
    from service.batch.errors import BatchError, FrameError
    from service.batch.frames import plan_frames
    from service.batch.jobs import DriveJob, find_drives, run_local
    from service.batch.tracks import OffMapError, check_columns, check_on_map, read_track
    from service.settings import DEFAULT_MAP_PATH

    map_path = args.map or DEFAULT_MAP_PATH
    if args.batch_size < 1:
        raise CommandError("--batch-size must be >= 1")
    if args.plot_grid and args.plot is None:
        raise CommandError("--plot-grid needs --plot")
    if args.video is None and args.video_offset != 0.0:
        raise CommandError("--video-offset needs --video")
    if not args.assume_speed > 0:
        raise CommandError("--assume-speed must be > 0")
    try:
        origin = None if args.map_origin is None else parse_origin(args.map_origin)
    except ValueError as e:
        raise CommandError(f"--map-origin: {e}") from e
    if args.engine == "ray" and (origin is not None or args.frame == "map"):
        raise CommandError("--map-origin and --frame map work with --engine local only")
    try:
        if args.track.is_dir():
            if args.geojson or args.gpx or args.plot or args.images or args.video:
                raise CommandError(
                    "--images/--video/--geojson/--gpx/--plot apply to a single drive"
                )
            jobs = find_drives(args.track, args.out)
        else:
            jobs = [
                DriveJob(
                    track=str(args.track),
                    out_csv=str(args.out),
                    images_dir=None if args.images is None else str(args.images),
                    video=None if args.video is None else str(args.video),
                    video_offset_s=args.video_offset,
                    geojson=None if args.geojson is None else str(args.geojson),
                    gpx=None if args.gpx is None else str(args.gpx),
                    plot=None if args.plot is None else str(args.plot),
                    plot_grid=args.plot_grid,
                )
            ]
        # The tracks' columns first: a wrong header should not wait for a map load.
        for job in jobs:
            try:
                check_columns(job.track, args.frame)
            except BatchError as e:
                if len(jobs) == 1:
                    raise CommandError(str(e)) from e
        hdmap = load_map(map_path, origin=origin)
        # Read every track with the map (map-frame tracks need it), refuse the ones off
        # the map and plan their frames (a missing folder, an unreadable or oversized
        # video) before the model is loaded.
        ready, early = [], []
        for job in jobs:
            try:
                track = read_track(
                    job.track,
                    frame=args.frame,
                    to_wgs84=hdmap.to_wgs84,
                    track_id=args.track_id,
                    assumed_speed_mps=args.assume_speed,
                )
                for w in check_on_map(track, hdmap):
                    print(f"warning: {w}", file=sys.stderr)
                frames = plan_frames(
                    track.fixes,
                    track_path=job.track,
                    images_dir=job.images_dir,
                    video=job.video,
                    video_offset_s=job.video_offset_s,
                )
            except (OffMapError, FrameError) as e:
                if len(jobs) == 1:
                    raise CommandError(str(e)) from e
                early.append({"track": job.track, "error": str(e)})
                continue
            # Local: the job carries the track and frames planned here; Ray re-reads the
            # path and plans again in its actors.
            if args.engine != "ray":
                job = replace(job, track=track, frames=tuple(frames))
            ready.append(job)
        if not ready:
            results = []
        elif args.engine == "ray":
            from service.batch.ray_engine import run_ray

            results = run_ray(
                ready,
                map_path=str(map_path),
                weights=None if args.weights is None else str(args.weights),
                threshold=args.threshold,
                num_actors=max(1, args.actors),
                batch_size=args.batch_size,
                address=args.ray_address,
            )
        else:
            from service.batch.correct import DriveCorrector

            corrector = DriveCorrector.from_paths(
                hdmap, args.weights, threshold=args.threshold, batch_size=args.batch_size
            )
            results = run_local(corrector, ready, progress=not args.no_progress)
        results = early + list(results)
    except (BatchError, MapMatchError, ModelError, OSError, ValueError) as e:
        raise CommandError(str(e)) from e
    failed = 0
    for r in results:
        if "error" in r:
            failed += 1
            print(f"{r['track']}: FAILED: {r['error']}")
            continue
        _print_summary(r)
    total_fixes = sum(r.get("fixes", 0) for r in results)
    if len(results) > 1:
        print(f"drives: {len(results)} ({failed} failed), fixes: {total_fixes}")
    return 1 if failed else 0


def _print_summary(r: dict) -> None:
    share = r["matched"] / r["fixes"] if r["fixes"] else 0.0
    print(f"track                 {r['track']} -> {r['out_csv']}")
    print(
        f"fixes                 {r['fixes']} ({r['usable']} usable, {r['with_frame']} with a frame)"
    )
    if r["usable"] and r["with_frame"] < r["usable"] / 2:
        # a wrong --images folder is not an error, but it turns the camera off silently
        print(
            f"warning: only {r['with_frame']} of {r['usable']} usable fixes found a frame; the "
            "others are corrected from GNSS and the map alone. Frames come from the track's "
            "image column (relative to --images, else to the track's folder), from --images "
            "by the time in their file names, or from --video: check the folder or the column "
            "(the output's note column says why each fix has none)"
        )
    print(f"matched to a road     {r['matched']} ({100 * share:.1f} %)")
    print(f"accepted corrections  {r['accepted']}")
    print(f"lane changes found    {r['lane_changes']}")
    print(f"mean |lateral corr.|  {r['mean_abs_lateral_correction_m']:.2f} m")
    rate = r["fixes"] / r["seconds"] if r["seconds"] > 0 else float("nan")
    print(f"time                  {r['seconds']:.1f} s ({rate:.1f} fixes/s)")
    for w in r["warnings"][:5]:
        print(f"warning: {w}")
    if len(r["warnings"]) > 5:
        print(f"... {len(r['warnings']) - 5} more warnings")
