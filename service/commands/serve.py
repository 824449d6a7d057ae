"""``lanenav serve``: run the HTTP service (POST /localize) with uvicorn.

Settings come from ``LANENAV_*`` environment variables; the flags override them. The
map and the weights are loaded before the server binds its port, so a missing or broken
file stops start-up with a one-line reason (exit 2) instead of a traceback. The model is
loaded on the inference thread that runs it (``service/inference.py``); ``--workers N``
starts N processes (``service/http/server.py``).
"""

from __future__ import annotations

import argparse
import logging
from pathlib import Path

from service.commands.args import SHIPPED_WEIGHTS_TEXT, add_map_origin, add_weights
from service.commands.errors import CommandError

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
    add_map_origin(parser, default_text="LANENAV_MAP_ORIGIN, else the map's own")
    add_weights(
        parser, onnx=True, default_text="LANENAV_WEIGHTS_PATH, else " + SHIPPED_WEIGHTS_TEXT
    )
    parser.add_argument(
        "--workers",
        type=int,
        default=None,
        help="server processes, each with its own model and cores/N model threads "
        "(default: LANENAV_WORKERS, else 1)",
    )
    parser.add_argument(
        "--backend",
        choices=("torch", "onnx"),
        default=None,
        help="inference runtime: torch or ONNX Runtime (default: LANENAV_BACKEND, else onnx)",
    )


def _refusal(what: str, exc: BaseException) -> CommandError:
    """``what: reason`` on one line (a pydantic or uvicorn message may span several)."""
    reason = " ".join(str(exc).split()) or type(exc).__name__
    return CommandError(f"{what}: {reason}")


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
        field = ".".join(str(p) for p in first["loc"]) or "lane model"
        raise _refusal("bad setting", ValueError(f"{field}: {first['msg']}")) from e

    from mapmatch import MapMatchError, load_map

    if not settings.map_path.is_file():
        raise _refusal(
            "cannot load the map", FileNotFoundError(f"no map file at {settings.map_path}")
        )
    try:
        hdmap = load_map(settings.map_path, origin=settings.map_origin)
    except (MapMatchError, OSError, ValueError) as e:
        raise _refusal("cannot load the map", e) from e

    from model import ModelError
    from service.http.server import configure_process
    from service.inference import InferencePool, load_predictor, warm_up

    configure_process(settings)
    # Loaded on the inference thread that will run it (service/inference.py says why).
    pool = InferencePool(
        settings.queue_size, settings.retry_after_s, settings.threads_per_process()
    )
    try:
        predictor = pool.call(load_predictor, settings)
    except (ModelError, OSError, ValueError, RuntimeError) as e:
        pool.shutdown()
        raise _refusal("cannot load the weights", e) from e
    if settings.workers > 1:
        pool.shutdown()
        return _serve_processes(settings, predictor)
    pool.call(warm_up, predictor)

    import uvicorn

    from service.http.app import create_app
    from service.http.server import uvicorn_options

    app = create_app(settings, predictor=predictor, hdmap=hdmap, pool=pool)
    log.info("serving on http://%s:%d (map %s)", settings.host, settings.port, hdmap.name)
    try:
        uvicorn.run(app, **uvicorn_options(settings))
    except OSError as e:  # e.g. port in use (uvicorn usually exits itself, with code 1)
        raise _refusal("cannot start the server", e) from e
    return 0


def _serve_processes(settings, predictor) -> int:
    """``--workers N``: N uvicorn worker processes, each loading its own model."""
    import tempfile

    import uvicorn

    from service.http.server import (
        WORKER_HEALTHCHECK_S,
        child_environment,
        export_environment,
        uvicorn_options,
    )

    with tempfile.TemporaryDirectory(prefix="lanenav-serve-") as tmp:
        weights = settings.weights_path
        if predictor.backend == "onnx" and (weights is None or weights.suffix != ".onnx"):
            # export once here, not once per process
            weights = Path(tmp) / "model.onnx"
            weights.write_bytes(predictor.onnx_bytes())
        del predictor
        export_environment(child_environment(settings, None if weights is None else str(weights)))
        log.info(
            "serving on http://%s:%d with %d processes x %d model threads",
            settings.host,
            settings.port,
            settings.workers,
            settings.threads_per_process(),
        )
        try:
            uvicorn.run(
                "service.http.app:create_app_from_env",
                factory=True,
                workers=settings.workers,
                timeout_worker_healthcheck=WORKER_HEALTHCHECK_S,
                **uvicorn_options(settings),
            )
        except OSError as e:
            raise _refusal("cannot start the server", e) from e
    return 0
