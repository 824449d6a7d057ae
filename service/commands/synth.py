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


def _fail(msg: str) -> int:
    print(f"lanenav synth: error: {msg}", file=sys.stderr)
    return 2


def run(args: argparse.Namespace) -> int:
    import json
    import os
    import shutil
    import tempfile
    from pathlib import Path

    import cv2

    from model.synth.dataset import render_frame
    from model.synth.preview import annotate, contact_sheet
    from model.synth.splits import SPLITS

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
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
        tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.", dir=out.parent))
    except OSError as e:
        return _fail(f"cannot write to {out}: {e.strerror or e}")
    try:
        tiles = []
        lines_out = []
        for i in range(args.count):
            img, lab, lines = render_frame(
                args.split, args.part, args.seed, i, size, with_lines=True
            )
            name = f"{args.split}_{args.part}_{args.seed}_{i:06d}.jpg"
            if not cv2.imwrite(str(tmp / name), img, [cv2.IMWRITE_JPEG_QUALITY, int(args.quality)]):
                raise OSError(f"could not write {name}")
            d = {
                "file": name,
                "split": args.split,
                "part": args.part,
                "seed": args.seed,
                "index": i,
            }
            d.update(lab.to_dict())
            lines_out.append(json.dumps(d))
            if args.preview and len(tiles) < 16:
                tiles.append(annotate(img, d, lines))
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
    return 0
