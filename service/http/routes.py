"""The routers: each route reads the request, calls one function and maps the result.

Parsing and fix building are in :mod:`service.http.form`, the model runs through
:class:`service.inference.InferencePool`, the answer is built by
:mod:`service.http.responses`; HTTP statuses are decided in :mod:`service.errors` only.
"""

from __future__ import annotations

from typing import Annotated, Any, Literal

from fastapi import APIRouter, Depends, File, Form, Request, UploadFile
from fastapi.responses import JSONResponse, Response

from service.errors import Overloaded
from service.http.auth import AuthDep
from service.http.form import build_call, reject_repeated_fields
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


def _finite(**kw: Any) -> Any:
    return Form(allow_inf_nan=False, **kw)


@api.post(
    "/localize",
    response_model=LocalizeResponse,
    tags=["localize"],
    dependencies=[Depends(reject_repeated_fields)],
    responses={s: _ERRORS[s] for s in (400, 408, 413, 415, 422)},
)
async def localize(
    state: StateDep,
    lat: Annotated[float, _finite(ge=-90.0, le=90.0, description="latitude, degrees WGS84")],
    lon: Annotated[float, _finite(ge=-180.0, le=180.0, description="longitude, degrees WGS84")],
    image: Annotated[
        UploadFile | None,
        File(
            description="camera frame, JPEG or PNG; leave it out when there is none (a "
            "covered camera): the answer is then that of a rejected frame, from the fix, "
            "the map and the track"
        ),
    ] = None,
    heading: Annotated[
        float | None, _finite(ge=0.0, le=360.0, description="degrees clockwise from north")
    ] = None,
    accuracy: Annotated[
        float | None,
        _finite(gt=0.0, le=10_000.0, description="fix accuracy (68 % horizontal radius), m"),
    ] = None,
    timestamp: Annotated[
        float | None, _finite(ge=0.0, le=1e11, description="time of the frame, Unix seconds")
    ] = None,
    speed: Annotated[
        float | None,
        _finite(
            ge=0.0,
            le=150.0,
            description="speed over ground, m/s (default: derived from the previous fix of "
            "the track)",
        ),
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
    state.metrics.observe_stages(result.timings.as_dict())
    state.metrics.observe_decision(result.lane.accepted)
    token = state.codec.encode(result.track) if result.track is not None else None
    return localize_response(result, call.warnings, token, state.model_info)
