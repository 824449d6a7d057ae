"""``lanenav serve``: run the HTTP service (POST /localize) with uvicorn.

Settings come from ``LANENAV_*`` environment variables; the flags override them. The
map and the weights are loaded before the server binds its port, so a missing or broken
file stops start-up with a one-line reason (exit 2) instead of a traceback.
"""

from __future__ import annotations

import argparse
import logging
import sys
from pathlib import Path

log = logging.getLogger(__name__)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--host", default=None, help="bind address (default: LANENAV_HOST, else 127.0.0.1)"
    )
    parser.add_argument(
        "--port", type=int, default=None, help="TCP port (default: LANENAV_PORT, else 8000)"
    )
    parser.add_argument(
        "--map",
        type=Path,
        default=None,
        help="HD map, Lanelet2 .osm/.osm_xy, OpenDRIVE .xodr, OpenStreetMap .osm/.osm.pbf or "
        "GeoJSON lanes (default: LANENAV_MAP_PATH, else mapmatch/data/demo_city.osm)",
    )
    parser.add_argument(
        "--map-origin",
        default=None,
        metavar="LAT,LON",
        help="degrees where the map's local (0, 0) lies, for maps in metres without a usable "
        "georeference (default: LANENAV_MAP_ORIGIN, else the map's own)",
    )
    parser.add_argument(
        "--weights",
        type=Path,
        default=None,
        help="checkpoint .pt or .onnx (default: LANENAV_WEIGHTS_PATH, else "
        "model/weights/default.pt)",
    )
    parser.add_argument(
        "--workers",
        type=int,
        default=None,
        help="inference threads in this one process (default: LANENAV_WORKERS, else one per core)",
    )
    parser.add_argument(
        "--backend",
        choices=("torch", "onnx"),
        default=None,
        help="inference runtime: torch or ONNX Runtime (default: LANENAV_BACKEND, else torch)",
    )


def _fail(what: str, exc: BaseException) -> int:
    reason = " ".join(str(exc).split()) or type(exc).__name__
    print(f"lanenav serve: {what}: {reason}", file=sys.stderr)
    return 2


def load_settings(args: argparse.Namespace):
    """Settings from the environment with the flags that were given on top."""
    from service.settings import Settings

    overrides = {
        "host": args.host,
        "port": args.port,
        "map_path": args.map,
        "map_origin": getattr(args, "map_origin", None),
        "weights_path": args.weights,
        "workers": args.workers,
        "backend": args.backend,
    }
    return Settings(**{k: v for k, v in overrides.items() if v is not None})


def run(args: argparse.Namespace) -> int:
    from pydantic import ValidationError

    try:
        settings = load_settings(args)
    except ValidationError as e:
        first = e.errors()[0]
        field = ".".join(str(p) for p in first["loc"])
        return _fail("bad setting", ValueError(f"{field}: {first['msg']}"))

    from mapmatch import MapMatchError, load_map

    if not settings.map_path.is_file():
        return _fail(
            "cannot load the map", FileNotFoundError(f"no map file at {settings.map_path}")
        )
    try:
        hdmap = load_map(settings.map_path, origin=settings.map_origin)
    except (MapMatchError, OSError, ValueError) as e:
        return _fail("cannot load the map", e)

    import torch

    from model import EgoLanePredictor, ModelError

    # Each inference thread gets its share of the cores; more would oversubscribe them.
    threads = max(1, (torch.get_num_threads() or 1) // settings.workers)
    torch.set_num_threads(threads)
    try:
        predictor = EgoLanePredictor.from_pretrained(
            settings.weights_path,
            backend=settings.backend,
            threshold=settings.threshold,
            intra_op_threads=threads,
        )
    except (ModelError, OSError, ValueError, RuntimeError) as e:
        return _fail("cannot load the weights", e)

    import uvicorn

    from service.app import create_app

    app = create_app(settings, predictor=predictor, hdmap=hdmap)
    log.info("serving on http://%s:%d (map %s)", settings.host, settings.port, hdmap.name)
    try:
        uvicorn.run(app, host=settings.host, port=settings.port, log_level="info")
    except OSError as e:  # e.g. port in use (uvicorn usually exits itself, with code 1)
        return _fail("cannot start the server", e)
    return 0
