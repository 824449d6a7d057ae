"""``lanenav eval-real``: acceptance, uncertainty and lane-line lower-bound consistency on
real frames (TuSimple / CULane lane-line labels; see ``model/real_frames.py``)."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--frames", required=True, help="folder of real frames (searched recursively)")
    p.add_argument("--weights", default=None, help="checkpoint (default: the shipped model)")
    p.add_argument("--out", default=None, help="write the full report as JSON here")


def run(args: argparse.Namespace) -> int:
    from model.errors import ModelError
    from model.real_frames import check_frames
    from service.inference import load_predictor, settings_from_flags

    root = Path(args.frames)
    if not root.is_dir():
        print(f"lanenav eval-real: no folder {root}", file=sys.stderr)
        return 2
    try:
        predictor = load_predictor(settings_from_flags(weights_path=args.weights, backend="torch"))
    except (ModelError, ValueError) as e:
        print(f"lanenav eval-real: {e}", file=sys.stderr)
        return 2
    report = check_frames(predictor, root, predictor.config.num_classes)
    if not report["frames"]:
        print(f"lanenav eval-real: no JPEG/PNG frames under {root}", file=sys.stderr)
        return 2

    def pct(v):
        return "-" if v is None else f"{100 * v:.1f} %"

    print(f"frames {report['frames']} (with lane-line labels {report['labelled']})")
    print(
        f"accepted {pct(report['accepted_share'])}, mean chosen-head uncertainty "
        f"{report['mean_uncertainty']:.3f}"
    )
    print(
        f"consistent with the lane-line lower bound: {pct(report['consistent_share'])} "
        f"(accepted only: {pct(report['consistent_share_accepted'])})"
    )
    if args.out:
        Path(args.out).write_text(json.dumps(report, indent=2) + "\n")
        print(f"report written to {args.out}")
    return 0
