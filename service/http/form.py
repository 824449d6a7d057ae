"""The fields of ``POST /localize`` below the router: repeated fields, the image's media
type, the track token and the GNSS fix, turned into one :class:`LocalizeCall`.

The fields come either as a multipart form (the image as its ``image`` part) or, in the
multipart-free request, as query parameters beside a raw ``image/jpeg`` / ``image/png``
body. FastAPI validates each field's type and range (the routes declare them, which also
makes the OpenAPI contract); :data:`FIELD_LIMITS` is the one source of those limits for
both kinds, so that both give the same answer and the same errors. What needs the whole
request lives here.
"""

from __future__ import annotations

import logging
import time
from collections import Counter
from dataclasses import dataclass
from typing import Any

from fastapi import Request

from service.errors import InvalidInput, UnsupportedMediaType
from service.http.state import ServiceState
from service.track_token import MAX_TOKEN_CHARS

log = logging.getLogger(__name__)

_JPEG_MAGIC = b"\xff\xd8\xff"
_PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
#: Fix accuracy (68 % radius, m) assumed when the client sends none.
DEFAULT_ACCURACY_M = 5.0

#: Range and description of each field: the keywords of its ``Form(...)`` (multipart) and
#: of its ``Query(...)`` (multipart-free request). Floats refuse inf and nan.
FIELD_LIMITS: dict[str, dict[str, Any]] = {
    "lat": {"ge": -90.0, "le": 90.0, "allow_inf_nan": False,
            "description": "latitude, degrees WGS84"},
    "lon": {"ge": -180.0, "le": 180.0, "allow_inf_nan": False,
            "description": "longitude, degrees WGS84"},
    "heading": {"ge": 0.0, "le": 360.0, "allow_inf_nan": False,
                "description": "degrees clockwise from north"},
    "accuracy": {"gt": 0.0, "le": 10_000.0, "allow_inf_nan": False,
                 "description": "fix accuracy (68 % horizontal radius), m"},
    "timestamp": {"ge": 0.0, "le": 1e11, "allow_inf_nan": False,
                  "description": "time of the frame, Unix seconds"},
    "speed": {"ge": 0.0, "le": 150.0, "allow_inf_nan": False,
              "description": "speed over ground, m/s (default: derived from the previous "
              "fix of the track)"},
    "target_lane": {"ge": 0, "le": 31, "description": "wanted lane counted from the left"},
    "maneuver": {"description": "next manoeuvre (exclusive with target_lane)"},
    "track": {"description": "the `track` token of the previous answer"},
}  # fmt: skip


@dataclass(frozen=True, slots=True)
class LocalizeCall:
    """Arguments of ``Localizer.localize_encoded`` for one request, plus the warnings the
    form itself produced (an unusable track token). ``t_s``: the frame's time, Unix s."""

    data: bytes | None  # None: no image sent
    fix: Any  # mapmatch.GnssFix
    target_lane: int | None
    maneuver: str | None
    prior: Any
    t_s: float
    warnings: tuple[str, ...]


def _reject_repeated(items: list[tuple[str, Any]]) -> None:
    repeated = sorted(k for k, n in Counter(k for k, _ in items).items() if n > 1)
    if repeated:
        names = ", ".join(f"'{k}'" for k in repeated)
        raise InvalidInput(f"field {names} given more than once; send each field once")


async def reject_repeated_fields(request: Request) -> None:
    """422 naming the field when a form field is sent more than once.

    Starlette keeps every value and FastAPI binds the last one, so ``lat=1&lat=2`` would
    silently be ``lat=2``: a client bug that must not pass as a valid fix. The form is
    already parsed (and cached on the request) when dependencies run.
    """
    _reject_repeated((await request.form()).multi_items())


async def reject_repeated_query(request: Request) -> None:
    """The same for the query parameters of the multipart-free request."""
    _reject_repeated(request.query_params.multi_items())


def read_track_token(state: ServiceState, track: str | None, now_s: float) -> tuple[Any, list[str]]:
    """The prior lane state of a track token, or None with a warning when it is unusable
    (malformed, forged, expired, another map): a bad token restarts smoothing, it never
    fails the request."""
    if not track:
        return None, []
    if len(track) > MAX_TOKEN_CHARS:
        return None, ["track token ignored: malformed"]
    prior, warning = state.codec.decode(track, now_s)
    if warning:
        log.warning("%s", warning)
        return prior, [warning]
    return prior, []


def build_call(
    state: ServiceState,
    data: bytes | None,
    *,
    lat: float,
    lon: float,
    heading: float | None,
    accuracy: float | None,
    timestamp: float | None,
    speed: float | None,
    target_lane: int | None,
    maneuver: str | None,
    track: str | None,
) -> LocalizeCall:
    """Check what the field types cannot, then build the fix and read the track token."""
    from mapmatch import GnssFix

    if target_lane is not None and maneuver is not None:
        raise InvalidInput("give target_lane or maneuver, not both")
    if data is not None and not (data.startswith(_JPEG_MAGIC) or data.startswith(_PNG_MAGIC)):
        raise UnsupportedMediaType("image must be a JPEG or PNG file")
    now_s = timestamp if timestamp is not None else time.time()
    prior, warnings = read_track_token(state, track, now_s)
    fix = GnssFix(
        lat_deg=lat,
        lon_deg=lon,
        heading_deg=heading,
        accuracy_m=accuracy if accuracy is not None else DEFAULT_ACCURACY_M,
        speed_mps=speed,
        t_s=timestamp,
    )
    return LocalizeCall(data, fix, target_lane, maneuver, prior, now_s, tuple(warnings))
