"""The FastAPI app: ``POST /localize`` and the health, metrics and info endpoints.

``create_app(settings, predictor, hdmap)`` builds the app; the model and the map are
loaded in its lifespan (or passed in ready-made by ``lanenav serve`` and tests), never
at import. Routers stay thin: they validate the HTTP edge, run
:class:`service.localize.Localizer` in the bounded inference pool and translate its
frozen result into the response schema. HTTP statuses are decided in
:mod:`service.errors` only.

Back-pressure: at most ``workers`` inferences run at once (threads; torch and OpenCV
release the GIL) and at most ``queue_size`` more wait; beyond that a request is answered
503 with ``Retry-After`` at once. Each admitted request has a deadline
(``request_timeout_s``, from admission, queue wait included); past it the answer is 503
``deadline_exceeded`` with ``Retry-After`` (503 rather than 504: the service is no
gateway and the client's remedy is the same as for overload).
"""

from __future__ import annotations

import asyncio
import hashlib
import hmac
import logging
import os
import re
import threading
import time
import uuid
from collections.abc import AsyncIterator, Callable
from concurrent.futures import ThreadPoolExecutor
from contextlib import asynccontextmanager
from typing import Annotated, Any, Literal, TypeVar

from fastapi import APIRouter, Depends, FastAPI, File, Form, Header, Request, UploadFile
from fastapi.responses import JSONResponse, Response
from starlette.types import ASGIApp, Message, Receive, Scope, Send

from service import errors
from service.errors import (
    DeadlineExceeded,
    InvalidInput,
    NotReady,
    Overloaded,
    PayloadTooLarge,
    Unauthorized,
    UnsupportedMediaType,
)
from service.localize import Localization, Localizer
from service.metrics import CONTENT_TYPE, Metrics
from service.schemas import (
    ErrorResponse,
    GuidanceOut,
    HeadUncertainty,
    HeadValues,
    HealthResponse,
    InfoResponse,
    LaneOut,
    LocalizeResponse,
    MapInfo,
    ModelOut,
    PositionOut,
    ReadyResponse,
    TimingOut,
)
from service.settings import Settings
from service.track import TrackCodec

log = logging.getLogger(__name__)
T = TypeVar("T")

_JPEG_MAGIC = b"\xff\xd8\xff"
_PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
_MAX_TRACK_CHARS = 4096
_REQUEST_ID = re.compile(r"^[A-Za-z0-9._-]{1,64}$")


# --- back-pressure -----------------------------------------------------------------------


class InferencePool:
    """Bounded thread pool: ``workers`` running + ``queue_size`` waiting, then 503."""

    def __init__(self, workers: int, queue_size: int, retry_after_s: int) -> None:
        self.workers = workers
        self.capacity = workers + queue_size
        self.retry_after_s = retry_after_s
        self._executor = ThreadPoolExecutor(workers, thread_name_prefix="lanenav-infer")
        self._lock = threading.Lock()
        self._in_flight = 0

    @property
    def in_flight(self) -> int:
        return self._in_flight

    def _release(self, _fut: object) -> None:
        with self._lock:
            self._in_flight -= 1

    async def run(self, fn: Callable[..., T], *args: Any, timeout_s: float, **kw: Any) -> T:
        """``fn(*args, **kw)`` in a worker thread; raises Overloaded / DeadlineExceeded."""
        retry = {"Retry-After": str(self.retry_after_s)}
        with self._lock:
            if self._in_flight >= self.capacity:
                raise Overloaded(
                    f"all {self.workers} inference workers busy and the queue is full",
                    headers=retry,
                )
            self._in_flight += 1
        try:
            fut = self._executor.submit(fn, *args, **kw)
        except BaseException:
            self._release(None)
            raise
        # The slot is freed when the work really ends, not when the client stops waiting:
        # a timed-out inference still occupies its thread.
        fut.add_done_callback(self._release)
        try:
            return await asyncio.wait_for(asyncio.wrap_future(fut), timeout_s)
        except TimeoutError:
            fut.cancel()  # drops it if still queued
            raise DeadlineExceeded(
                f"request not finished within {timeout_s:g} s", headers=retry
            ) from None

    def shutdown(self) -> None:
        self._executor.shutdown(wait=False, cancel_futures=True)


# --- middleware ---------------------------------------------------------------------------


class BodyLimitMiddleware:
    """413 for bodies over ``max_bytes``, decided before the body is read in full.

    A declared ``Content-Length`` over the limit is refused before a byte is read; a
    chunked (or lying) body is counted as it streams and refused once past the limit.
    """

    def __init__(self, app: ASGIApp, max_bytes: int) -> None:
        self.app = app
        self.max_bytes = max_bytes

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        for name, value in scope.get("headers", ()):
            if name == b"content-length":
                try:
                    declared = int(value)
                except ValueError:
                    declared = -1
                if declared < 0 or declared > self.max_bytes:
                    exc = PayloadTooLarge(self.max_bytes)
                    if declared < 0:
                        exc = PayloadTooLarge(self.max_bytes)
                        exc.message = "invalid Content-Length header"
                    await errors.response_for(exc)(scope, receive, send)
                    return
        received = 0
        max_bytes = self.max_bytes

        async def counting_receive() -> Message:
            nonlocal received
            message = await receive()
            if message["type"] == "http.request":
                received += len(message.get("body", b""))
                if received > max_bytes:
                    raise PayloadTooLarge(max_bytes)
            return message

        await self.app(scope, counting_receive, send)


class RequestContextMiddleware:
    """Request id, request metrics, and the 500 answer for anything unexpected.

    Outermost layer: an exception that got past every handler is logged with the request
    id and answered 500 with the envelope (no internals), here rather than in Starlette's
    ServerErrorMiddleware, which would re-raise it after answering.
    """

    def __init__(self, app: ASGIApp, metrics: Metrics) -> None:
        self.app = app
        self.metrics = metrics

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        incoming = dict(scope.get("headers", ())).get(b"x-request-id", b"").decode("latin-1")
        request_id = incoming if _REQUEST_ID.match(incoming) else uuid.uuid4().hex[:16]
        scope.setdefault("state", {})["request_id"] = request_id
        status = 500
        started = False

        async def send_with_id(message: Message) -> None:
            nonlocal status, started
            if message["type"] == "http.response.start":
                started = True
                status = message["status"]
                message["headers"] = [
                    *message.get("headers", []),
                    (b"x-request-id", request_id.encode()),
                ]
            await send(message)

        try:
            await self.app(scope, receive, send_with_id)
        except Exception as exc:
            if started:
                log.error("request %s failed after the response started", request_id, exc_info=exc)
                raise
            status = 500
            await errors.response_for(exc, request_id)(scope, receive, send_with_id)
        finally:
            route = scope.get("route")
            path = getattr(route, "path", None) or "unmatched"
            self.metrics.observe_request(scope.get("method", "?"), path, status)


# --- service state and dependencies --------------------------------------------------------


class ServiceState:
    """What the lifespan builds: settings, localizer, token codec, pool, metrics."""

    def __init__(
        self,
        settings: Settings,
        predictor: Any,
        hdmap: Any,
        metrics: Metrics,
    ) -> None:
        self.settings = settings
        self.predictor = predictor
        self.hdmap = hdmap
        self.metrics = metrics
        self.localizer = Localizer(predictor, hdmap, params=settings.lane_model_params())
        if settings.secret:
            # hashed so that a secret of any length makes a full-size HMAC key
            key = hashlib.sha256(settings.secret.encode()).digest()
        else:
            log.warning(
                "LANENAV_SECRET is not set: track tokens are signed with a random "
                "per-process secret and will not survive a restart"
            )
            key = os.urandom(32)
        self.codec = TrackCodec(key, self.localizer.map_id, settings.track_ttl_s)
        self.pool = InferencePool(settings.workers, settings.queue_size, settings.retry_after_s)
        self.api_keys = tuple(settings.api_keys)
        self.model_info = ModelOut(
            name=str(getattr(predictor, "name", "unknown")),
            version=str(getattr(predictor, "version", "unknown")),
        )


def get_state(request: Request) -> ServiceState:
    state = getattr(request.app.state, "service", None)
    if state is None:
        raise NotReady("model and map are not loaded yet")
    return state


StateDep = Annotated[ServiceState, Depends(get_state)]


def require_api_key(
    request: Request,
    authorization: Annotated[str | None, Header(include_in_schema=False)] = None,
    x_api_key: Annotated[str | None, Header(include_in_schema=False)] = None,
) -> None:
    """With ``LANENAV_API_KEYS`` set: ``Authorization: Bearer <key>`` or ``X-API-Key``."""
    state = get_state(request)
    if not state.api_keys:
        return
    offered = x_api_key
    if authorization and authorization[:7].lower() == "bearer ":
        offered = authorization[7:].strip()
    if not offered:
        raise Unauthorized("missing API key: send 'Authorization: Bearer <key>' or 'X-API-Key'")
    if not any(hmac.compare_digest(offered.encode(), k.encode()) for k in state.api_keys):
        raise Unauthorized("unknown API key")


AuthDep = Depends(require_api_key)

_ERRORS = {
    status: {"model": ErrorResponse, "description": text}
    for status, text in (
        (401, "missing or unknown API key"),
        (413, "body over the size limit, or image over the pixel limit"),
        (415, "image is neither JPEG nor PNG"),
        (422, "missing or invalid field, or undecodable image"),
        (503, "overloaded or deadline exceeded (see Retry-After), or not ready"),
    )
}


# --- routers -----------------------------------------------------------------------------

health = APIRouter(tags=["health"])


@health.get("/healthz", response_model=HealthResponse)
async def healthz() -> HealthResponse:
    """Alive (the process answers)."""
    return HealthResponse(status="ok")


@health.get("/readyz", response_model=ReadyResponse, responses={503: {"model": ReadyResponse}})
async def readyz(request: Request) -> Response:
    """Ready: model and map loaded."""
    state: ServiceState | None = getattr(request.app.state, "service", None)
    body = ReadyResponse(
        ready=state is not None,
        model=state is not None and state.predictor is not None,
        map=state is not None and state.hdmap is not None,
    )
    return JSONResponse(body.model_dump(), status_code=200 if body.ready else 503)


@health.get("/metrics", response_class=Response, responses={200: {"content": {CONTENT_TYPE: {}}}})
async def metrics(request: Request) -> Response:
    """Prometheus text exposition."""
    state: ServiceState | None = getattr(request.app.state, "service", None)
    registry: Metrics = request.app.state.metrics
    text = registry.render(in_flight=state.pool.in_flight if state else 0)
    return Response(text, media_type=CONTENT_TYPE)


api = APIRouter(dependencies=[AuthDep], responses={401: _ERRORS[401], 503: _ERRORS[503]})


@api.get("/v1/info", response_model=InfoResponse, tags=["info"])
async def info(state: StateDep) -> InfoResponse:
    """Model name, version and threshold; map name, bounds and lane count; limits."""
    hdmap = state.hdmap
    return InfoResponse(
        model=state.model_info,
        threshold=float(state.predictor.threshold),
        map=MapInfo(
            name=str(hdmap.name),
            bounds=[float(b) for b in hdmap.bounds_deg],
            max_lane_count=int(hdmap.max_lane_count),
        ),
        max_body_bytes=state.settings.max_body_bytes,
        workers=state.settings.workers,
    )


def _finite(**kw: Any) -> Any:
    return Form(allow_inf_nan=False, **kw)


@api.post(
    "/localize",
    response_model=LocalizeResponse,
    tags=["localize"],
    responses={s: _ERRORS[s] for s in (413, 415, 422)},
)
async def localize(
    state: StateDep,
    image: Annotated[UploadFile, File(description="camera frame, JPEG or PNG")],
    lat: Annotated[float, _finite(ge=-90.0, le=90.0, description="latitude, degrees WGS84")],
    lon: Annotated[float, _finite(ge=-180.0, le=180.0, description="longitude, degrees WGS84")],
    heading: Annotated[
        float | None, _finite(ge=0.0, le=360.0, description="degrees clockwise from north")
    ] = None,
    accuracy: Annotated[
        float | None, _finite(gt=0.0, le=10_000.0, description="fix accuracy (1 sigma), m")
    ] = None,
    timestamp: Annotated[
        float | None, _finite(ge=0.0, le=1e11, description="time of the frame, Unix seconds")
    ] = None,
    target_lane: Annotated[
        int | None, Form(ge=0, le=31, description="wanted lane counted from the left")
    ] = None,
    maneuver: Annotated[
        Literal["straight", "left", "right"] | None,
        Form(description="next manoeuvre (exclusive with target_lane)"),
    ] = None,
    track: Annotated[
        str | None, Form(description="the `track` token of the previous answer")
    ] = None,
) -> LocalizeResponse:
    """Ego lane, lane-snapped position and guidance for one frame and its GNSS fix."""
    from mapmatch import GnssFix

    if target_lane is not None and maneuver is not None:
        raise InvalidInput("give target_lane or maneuver, not both")
    data = await image.read()
    if not (data.startswith(_JPEG_MAGIC) or data.startswith(_PNG_MAGIC)):
        raise UnsupportedMediaType("image must be a JPEG or PNG file")

    now_s = timestamp if timestamp is not None else time.time()
    warnings: list[str] = []
    prior = None
    if track:
        if len(track) > _MAX_TRACK_CHARS:
            warnings.append("track token ignored: malformed")
        else:
            prior, warning = state.codec.decode(track, now_s)
            if warning:
                log.warning("%s", warning)
                warnings.append(warning)
    fix = GnssFix(
        lat_deg=lat,
        lon_deg=lon,
        heading_deg=heading,
        accuracy_m=accuracy if accuracy is not None else 5.0,
        t_s=timestamp,
    )
    try:
        result = await state.pool.run(
            state.localizer.localize_encoded,
            data,
            fix,
            timeout_s=state.settings.request_timeout_s,
            target_lane=target_lane,
            maneuver=maneuver,
            prior=prior,
            t_s=now_s,
        )
    except Overloaded:
        state.metrics.observe_overload()
        raise
    state.metrics.observe_stages(result.timings.as_dict())
    state.metrics.observe_decision(result.lane.accepted)
    token = state.codec.encode(result.track) if result.track is not None else None
    return _response(result, warnings, token, state.model_info)


def _response(
    r: Localization, warnings: list[str], token: str | None, model: ModelOut
) -> LocalizeResponse:
    lane = r.lane
    pos = r.position
    g = r.guidance
    return LocalizeResponse(
        lane=LaneOut(
            head=lane.head,
            index=lane.index,
            from_left=lane.from_left,
            from_right=lane.from_right,
            lane_count=lane.lane_count,
            probabilities=HeadValues(
                left=list(lane.probs["left"]), right=list(lane.probs["right"])
            ),
            uncertainty=HeadUncertainty(**lane.uncertainty),
            accepted=lane.accepted,
            lane_probabilities=list(lane.probs_from_left) if lane.probs_from_left else None,
            confidence=lane.confidence,
        ),
        position=None
        if pos is None
        else PositionOut(
            lat=pos.lat_deg,
            lon=pos.lon_deg,
            road_id=pos.road_id,
            lane_id=pos.lane_id,
            lateral_correction_m=pos.lateral_correction_m,
            heading=pos.heading_deg,
        ),
        guidance=None
        if g is None
        else GuidanceOut(
            action=g.action,
            lanes=int(g.lanes),
            target_lanes=[int(x) for x in g.target_lanes],
            distance_m=g.distance_m,
            message=g.message,
        ),
        warnings=[*warnings, *r.warnings],
        track=token,
        timing_ms=TimingOut(**{k: round(v, 3) for k, v in r.timings.as_dict().items()}),
        model=model,
    )


# --- app factory -------------------------------------------------------------------------


def _load_predictor(settings: Settings) -> Any:
    from model import EgoLanePredictor

    return EgoLanePredictor.from_pretrained(
        settings.weights_path, backend=settings.backend, threshold=settings.threshold
    )


def _load_map(settings: Settings) -> Any:
    from mapmatch import HDMap

    return HDMap.load(settings.map_path)


def create_app(
    settings: Settings | None = None, predictor: Any = None, hdmap: Any = None
) -> FastAPI:
    """Build the app. ``predictor``/``hdmap`` left None are loaded in the lifespan from
    ``settings.weights_path`` / ``settings.map_path``."""
    settings = settings or Settings()
    metrics = Metrics()

    @asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        p = predictor if predictor is not None else _load_predictor(settings)
        m = hdmap if hdmap is not None else _load_map(settings)
        state = ServiceState(settings, p, m, metrics)
        app.state.service = state
        log.info(
            "ready: model %s %s, map %s, %d workers",
            state.model_info.name,
            state.model_info.version,
            m.name,
            settings.workers,
        )
        try:
            yield
        finally:
            app.state.service = None
            state.pool.shutdown()

    app = FastAPI(
        title="lanenav",
        version="0.1.0",
        summary="Lane-level localisation from one camera frame and a coarse GNSS fix.",
        lifespan=lifespan,
    )
    app.state.metrics = metrics
    app.state.service = None
    errors.install_error_handlers(app)
    app.include_router(health)
    app.include_router(api)
    # Last added is outermost: request context wraps the body limit.
    app.add_middleware(BodyLimitMiddleware, max_bytes=settings.max_body_bytes)
    app.add_middleware(RequestContextMiddleware, metrics=metrics)
    return app
