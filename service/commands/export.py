"""``lanenav export --format onnx --out FILE``: export EgoLaneNet to ONNX."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--format", choices=("onnx",), default="onnx", help="export format (only ONNX)"
    )
    parser.add_argument("--out", required=True, help="output .onnx file (overwritten)")
    src = parser.add_mutually_exclusive_group()
    src.add_argument(
        "--weights", default=None, help="checkpoint (default: model/weights/default.pt)"
    )
    src.add_argument(
        "--random-init",
        action="store_true",
        help="export an untrained network (for tests and timing only)",
    )
    parser.add_argument(
        "--config",
        choices=("lite", "paper"),
        default="lite",
        help="network size, with --random-init",
    )
    parser.add_argument("--opset", type=int, default=17, help="ONNX operator-set version")
    parser.add_argument(
        "--seed", type=int, default=0, help="torch seed of the weights, with --random-init"
    )


def run(args: argparse.Namespace) -> int:
    import logging

    import torch

    from model import EgoLaneNet, ModelConfig, ModelError, load_checkpoint
    from model.onnx_backend import export_onnx
    from model.predictor import DEFAULT_WEIGHTS, attach_sidecars

    log = logging.getLogger("lanenav.export")
    try:
        if args.random_init:
            torch.manual_seed(args.seed)
            cfg = ModelConfig.lite() if args.config == "lite" else ModelConfig.paper()
            net = EgoLaneNet(cfg).eval()
            meta = {"name": f"random-init-{args.config}", "version": "0", "random_init": True}
        else:
            path = args.weights if args.weights is not None else DEFAULT_WEIGHTS
            net, cfg, meta = load_checkpoint(path)
            # the calibration and the domain check fitted for these weights travel along
            meta = attach_sidecars(meta, Path(path))
        out = export_onnx(net, args.out, meta=meta, opset=args.opset)
    except (ModelError, ValueError, OSError) as e:
        print(f"lanenav export: {e}", file=sys.stderr)
        return 2
    log.info("wrote %s (%.1f MB, opset %d)", out, out.stat().st_size / 1e6, args.opset)
    return 0
