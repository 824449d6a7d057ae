"""Service errors and the one place where exceptions become HTTP statuses.

Every answer that is not a 2xx carries the envelope ``{"error": {"code", "message"}}``.
:func:`classify` maps an exception to ``(status, code, message)``; the exception
handlers installed by :func:`install_error_handlers` and the request middleware (for
anything unexpected) both go through it, so no router picks a status code itself.
"""

from __future__ import annotations

import logging
from collections.abc import Mapping
from typing import Any

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from starlette.exceptions import HTTPException as StarletteHTTPException

from model.errors import (
    CheckpointError,
    ImageDecodeError,
    ImageTooLargeError,
    ModelError,
    UnsupportedImageError,
)

log = logging.getLogger(__name__)


class ServiceError(Exception):
    """Base of the errors the service raises itself; ``code`` is the envelope's code."""

    code = "service_error"

    def __init__(self, message: str, *, headers: Mapping[str, str] | None = None) -> None:
        super().__init__(message)
        self.message = message
        self.headers = dict(headers or {})


class InvalidInput(ServiceError):
    """A field is missing, malformed, out of range or contradicts another field."""

    code = "invalid_input"


class Unauthorized(ServiceError):
    """Missing or unknown API key."""

    code = "unauthorized"


class UnsupportedMediaType(ServiceError):
    """The uploaded file is neither JPEG nor PNG (by its magic bytes)."""

    code = "unsupported_media_type"


class PayloadTooLarge(StarletteHTTPException):
    """Request body over the configured limit.

    A Starlette ``HTTPException`` on purpose: it is raised from inside the ASGI
    ``receive`` while FastAPI parses the form, and FastAPI re-raises HTTP exceptions
    from there unchanged (anything else it turns into a 400).
    """

    code = "payload_too_large"

    def __init__(self, limit_bytes: int) -> None:
        super().__init__(413, f"request body exceeds the limit of {limit_bytes} bytes")
        self.message = str(self.detail)


class Overloaded(ServiceError):
    """All inference workers busy and the wait queue full."""

    code = "overloaded"


class DeadlineExceeded(ServiceError):
    """The request did not finish within the per-request deadline."""

    code = "deadline_exceeded"


class NotReady(ServiceError):
    """Model or map not loaded (start-up not finished or failed)."""

    code = "not_ready"


# (exception type, HTTP status); the first matching row wins, so subclasses come first.
_STATUS: tuple[tuple[type[BaseException], int], ...] = (
    (Unauthorized, 401),
    (PayloadTooLarge, 413),
    (ImageTooLargeError, 413),
    (UnsupportedMediaType, 415),
    (InvalidInput, 422),
    # A JPEG/PNG the model cannot use (e.g. 1x1 px): the media type was fine, the content not.
    (UnsupportedImageError, 422),
    (RequestValidationError, 422),
    (ImageDecodeError, 422),
    (Overloaded, 503),
    # 503 rather than 504: the service is not a gateway, and the client's remedy is the
    # same as for overload (retry later), which Retry-After tells it.
    (DeadlineExceeded, 503),
    (NotReady, 503),
)

_MODEL_CODES: tuple[tuple[type[ModelError], str], ...] = (
    (ImageTooLargeError, "image_too_large"),
    (UnsupportedImageError, "unusable_image"),
    (ImageDecodeError, "undecodable_image"),
)

_HTTP_CODES = {
    400: "bad_request",
    401: "unauthorized",
    403: "forbidden",
    404: "not_found",
    405: "method_not_allowed",
    406: "not_acceptable",
    408: "request_timeout",
    413: "payload_too_large",
    415: "unsupported_media_type",
}


def status_of(exc: BaseException) -> int:
    """HTTP status of an exception; 500 for anything not a client mistake."""
    for cls, status in _STATUS:
        if isinstance(exc, cls):
            return status
    if isinstance(exc, StarletteHTTPException):
        return exc.status_code
    return 500


def classify(exc: BaseException) -> tuple[int, str, str]:
    """``(status, code, message)`` for the envelope; internals never leak into a 5xx."""
    status = status_of(exc)
    if isinstance(exc, ServiceError | PayloadTooLarge):
        return status, exc.code, exc.message
    if isinstance(exc, RequestValidationError):
        return status, "invalid_input", validation_message(exc.errors())
    if isinstance(exc, ModelError) and status < 500:
        code = next(c for cls, c in _MODEL_CODES if isinstance(exc, cls))
        return status, code, str(exc) or code.replace("_", " ")
    if isinstance(exc, StarletteHTTPException) and status < 500:
        return status, _HTTP_CODES.get(status, "http_error"), str(exc.detail)
    if isinstance(exc, CheckpointError):
        return 500, "internal_error", "model unavailable"
    return 500, "internal_error", "internal error"


def validation_message(errors: Any) -> str:
    """One line from pydantic/FastAPI validation errors: ``field: reason; field: reason``."""
    parts: list[str] = []
    for err in list(errors)[:5]:
        loc = [str(p) for p in err.get("loc", ()) if p not in ("body", "query", "form")]
        field = ".".join(loc) or "request"
        msg = str(err.get("msg", "invalid value"))
        if err.get("type") == "missing":
            msg = "field required"
        parts.append(f"{field}: {msg}")
    return "; ".join(parts) or "invalid request"


def error_response(
    status: int, code: str, message: str, headers: Mapping[str, str] | None = None
) -> JSONResponse:
    return JSONResponse(
        {"error": {"code": code, "message": message}}, status_code=status, headers=headers
    )


def response_for(exc: BaseException, request_id: str | None = None) -> JSONResponse:
    """The envelope answer for ``exc``; 5xx are logged with the request id."""
    status, code, message = classify(exc)
    headers: dict[str, str] = dict(getattr(exc, "headers", None) or {})
    if status >= 500 and status != 503:
        log.error("request %s failed", request_id or "-", exc_info=exc)
        if request_id:
            message = f"{message} (request id {request_id})"
    return error_response(status, code, message, headers)


async def _handle(request: Request, exc: Exception) -> JSONResponse:
    return response_for(exc, getattr(request.state, "request_id", None))


def install_error_handlers(app: FastAPI) -> None:
    """Route FastAPI's own errors (validation, 404, 405) and ours through :func:`classify`.

    Unexpected exceptions are caught by :class:`service.http.middleware.RequestContextMiddleware`,
    which also knows the request id, and answered through :func:`response_for`.
    """
    for exc_type in (
        ServiceError,
        ModelError,
        RequestValidationError,
        StarletteHTTPException,
    ):
        app.add_exception_handler(exc_type, _handle)
