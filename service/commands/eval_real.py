"""``lanenav eval-real``: on real frames, accuracy against the hand labels (per head, and
of the accepted decisions, beside the constant-answer floor), acceptance, uncertainty and
lane-line lower-bound consistency (TuSimple / CULane lane-line labels; see
``model/real_frames.py``). For measuring only: never tune on these frames."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from service.commands.args import add_weights
from service.commands.errors import CommandError


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--frames", required=True, help="folder of real frames (searched recursively)")
    add_weights(p)
    p.add_argument("--out", default=None, help="write the full report as JSON here")
    p.add_argument(
        "--labels",
        default=None,
        help="hand labels (JSON, paths relative to --frames; default: the labels shipped "
        "for ../shared/data/frames, model/real_photo_labels.json)",
    )


def run(args: argparse.Namespace) -> int:
    from model.errors import ModelError
    from model.real_frames import HAND_LABELS, check_frames, read_hand_labels
    from service.inference import load_predictor, settings_from_flags

    root = Path(args.frames)
    if not root.is_dir():
        raise CommandError(f"no folder {root}")
    try:
        predictor = load_predictor(settings_from_flags(weights_path=args.weights, backend="torch"))
    except (ModelError, ValueError) as e:
        raise CommandError(str(e)) from e
    labels_path = Path(args.labels) if args.labels else HAND_LABELS
    hand_labels = None
    if args.labels or HAND_LABELS.is_file():
        try:
            hand_labels = read_hand_labels(labels_path)
        except (OSError, ValueError, KeyError, TypeError) as e:
            raise CommandError(f"cannot read hand labels {labels_path}: {e}") from e
    report = check_frames(predictor, root, predictor.config.num_classes, hand_labels)
    if not report["frames"]:
        raise CommandError(f"no JPEG/PNG frames under {root}")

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
    hand = report["hand_labels"]
    if hand and hand["labelled_sides"]:
        print(
            f"hand labels: {hand['labelled_sides']} sides of {hand['labelled_frames']} frames; "
            f"head accuracy {pct(hand['head_accuracy'])} ({hand['head_correct']} right; "
            f"always 0: {pct(hand['always_zero'])}, chance {pct(hand['chance'])})"
        )
        print(
            f"accepted decisions: {hand['decisions_accepted_correct']} of "
            f"{hand['decisions_accepted']} right ({pct(hand['decision_precision'])}), "
            f"coverage {pct(hand['decision_coverage'])} of {hand['decisions_labelled']} "
            "decisions on a labelled head"
        )
    elif hand_labels is not None:
        print(f"hand labels: none of {labels_path} lies under {root}")
    if args.out:
        Path(args.out).write_text(json.dumps(report, indent=2) + "\n")
        print(f"report written to {args.out}")
    return 0
