"""``lanenav autolabel``: label a team's own drives from the map and the fix (no camera)
into a folder that ``lanenav train`` reads through ``train.real_data``.

The library is :mod:`service.batch.autolabel`; this module reads the drives the way
``lanenav correct`` does (a track file, or a drive folder holding ``track.csv``; frames
through the track's ``image`` column, ``--images`` or ``--video``), and prints how many
frames were kept and why the others were not.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from service.commands.args import add_frame_sources, add_map_origin
from service.commands.errors import CommandError


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "drives",
        nargs="+",
        type=Path,
        metavar="DRIVE",
        help="track file (CSV, GPX, GeoJSON as lanenav correct reads them), or a drive "
        "folder holding track.csv (lanenav simulate-drive output)",
    )
    parser.add_argument(
        "--map",
        type=Path,
        default=None,
        help="HD map the drives lie on (default: the bundled demo map); see docs/MAPS.md",
    )
    add_map_origin(parser)
    parser.add_argument("--out", type=Path, required=True, help="new (or empty) output folder")
    add_frame_sources(
        parser,
        images_help="folder of frames (one drive only): the files the track's image column names, "
        "or frames named by their time in seconds",
        video_help="video of the drive (one drive only)",
    )
    parser.add_argument(
        "--min-posterior",
        type=float,
        default=None,
        metavar="P",
        help="keep a frame when the smoothed posterior of its decoded lane is at least P "
        "(default: the value chosen on simulated drives, MODEL.md 'Fleet self-training'; "
        "the summary prints it)",
    )
    parser.add_argument(
        "--margin",
        type=float,
        default=None,
        metavar="S",
        help="keep a frame only this many seconds or more away from a decoded lane change "
        "(default: see MODEL.md 'Fleet self-training'; the summary prints it)",
    )

    parser.add_argument(
        "--lane-model",
        default=None,
        metavar="KIND",
        help="lane model to decode with: offset (the GNSS offset in the state; the default, "
        "measured best without frames, MODEL.md 'Fleet self-training'), independent (every "
        "fix independent) or settings (the service's own, from LANENAV_GNSS_*)",
    )


def _track_file(drive: Path) -> Path:
    return drive / "track.csv" if drive.is_dir() else drive


def run(args: argparse.Namespace) -> int:
    from mapmatch import load_map, parse_origin
    from mapmatch.errors import MapMatchError
    from model.errors import ModelError
    from service.batch.autolabel import (
        DEFAULT_LANE_MODEL,
        DEFAULT_MARGIN_S,
        DEFAULT_MIN_POSTERIOR,
        AutolabelOptions,
        check_out_dir,
        label_drive,
        lane_model_for,
        write_labelled_folder,
    )
    from service.batch.errors import BatchError
    from service.batch.frames import plan_frames
    from service.batch.tracks import check_on_map, read_track
    from service.settings import DEFAULT_MAP_PATH

    if (args.images or args.video) and len(args.drives) > 1:
        raise CommandError("--images and --video apply to a single drive")
    if args.video is None and args.video_offset != 0.0:
        raise CommandError("--video-offset needs --video")
    try:
        options = AutolabelOptions(
            min_posterior=DEFAULT_MIN_POSTERIOR
            if args.min_posterior is None
            else args.min_posterior,
            margin_s=DEFAULT_MARGIN_S if args.margin is None else args.margin,
            lane_model=DEFAULT_LANE_MODEL if args.lane_model is None else args.lane_model,
        )
    except ValueError as e:
        msg = str(e).replace("min_posterior", "--min-posterior").replace("margin_s", "--margin")
        msg = msg.replace("lane_model", "--lane-model")
        raise CommandError(msg) from e
    map_path = args.map or DEFAULT_MAP_PATH
    try:
        check_out_dir(args.out)
        origin = None if args.map_origin is None else parse_origin(args.map_origin)
        hdmap = load_map(map_path, origin=origin)
        lane_model = lane_model_for(hdmap, options.lane_model)
        drives = []
        for drive in args.drives:
            path = _track_file(drive)
            track = read_track(path)
            for w in check_on_map(track, hdmap):
                print(f"warning: {w}", file=sys.stderr)
            refs = plan_frames(
                track.fixes,
                track_path=path,
                images_dir=args.images,
                video=args.video,
                video_offset_s=args.video_offset,
            )
            drives.append(label_drive(hdmap, lane_model, track, refs, options, video=args.video))
        summary = write_labelled_folder(args.out, drives, map_path=str(map_path), options=options)
    except (BatchError, MapMatchError, ModelError, OSError, ValueError) as e:
        raise CommandError(str(e)) from e
    share = summary.kept / summary.fixes if summary.fixes else 0.0
    print(
        f"kept {summary.kept} of {summary.fixes} fixes ({100 * share:.1f} %) at posterior >= "
        f"{options.min_posterior:g}, >= {options.margin_s:g} s from a lane change (lane model "
        f"{options.lane_model}) -> {args.out}"
    )
    for reason, n in summary.reasons.items():
        print(f"  not kept, {reason}: {n}")
    if summary.kept == 0:
        print(
            "warning: no frame kept: lower --min-posterior or --margin, or check the drive "
            "lies on the map (lanenav correct shows the decode)",
            file=sys.stderr,
        )
    return 0
