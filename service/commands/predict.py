"""``lanenav predict IMAGE``: run the ego-lane network on one image, print JSON."""

from __future__ import annotations

import argparse
import json
import sys


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("image", help="JPEG or PNG file")
    parser.add_argument(
        "--weights",
        default=None,
        help="checkpoint (.pt) or .onnx (default: model/weights/default.pt)",
    )
    parser.add_argument("--backend", choices=("torch", "onnx"), default="torch")
    parser.add_argument(
        "--threshold", type=float, default=None, help="accept when u <= T (default 0.5)"
    )


def run(args: argparse.Namespace) -> int:
    from pathlib import Path

    from model import EgoLanePredictor, ModelError
    from model.preprocess import decode_image_scaled

    try:
        data = Path(args.image).read_bytes()
    except OSError as e:
        print(f"lanenav predict: cannot read {args.image}: {e.strerror}", file=sys.stderr)
        return 2
    try:
        predictor = EgoLanePredictor.from_pretrained(
            args.weights, backend=args.backend, threshold=args.threshold
        )
        cfg = predictor.config
        image, size_wh = decode_image_scaled(data, (cfg.input_width, cfg.input_height))
        pred = predictor.predict(image, original_size_wh=size_wh)
    except (ModelError, ValueError) as e:
        print(f"lanenav predict: {e}", file=sys.stderr)
        return 2
    out = {
        "image": str(args.image),
        "image_size_wh": list(size_wh),
        "decoded_size_wh": [int(image.shape[1]), int(image.shape[0])],
        "model": {"name": predictor.name, "version": predictor.version, "backend": args.backend},
        "threshold": predictor.threshold,
        **pred.to_dict(),
    }
    print(json.dumps(out, indent=2))
    return 0
