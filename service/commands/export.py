"""``lanenav export --format onnx --out FILE``: export EgoLaneNet to ONNX."""

from __future__ import annotations

import argparse
from pathlib import Path

from service.commands.args import add_network_size, add_weights
from service.commands.errors import CommandError


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--format", choices=("onnx",), default="onnx", help="export format (only ONNX)"
    )
    parser.add_argument("--out", required=True, help="output .onnx file (overwritten)")
    src = parser.add_mutually_exclusive_group()
    add_weights(src)
    src.add_argument(
        "--random-init",
        action="store_true",
        help="export an untrained network (for tests and timing only)",
    )
    add_network_size(parser, "network size, with --random-init")
    parser.add_argument("--opset", type=int, default=17, help="ONNX operator-set version")
    parser.add_argument(
        "--seed", type=int, default=0, help="torch seed of the weights, with --random-init"
    )


def run(args: argparse.Namespace) -> int:
    import logging

    from model import ModelError
    from model.onnx_backend import export_onnx
    from model.predictor import DEFAULT_WEIGHTS, attach_sidecars
    from service.inference import load_network, random_network

    log = logging.getLogger("lanenav.export")
    try:
        if args.random_init:
            net, _cfg, meta = random_network(args.config, args.seed)
        else:
            net, _cfg, meta = load_network(args.weights)
            # the calibration and the domain check fitted for these weights travel along
            meta = attach_sidecars(meta, Path(args.weights or DEFAULT_WEIGHTS))
        out = export_onnx(net, args.out, meta=meta, opset=args.opset)
    except (ModelError, ValueError, OSError) as e:
        raise CommandError(str(e)) from e
    log.info("wrote %s (%.1f MB, opset %d)", out, out.stat().st_size / 1e6, args.opset)
    return 0
