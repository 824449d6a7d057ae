"""The FastAPI app: ``create_app`` wires settings, state, routers and middleware.

``create_app(settings, predictor, hdmap, pool)`` builds the app; the model and the map
are loaded in its lifespan (or passed in ready-made by ``lanenav serve`` and tests),
never at import. The model is loaded, warmed up and run on the process's one inference
thread (:mod:`service.inference` says why). The pieces: :mod:`service.http.routes` (thin
routers), :mod:`service.http.form` (the form below the router), :mod:`service.http.responses`,
:mod:`service.http.state`, :mod:`service.http.auth`, :mod:`service.http.middleware`; HTTP statuses are
decided in :mod:`service.errors` only.

``create_app_from_env`` is the factory each ``lanenav serve --workers N`` process calls
(settings from its environment).
"""

from __future__ import annotations

import logging
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager
from typing import Any

from fastapi import FastAPI

from service import errors
from service.http.docs import install_docs
from service.http.image_body import install_openapi
from service.http.metrics import Metrics
from service.http.middleware import (
    METRICS_STATE_KEY,
    BodyLimitMiddleware,
    RequestContextMiddleware,
)
from service.http.routes import api, health
from service.http.state import ServiceState
from service.inference import InferencePool, load_predictor, warm_up
from service.settings import Settings

log = logging.getLogger(__name__)


def _load_map(settings: Settings) -> Any:
    # the one loader of every format, with the origin a metric map may need: the same call
    # as `lanenav serve` makes, so `--workers N` processes load the map the parent checked
    from mapmatch import load_map

    return load_map(settings.map_path, origin=settings.map_origin)


def create_app(
    settings: Settings | None = None,
    predictor: Any = None,
    hdmap: Any = None,
    pool: InferencePool | None = None,
) -> FastAPI:
    """Build the app. ``predictor``/``hdmap`` left None are loaded in the lifespan from
    ``settings.weights_path`` / ``settings.map_path``; ``pool`` left None is started
    there (pass the pool the predictor was loaded and warmed up on, as ``lanenav serve``
    does)."""
    settings = settings or Settings()
    metrics = Metrics()

    @asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[dict[str, Any]]:
        inference = pool or InferencePool(
            settings.queue_size, settings.retry_after_s, settings.threads_per_process()
        )
        p = predictor
        if p is None:
            p = inference.call(load_predictor, settings)
            inference.call(warm_up, p)
        m = hdmap if hdmap is not None else _load_map(settings)
        state = ServiceState(settings, p, m, metrics, inference)
        app.state.service = state
        log.info(
            "ready: model %s %s (%s, %d threads), map %s",
            state.model_info.name,
            state.model_info.version,
            getattr(p, "backend", "?"),
            settings.threads_per_process(),
            m.name,
        )
        try:
            # lifespan state: the server's protocol counts what never reaches the app here
            yield {METRICS_STATE_KEY: metrics}
        finally:
            app.state.service = None
            inference.shutdown()

    app = FastAPI(
        title="lanenav",
        version="0.1.0",
        summary="Lane-level localisation from one camera frame and a coarse GNSS fix.",
        lifespan=lifespan,
        # /docs is served from the package's own files (service/http/docs.py), not a CDN
        docs_url=None,
        redoc_url=None,
    )
    app.state.metrics = metrics
    app.state.service = None
    errors.install_error_handlers(app)
    app.include_router(health)
    app.include_router(api)
    install_docs(app)
    install_openapi(app)
    # Last added is outermost: request context wraps the body limit.
    app.add_middleware(BodyLimitMiddleware, max_bytes=settings.max_body_bytes)
    app.add_middleware(RequestContextMiddleware, metrics=metrics)
    return app


def create_app_from_env() -> FastAPI:
    """The app of one ``lanenav serve --workers N`` process: settings from ``LANENAV_*``
    (the parent process exported them, a shared ``LANENAV_SECRET`` included)."""
    from service.http.server import configure_process

    settings = Settings()
    configure_process(settings)
    return create_app(settings)
