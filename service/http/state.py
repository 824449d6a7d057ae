"""What the app's lifespan builds (:class:`ServiceState`) and the dependency that hands
it to a route (:data:`StateDep`)."""

from __future__ import annotations

import hashlib
import logging
import os
from typing import Annotated, Any

from fastapi import Depends, Request

from service.errors import NotReady
from service.http.metrics import Metrics
from service.http.schemas import ModelOut
from service.inference import InferencePool
from service.localize import Localizer
from service.settings import Settings
from service.track_token import TrackCodec

log = logging.getLogger(__name__)


def track_codec(settings: Settings, map_id: str) -> TrackCodec:
    """The signer of track tokens, keyed by ``LANENAV_SECRET`` (``lanenav serve --workers
    N`` draws one for all its processes when it is unset)."""
    if settings.secret:
        # hashed so that a secret of any length makes a full-size HMAC key
        key = hashlib.sha256(settings.secret.encode()).digest()
    else:
        log.warning(
            "LANENAV_SECRET is not set: track tokens are signed with a random "
            "per-process secret and will not survive a restart"
        )
        key = os.urandom(32)
    return TrackCodec(key, map_id, settings.track_ttl_s)


class ServiceState:
    """Settings, model, map, localizer, token codec, inference pool, metrics."""

    def __init__(
        self,
        settings: Settings,
        predictor: Any,
        hdmap: Any,
        metrics: Metrics,
        pool: InferencePool,
    ) -> None:
        self.settings = settings
        self.predictor = predictor
        self.hdmap = hdmap
        self.metrics = metrics
        self.pool = pool
        self.localizer = Localizer(predictor, hdmap, params=settings.lane_model_params())
        self.codec = track_codec(settings, self.localizer.map_id)
        self.api_keys = tuple(settings.api_keys)
        self.model_info = ModelOut(
            name=str(getattr(predictor, "name", "unknown")),
            version=str(getattr(predictor, "version", "unknown")),
        )


async def get_state(request: Request) -> ServiceState:
    """The loaded state; 503 ``not_ready`` before the lifespan has built it. ``async``:
    a plain ``def`` dependency would cost a thread hop per request."""
    state = getattr(request.app.state, "service", None)
    if state is None:
        raise NotReady("model and map are not loaded yet")
    return state


StateDep = Annotated[ServiceState, Depends(get_state)]
