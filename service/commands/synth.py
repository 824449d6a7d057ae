"""``lanenav synth``: render a synthetic split to JPEG frames + ``labels.jsonl``."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from service.commands.args import add_look
from service.commands.errors import CommandError


def _size(text: str) -> tuple[int, int] | None:
    """``WxH`` to ``(W, H)``; None when it is not two integers of at least 8."""
    try:
        w, h = (int(v) for v in text.lower().split("x"))
    except ValueError:
        return None
    return (w, h) if w >= 8 and h >= 8 else None


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--split",
        required=True,
        help="split: mms-urban, mms-suburban, mms-rural (roof camera), phone-horizontal, "
        "phone-vertical, phone-front, phone-pan, phone-tilt (phone cameras)",
    )
    parser.add_argument("--count", type=int, required=True, help="number of frames, at least 1")
    parser.add_argument(
        "--seed", type=int, default=0, help="stream seed (same split, part, seed: same frames)"
    )
    parser.add_argument(
        "--out",
        required=True,
        help="output folder (created; refused if it already holds labels.jsonl)",
    )
    parser.add_argument(
        "--size",
        default=None,
        help="WxH in pixels: write model-input frames (3:2 crop + resize) (default: the "
        "camera's native size)",
    )
    parser.add_argument(
        "--part",
        choices=("train", "val", "test"),
        default="test",
        help="seed partition: train (training draws), val (validation, threshold choice), "
        "test (never seen in training)",
    )
    parser.add_argument("--quality", type=int, default=92, help="JPEG quality, 1-100")
    parser.add_argument(
        "--preview", default=None, help="also write a contact sheet PNG of the first frames"
    )
    add_look(
        parser,
        "render one look family (plain is held out of training: the unseen-look test); "
        "default: the training families mixed",
    )
    parser.add_argument(
        "--map",
        dest="maps",
        action="append",
        default=[],
        metavar="FILE",
        help="draw the road geometry from this HD map (any format mapmatch loads) at "
        "random poses on its lanes, with --split's camera; labels gain map, map_lane_id, "
        "lat_deg, lon_deg, heading_deg (repeatable: frames take the maps in turn)",
    )
    parser.add_argument(
        "--dense",
        action="store_true",
        help="also write <frame>.lanes.png: 255 off-road or sky, 254 marking or boundary, "
        "100+k the lane k right of the ego lane",
    )


def run(args: argparse.Namespace) -> int:
    from model.synth.splits import SPLITS
    from model.synth.visibility import INVISIBLE_CONTRAST, summarise
    from service.datagen.errors import DatagenError
    from service.datagen.frames_out import frame_maker, map_sources, write_frames

    if args.split not in SPLITS:
        raise CommandError(
            f"error: unknown split {args.split!r}; expected one of {', '.join(SPLITS)}"
        )
    if args.count < 1:
        raise CommandError(f"error: --count must be at least 1, got {args.count}")
    size = None
    if args.size is not None:
        size = _size(args.size)
        if size is None:
            raise CommandError(
                f"error: --size must be WxH with two integers of at least 8, got {args.size!r}"
            )
    out = Path(args.out)
    if (out / "labels.jsonl").exists():
        raise CommandError(f"error: {out} already holds labels.jsonl; choose an empty folder")
    try:
        maps = map_sources(args.maps, args.count, args.seed) if args.maps else []
        for src in maps:
            if len(src.stretches) < src.wanted:
                print(
                    f"lanenav synth: {src.path}: only {len(src.stretches)} usable poses; "
                    "frames reuse them with other cameras",
                    file=sys.stderr,
                )
        frame = frame_maker(
            args.split, args.part, args.seed, size, look=args.look, dense=args.dense, maps=maps
        )
        vis = write_frames(
            out,
            args.count,
            frame,
            split=args.split,
            part=args.part,
            seed=args.seed,
            look=args.look,
            quality=args.quality,
            preview=args.preview,
        )
    except DatagenError as e:
        raise CommandError(f"error: {e}") from e
    print(f"wrote {args.count} frames of {args.split}/{args.part} to {out}")
    if vis:
        st = summarise(vis)
        print(
            f"paint below {INVISIBLE_CONTRAST:.0f} luma levels of contrast in "
            f"{st['invisible']:.1%} of frames with paint in view; dark road in {st['dark']:.1%}; "
            f"median paint contrast {st['median_contrast']:.0f}"
        )
    return 0
