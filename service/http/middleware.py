"""ASGI middleware of the app: request context (id, metrics, access log, ``Server-Timing``,
the 500 answer) and the body size limit.

The access log is written here, not by uvicorn (whose access log is switched off by
``lanenav serve``): uvicorn logs the raw query string, and a client that puts its API key
there (``?api_key=...``) must not find it in the log. Query parameters named like a
credential are redacted (:func:`redact_query`), and every client-supplied string is
logged through :func:`printable`: a ``%0a`` in a path must not forge a log line, nor an
escape sequence repaint a terminal. The position and track token of the multipart-free
``POST /localize`` are redacted too (the multipart request logs no fix either).
"""

from __future__ import annotations

import logging
import re
import time
import uuid
from urllib.parse import parse_qsl, quote

from starlette.exceptions import HTTPException as StarletteHTTPException
from starlette.requests import ClientDisconnect
from starlette.types import ASGIApp, Message, Receive, Scope, Send

from service import errors
from service.errors import PayloadTooLarge
from service.http import timing
from service.http.metrics import Metrics

log = logging.getLogger(__name__)
access_log = logging.getLogger("lanenav.access")

#: Scope key the server's read deadline sets when it cut a request's body off (it answered
#: 408 itself; the app only saw a disconnect): the access log and the metrics say 408.
READ_TIMEOUT_KEY = "lanenav.read_timed_out"
#: Key of the app's :class:`~service.http.metrics.Metrics` in the lifespan state, where the
#: server's protocol finds it to count the requests that never reach the app.
METRICS_STATE_KEY = "lanenav_metrics"

_REQUEST_ID = re.compile(r"^[A-Za-z0-9._-]{1,64}$")
#: Query parameter names whose values never reach a log: keys, tokens, secrets, passwords,
#: signatures, credentials (any spelling: ``api_key``, ``apiKey``, ``X-API-Key``, ``token``).
_SECRET_NAME = re.compile(r"key|token|secret|passw|pwd|auth|sig|credential|session", re.I)
#: Query parameters of the multipart-free ``POST /localize`` that say where a vehicle is
#: (the position, the track token holding its lane state): a log keeps no more of a
#: client's whereabouts than the multipart request leaves there, which is nothing.
_WHEREABOUTS = frozenset({"lat", "lon", "track"})


# C0 and C1 controls, DEL, the Unicode line and paragraph separators, and the backslash
# (so that an escape in the log cannot be confused with a literal "\x0a" the client sent)
_UNPRINTABLE = re.compile(r"[\\\x00-\x1f\x7f-\x9f\u2028\u2029]")


def _escape(m: re.Match[str]) -> str:
    c = m.group()
    return "\\\\" if c == "\\" else c.encode("unicode_escape").decode("ascii")


def printable(text: str, limit: int = 2048) -> str:
    """``text`` for a log line: control characters as ``\\xNN`` / ``\\uNNNN``, the
    backslash doubled, cut at ``limit`` characters."""
    if len(text) > limit:
        text = text[:limit] + "..."
    return _UNPRINTABLE.sub(_escape, text)


def redact_query(query: str) -> str:
    """``query`` with the values of credential-like parameters and of the fix's position
    and track replaced by ``REDACTED``."""
    if not query:
        return ""
    parts = []
    for name, value in parse_qsl(query, keep_blank_values=True):
        hidden = _SECRET_NAME.search(name) or name.lower() in _WHEREABOUTS
        shown = "REDACTED" if hidden else value
        parts.append(f"{quote(name, safe='')}={quote(shown, safe='')}")
    return "&".join(parts)


def _too_large(limit_bytes: int) -> PayloadTooLarge:
    # The rest of the body is never read: the server closes the connection after the
    # answer instead of waiting for bytes it would only discard (until the read deadline).
    exc = PayloadTooLarge(limit_bytes)
    exc.headers = {"Connection": "close"}
    return exc


class BodyLimitMiddleware:
    """413 for bodies over ``max_bytes``, decided before the body is read in full.

    A declared ``Content-Length`` over the limit is refused before a byte is read; a
    chunked (or lying) body is counted as it streams and refused once past the limit. A
    request with both ``Content-Length`` and ``Transfer-Encoding`` is refused (400).
    """

    def __init__(self, app: ASGIApp, max_bytes: int) -> None:
        self.app = app
        self.max_bytes = max_bytes

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        names = {name for name, _ in scope.get("headers", ())}
        if b"content-length" in names and b"transfer-encoding" in names:
            # the framing of such a request is ambiguous (request smuggling): refuse it and
            # close the connection, whose remaining bytes cannot be trusted either
            exc = StarletteHTTPException(
                400,
                "both Content-Length and Transfer-Encoding given; send one",
                headers={"Connection": "close"},
            )
            await errors.response_for(exc)(scope, receive, send)
            return
        for name, value in scope.get("headers", ()):
            if name == b"content-length":
                try:
                    declared = int(value)
                except ValueError:
                    declared = -1
                if declared < 0 or declared > self.max_bytes:
                    exc = _too_large(self.max_bytes)
                    if declared < 0:
                        exc.message = "invalid Content-Length header"
                    await errors.response_for(exc)(scope, receive, send)
                    return
        received = 0
        max_bytes = self.max_bytes
        clock = timing.of(scope)

        async def counting_receive() -> Message:
            nonlocal received
            message = await receive()
            if message["type"] == "http.request":
                received += len(message.get("body", b""))
                if received > max_bytes:
                    raise _too_large(max_bytes)
                if clock is not None and not message.get("more_body", False):
                    clock.body_done()
            return message

        await self.app(scope, counting_receive, send)


class RequestContextMiddleware:
    """Request id, request metrics, the access log, ``Server-Timing``
    (:mod:`service.http.timing`), and the 500 answer for the unexpected.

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
        t0 = time.perf_counter()
        incoming = dict(scope.get("headers", ())).get(b"x-request-id", b"").decode("latin-1")
        request_id = incoming if _REQUEST_ID.match(incoming) else uuid.uuid4().hex[:16]
        clock = timing.ServerTiming(scope)
        state = scope.setdefault("state", {})
        state["request_id"] = request_id
        state[timing.STATE_KEY] = clock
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
                    (b"server-timing", clock.header(time.perf_counter())),
                ]
            await send(message)

        try:
            await self.app(scope, receive, send_with_id)
        except ClientDisconnect:
            # gone before its body was in (or cut off at the read deadline, which has
            # already answered 408: service/http/server.py); nothing to answer, nothing failed
            status = 499 if not started else status
        except Exception as exc:
            if started:
                log.error("request %s failed after the response started", request_id, exc_info=exc)
                raise
            status = 500
            await errors.response_for(exc, request_id)(scope, receive, send_with_id)
        finally:
            if scope.get(READ_TIMEOUT_KEY):
                status = 408
            route = scope.get("route")
            path = getattr(route, "path", None)
            method = scope.get("method", "?")
            self.metrics.observe_request(method, path, status)
            if access_log.isEnabledFor(logging.INFO):
                query = redact_query(scope.get("query_string", b"").decode("latin-1"))
                client = scope.get("client") or ("-", 0)
                access_log.info(
                    '%s "%s %s%s" %d %.1f ms id=%s',
                    printable(str(client[0]), 64),
                    printable(method, 16),
                    printable(scope.get("path", "")),
                    f"?{printable(query)}" if query else "",
                    status,
                    (time.perf_counter() - t0) * 1e3,
                    request_id,
                )
