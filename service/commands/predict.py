"""``lanenav predict IMAGE|FOLDER ...``: run the ego-lane network on images, print JSON.

The model is loaded once for all images of the call (loading costs seconds, one frame
milliseconds). Each image gives one JSON object whose ``lane`` has the field names of the
``lane`` of ``POST /localize`` — without a map, so ``lane_count`` and
``lane_probabilities`` are null and only the chosen head's side of ``from_left`` /
``from_right`` is known, as in the service's answer when no road matched.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

from service.commands.args import add_weights
from service.commands.errors import CommandError

IMAGE_SUFFIXES = (".jpg", ".jpeg", ".png")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "images",
        nargs="+",
        metavar="IMAGE",
        help="JPEG or PNG file, or a folder (its *.jpg, *.jpeg, *.png, not recursive); "
        "several may be given. One image: one indented JSON object; several: one JSON "
        "object per line (JSON Lines), in the order given",
    )
    add_weights(parser, onnx=True)
    parser.add_argument(
        "--backend",
        choices=("torch", "onnx"),
        default="torch",
        help="inference runtime: torch or ONNX Runtime",
    )
    parser.add_argument(
        "--threshold",
        type=float,
        default=None,
        help="uncertainty threshold in [0, 1]: accepted when the chosen head's uncertainty "
        "is <= it (default: the checkpoint's, 0.5 for the shipped model)",
    )


def _report_image_failure(msg: str) -> None:
    # One image that cannot be read does not stop the others (the exit status says 2 at
    # the end), so this is printed here rather than raised as a CommandError.
    print(f"lanenav predict: {msg}", file=sys.stderr)


def expand_images(items: list[str]) -> list[Path]:
    """Files as given, folders replaced by their images sorted by name.

    Raises ``ValueError`` naming the first item that is neither an image file nor a folder
    holding one (before any model is loaded, so a typo costs nothing)."""
    paths: list[Path] = []
    for item in items:
        p = Path(item)
        if p.is_dir():
            found = sorted(
                q for q in p.iterdir() if q.is_file() and q.suffix.lower() in IMAGE_SUFFIXES
            )
            if not found:
                raise ValueError(f"{p}: no {', '.join(IMAGE_SUFFIXES)} file in this folder")
            paths.extend(found)
        elif p.is_file():
            paths.append(p)
        else:
            raise ValueError(f"cannot read {p}: no such file or folder")
    return paths


def lane_fields(pred) -> dict:
    """``lane`` of ``POST /localize`` (``service/http/schemas.py`` ``LaneOut``) for a prediction
    without a map, rounded as the service rounds."""
    from service import rounding

    return {
        "head": pred.head,
        "index": int(pred.index),
        # without a lane count only the chosen head's side is known (service/localize.py)
        "from_left": int(pred.index) if pred.head == "left" else None,
        "from_right": int(pred.index) if pred.head == "right" else None,
        "lane_count": None,
        "probabilities": {k: rounding.probabilities(v) for k, v in pred.probs.items()},
        "uncertainty": {k: rounding.probability(v) for k, v in pred.uncertainty.items()},
        "accepted": bool(pred.accepted),
        "in_domain": pred.in_domain,
        "lane_probabilities": None,
        "confidence": None,  # the lane model's, which needs a map
    }


def run(args: argparse.Namespace) -> int:
    from model import ModelError
    from model.preprocess import decode_image_scaled
    from service import rounding
    from service.inference import load_predictor, settings_from_flags

    try:
        paths = expand_images(args.images)
    except ValueError as e:
        raise CommandError(str(e)) from e
    try:
        predictor = load_predictor(settings_from_flags(
            weights_path=args.weights, backend=args.backend, threshold=args.threshold
        ))  # fmt: skip
    except (ModelError, ValueError) as e:
        raise CommandError(str(e)) from e
    cfg = predictor.config
    model = {"name": predictor.name, "version": predictor.version, "backend": predictor.backend}
    single = len(args.images) == 1 and len(paths) == 1 and not Path(args.images[0]).is_dir()
    failed = 0
    for path in paths:
        try:
            data = path.read_bytes()
        except OSError as e:
            _report_image_failure(f"cannot read {path}: {e.strerror}")
            failed += 1
            continue
        try:
            t0 = time.perf_counter()
            image, size_wh = decode_image_scaled(data, (cfg.input_width, cfg.input_height))
            t1 = time.perf_counter()
            pred = predictor.predict(image, original_size_wh=size_wh)
            t2 = time.perf_counter()
        except (ModelError, ValueError) as e:
            _report_image_failure(f"{path}: {e}" if not single else str(e))
            failed += 1
            continue
        out = {
            "image": str(path),
            "image_size_wh": list(size_wh),
            "decoded_size_wh": [int(image.shape[1]), int(image.shape[0])],
            "lane": lane_fields(pred),
            "vanishing_point_px": rounding.pixels(pred.vanishing_point_px),
            "horizon": rounding.image_line(pred.horizon),
            "threshold": predictor.threshold,
            "timing_ms": {"decode": round((t1 - t0) * 1e3, 3), "model": round((t2 - t1) * 1e3, 3)},
            "model": model,
        }
        print(json.dumps(out, indent=2) if single else json.dumps(out), flush=True)
    return 2 if failed else 0
