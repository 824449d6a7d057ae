"""The routers: each route reads the request, calls one function and maps the result.

``POST /localize`` comes in two kinds, a multipart form and the multipart-free request
(:mod:`service.http.image_body`); both build the same :class:`~service.http.form.
LocalizeCall` and share everything after it. Parsing and fix building are in
:mod:`service.http.form`, the model runs through
:class:`service.inference.InferencePool`, the answer is built by
:mod:`service.http.responses`; HTTP statuses are decided in :mod:`service.errors` only.
"""

from __future__ import annotations

import time
from typing import Annotated, Any, Literal

from fastapi import APIRouter, Depends, File, Form, Query, Request, UploadFile
from fastapi.responses import JSONResponse, Response

from service.errors import Overloaded
from service.http import timing
from service.http.auth import AuthDep
from service.http.form import (
    FIELD_LIMITS,
    LocalizeCall,
    build_call,
    reject_repeated_fields,
    reject_repeated_query,
)
from service.http.image_body import IMAGE_TYPES, ImageBodyRoute, read_image_body
from service.http.metrics import CONTENT_TYPE, Metrics
from service.http.responses import localize_response
from service.http.schemas import (
    ErrorResponse,
    HealthResponse,
    InfoResponse,
    LocalizeResponse,
    MapInfo,
    ReadyResponse,
)
from service.http.state import ServiceState, StateDep

_ERRORS = {
    status: {"model": ErrorResponse, "description": text}
    for status, text in (
        (
            400,
            "malformed HTTP request or multipart body, or over a multipart limit (a field "
            "over 1 MiB, more than 1000 fields or files)",
        ),
        (401, "missing or unknown API key (with a WWW-Authenticate challenge)"),
        (408, "request headers or body not received within the read timeout"),
        (413, "body over the size limit, or image over the pixel or decode-memory limit"),
        (415, "image is neither JPEG nor PNG"),
        (
            422,
            "missing, repeated or invalid field, or undecodable image (corrupt, truncated, "
            "over the JPEG marker limits)",
        ),
        (503, "overloaded or deadline exceeded (see Retry-After), or not ready"),
    )
}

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


def _form(name: str) -> Any:
    return Form(**FIELD_LIMITS[name])


def _query(name: str) -> Any:
    return Query(**FIELD_LIMITS[name])


_LOCALIZE_ERRORS = {s: _ERRORS[s] for s in (400, 408, 413, 415, 422)}
_IMAGE_DESCRIPTION = (
    "**Without multipart**: send the frame itself as the body, with `Content-Type: "
    "image/jpeg` or `image/png`, and the fields below as query parameters (`lat`, `lon`, "
    "`heading`, `accuracy`, `timestamp`, `speed`, `target_lane` or `maneuver`, `track`): "
    "the same answer, the same errors and limits as the form."
)


async def _answer(request: Request, state: ServiceState, call: LocalizeCall) -> LocalizeResponse:
    """Run one :class:`LocalizeCall` on the inference thread and map its result."""
    clock = timing.of(request.scope)
    t0 = time.perf_counter()
    try:
        result = await state.pool.run(
            state.localizer.localize_encoded,
            call.data,
            call.fix,
            timeout_s=state.settings.request_timeout_s,
            target_lane=call.target_lane,
            maneuver=call.maneuver,
            prior=call.prior,
            t_s=call.t_s,
        )
    except Overloaded:
        state.metrics.observe_overload()
        raise
    if clock is not None:
        clock.inferred(time.perf_counter() - t0, result.timings.total_ms)
    state.metrics.observe_stages(result.timings.as_dict())
    state.metrics.observe_decision(result.lane.accepted)
    token = state.codec.encode(result.track) if result.track is not None else None
    return localize_response(result, call.warnings, token, state.model_info)


def _route_started(request: Request) -> None:
    clock = timing.of(request.scope)
    if clock is not None:
        clock.route_started()


async def localize_image(
    request: Request,
    state: StateDep,
    data: Annotated[bytes, Depends(read_image_body)],
    lat: Annotated[float, _query("lat")],
    lon: Annotated[float, _query("lon")],
    heading: Annotated[float | None, _query("heading")] = None,
    accuracy: Annotated[float | None, _query("accuracy")] = None,
    timestamp: Annotated[float | None, _query("timestamp")] = None,
    speed: Annotated[float | None, _query("speed")] = None,
    target_lane: Annotated[int | None, _query("target_lane")] = None,
    maneuver: Annotated[Literal["straight", "left", "right"] | None, _query("maneuver")] = None,
    track: Annotated[str | None, _query("track")] = None,
) -> LocalizeResponse:
    """The multipart-free request: the frame as the body, the fields as query parameters."""
    _route_started(request)
    call = build_call(
        state,
        data,
        lat=lat,
        lon=lon,
        heading=heading,
        accuracy=accuracy,
        timestamp=timestamp,
        speed=speed,
        target_lane=target_lane,
        maneuver=maneuver,
        track=track,
    )
    return await _answer(request, state, call)


# Registered first: it takes the requests with an image body, the form route all others.
api.add_api_route(
    "/localize",
    localize_image,
    methods=["POST"],
    response_model=LocalizeResponse,
    tags=["localize"],
    dependencies=[Depends(reject_repeated_query)],
    responses=_LOCALIZE_ERRORS,
    description=_IMAGE_DESCRIPTION,
    openapi_extra={
        "requestBody": {
            "required": True,
            "content": {t: {"schema": {"type": "string", "format": "binary"}} for t in IMAGE_TYPES},
        }
    },
    route_class_override=ImageBodyRoute,
)


@api.post(
    "/localize",
    response_model=LocalizeResponse,
    tags=["localize"],
    dependencies=[Depends(reject_repeated_fields)],
    responses=_LOCALIZE_ERRORS,
)
async def localize(
    request: Request,
    state: StateDep,
    lat: Annotated[float, _form("lat")],
    lon: Annotated[float, _form("lon")],
    image: Annotated[
        UploadFile | None,
        File(
            description="camera frame, JPEG or PNG; leave it out when there is none (a "
            "covered camera): the answer is then that of a rejected frame, from the fix, "
            "the map and the track"
        ),
    ] = None,
    heading: Annotated[float | None, _form("heading")] = None,
    accuracy: Annotated[float | None, _form("accuracy")] = None,
    timestamp: Annotated[float | None, _form("timestamp")] = None,
    speed: Annotated[float | None, _form("speed")] = None,
    target_lane: Annotated[int | None, _form("target_lane")] = None,
    maneuver: Annotated[Literal["straight", "left", "right"] | None, _form("maneuver")] = None,
    track: Annotated[str | None, _form("track")] = None,
) -> LocalizeResponse:
    """Ego lane, lane-snapped position and guidance for one frame and its GNSS fix."""
    _route_started(request)
    call = build_call(
        state,
        None if image is None else await image.read(),
        lat=lat,
        lon=lon,
        heading=heading,
        accuracy=accuracy,
        timestamp=timestamp,
        speed=speed,
        target_lane=target_lane,
        maneuver=maneuver,
        track=track,
    )
    return await _answer(request, state, call)
