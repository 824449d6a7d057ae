"""``lanenav synth``: render a synthetic split to JPEG frames + ``labels.jsonl``."""

from __future__ import annotations

import argparse
import sys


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
    parser.add_argument(
        "--look",
        choices=LOOK_CHOICES,
        default=None,
        help="render one look family (plain is held out of training: the unseen-look test); "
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


# The look families of model.synth.look.LOOK_FAMILIES (a test keeps them equal): listed
# here so that `lanenav --help` does not import the renderer.
LOOK_CHOICES = ("classic", "plain", "photo", "wild")


def _fail(msg: str) -> int:
    print(f"lanenav synth: error: {msg}", file=sys.stderr)
    return 2


def run(args: argparse.Namespace) -> int:
    import json
    import math
    import os
    import shutil
    import tempfile
    from pathlib import Path

    import cv2
    import numpy as np

    from model.synth.dataset import camera_of, render_frame, render_setup, sample_map_setup
    from model.synth.preview import annotate, contact_sheet, overlay_lanes
    from model.synth.splits import SPLITS, frame_rng
    from model.synth.visibility import INVISIBLE_CONTRAST, frame_visibility, summarise

    if args.split not in SPLITS:
        return _fail(f"unknown split {args.split!r}; expected one of {', '.join(SPLITS)}")
    if args.count < 1:
        return _fail(f"--count must be at least 1, got {args.count}")
    size = None
    if args.size is not None:
        size = _size(args.size)
        if size is None:
            return _fail(f"--size must be WxH with two integers of at least 8, got {args.size!r}")
    out = Path(args.out)
    if (out / "labels.jsonl").exists():
        return _fail(f"{out} already holds labels.jsonl; choose an empty folder")
    maps = []  # (path, hdmap, stretches) per --map
    if args.maps:
        from service.map_scenes import load_map, map_name, sample_stretches

        per_map = -(-args.count // len(args.maps))
        for k, path in enumerate(args.maps):
            try:
                hdmap = load_map(path)
            except Exception as e:  # the loaders' errors name the file and the problem
                return _fail(str(e))
            rng = np.random.default_rng([args.seed, k])
            got = sample_stretches(hdmap, per_map, rng, name=map_name(path))
            if not got:
                return _fail(f"{path}: no carriageway with a well-defined lane count found")
            if len(got) < per_map:
                print(
                    f"lanenav synth: {path}: only {len(got)} usable poses; "
                    "frames reuse them with other cameras",
                    file=sys.stderr,
                )
            maps.append((path, hdmap, got))

    def frame(i: int):
        """(image, labels dict, projected lines, lane map or None) of frame ``i``."""
        if not maps:
            img, lab, lines = render_frame(
                args.split,
                args.part,
                args.seed,
                i,
                size,
                with_lines=True,
                look=args.look,
                dense=args.dense,
            )
            return img, lab.to_dict(), lines, lab.lane_map
        path, hdmap, stretches = maps[i % len(maps)]
        st = stretches[(i // len(maps)) % len(stretches)]
        rng = frame_rng(f"map|{args.split}|{args.look}", args.part, args.seed, i)
        setup = sample_map_setup(st, args.split, rng, size, look=args.look)
        img, lab, lines = render_setup(setup, rng, size, with_lines=True, dense=args.dense)
        cam = camera_of(setup)
        lat, lon = hdmap.to_wgs84(float(cam.position_m[0]), float(cam.position_m[1]))
        d = lab.to_dict()
        d.update(
            map=st.map_name or Path(path).name,
            map_lane_id=st.lane_id,
            lat_deg=lat,
            lon_deg=lon,
            heading_deg=float(
                (setup.road.heading_deg(0.0) + setup.vehicle_yaw_deg + setup.mount_yaw_deg) % 360.0
            ),
        )
        return img, d, lines, lab.lane_map

    try:
        out.parent.mkdir(parents=True, exist_ok=True)
        tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.", dir=out.parent))
    except OSError as e:
        return _fail(f"cannot write to {out}: {e.strerror or e}")
    try:
        tiles = []
        lines_out = []
        vis = []
        for i in range(args.count):
            img, labels, lines, lane_map = frame(i)
            stem = f"{args.split}_{args.part}_{args.seed}_{i:06d}"
            name = f"{stem}.jpg"
            if not cv2.imwrite(str(tmp / name), img, [cv2.IMWRITE_JPEG_QUALITY, int(args.quality)]):
                raise OSError(f"could not write {name}")
            if lane_map is not None and not cv2.imwrite(str(tmp / f"{stem}.lanes.png"), lane_map):
                raise OSError(f"could not write {stem}.lanes.png")
            d = {
                "file": name,
                "split": args.split,
                "part": args.part,
                "seed": args.seed,
                "index": i,
                "look": args.look or "mixed",
            }
            d.update(labels)
            if lane_map is not None:
                v = frame_visibility(img, lane_map)
                vis.append(v)
                d.update(
                    paint_contrast=round(v.paint_contrast, 1)
                    if math.isfinite(v.paint_contrast)
                    else None,
                    road_luma=round(v.road_luma, 1) if math.isfinite(v.road_luma) else None,
                )
            lines_out.append(json.dumps(d))
            if args.preview and len(tiles) < 16:
                # every other tile shows the dense lane map over the frame
                dense_tile = lane_map is not None and len(tiles) % 2 == 1
                shown = overlay_lanes(img, lane_map) if dense_tile else img
                tiles.append(annotate(shown, d, lines))
        # labels.jsonl last: a folder with it is complete
        (tmp / "labels.jsonl.part").write_text("\n".join(lines_out) + "\n")
        os.replace(tmp / "labels.jsonl.part", tmp / "labels.jsonl")
        if out.exists():
            for p in tmp.iterdir():
                os.replace(p, out / p.name)
            shutil.rmtree(tmp, ignore_errors=True)
        else:
            os.replace(tmp, out)
        if args.preview:
            if not cv2.imwrite(
                str(args.preview),
                contact_sheet(tiles, cols=4, tile_w=256),
                [cv2.IMWRITE_PNG_COMPRESSION, 9],
            ):
                return _fail(f"could not write preview {args.preview}")
    except OSError as e:
        shutil.rmtree(tmp, ignore_errors=True)
        return _fail(f"cannot write to {out}: {e.strerror or e}")
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    print(f"wrote {args.count} frames of {args.split}/{args.part} to {out}")
    if vis:
        st = summarise(vis)
        print(
            f"paint below {INVISIBLE_CONTRAST:.0f} luma levels of contrast in "
            f"{st['invisible']:.1%} of frames with paint in view; dark road in {st['dark']:.1%}; "
            f"median paint contrast {st['median_contrast']:.0f}"
        )
    return 0
