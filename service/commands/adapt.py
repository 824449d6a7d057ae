"""``lanenav adapt``: adapt weights to a team's camera without labels, by re-estimating
the backbone's batch-norm statistics on its frames (:mod:`model.adapt`)."""

from __future__ import annotations

import argparse
from pathlib import Path

from service.commands.args import add_weights
from service.commands.errors import CommandError


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--frames",
        type=Path,
        required=True,
        help="folder of unlabelled frames of the camera to adapt to (JPEG/PNG, searched "
        "recursively)",
    )
    parser.add_argument("--out", type=Path, required=True, help="adapted checkpoint (.pt)")
    add_weights(parser)
    parser.add_argument(
        "--batch-size", type=int, default=16, help="frames per forward pass (statistics per batch)"
    )


def run(args: argparse.Namespace) -> int:
    from model.adapt import adapt_checkpoint
    from model.errors import ModelError
    from model.predictor import DEFAULT_WEIGHTS

    weights = args.weights or DEFAULT_WEIGHTS
    if args.batch_size < 1:
        raise CommandError("--batch-size must be >= 1")
    if args.out.resolve() == Path(weights).resolve():
        raise CommandError("--out must not overwrite --weights")
    try:
        res = adapt_checkpoint(weights, args.frames, args.out, batch_size=args.batch_size)
    except (ModelError, OSError, ValueError) as e:
        raise CommandError(str(e)) from e
    print(
        f"adapted {res.layers} batch-norm layers of {weights} on {res.frames} frames of "
        f"{args.frames} ({res.skipped} unreadable, skipped) -> {args.out}"
    )
    print(
        f"the lane-likelihood calibration was not carried over: `lanenav calibrate --weights "
        f"{args.out}` fits one"
    )
    return 0
