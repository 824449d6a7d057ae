"""Running the app under uvicorn: the read deadline, the per-process set-up, process workers.

**Read deadline.** uvicorn bounds idle keep-alive connections but not a request being
received: a client that sends its headers or body one byte at a time holds a connection
(and, for the body, a request slot) as long as it likes. :class:`ReadDeadlineProtocol`
(uvicorn's h11 protocol plus a timer) gives each request ``read_timeout_s`` from its first
byte (for the first request of a connection, from the connection's opening) until its
last body byte has arrived; past it the client gets ``408`` with the error envelope and
the connection is closed. The time the app takes to answer does not count (that is the
request deadline, ``request_timeout_s``). The deadline is armed for every request of a
connection, pipelined ones included: a request that arrived behind another in the same
packet is parsed only once the one before it is answered (``start_next_cycle``), and its
clock starts then. A body cut off at the deadline is marked in the request's scope
(:data:`service.http.middleware.READ_TIMEOUT_KEY`) so that the access log and the metrics
record the 408 the client got; headers cut off, and HTTP that does not parse (answered
``400`` with the error envelope instead of uvicorn's plain text), never reach the app and
are counted here (``lanenav_http_protocol_errors_total``, through the app's lifespan state).

**Process workers.** ``lanenav serve --workers N`` runs N processes (uvicorn's
supervisor, one listening socket shared by all), each with its own model on its own
inference thread and ``cores / N`` model threads. The parent checks the map and the
weights first (a bad file stops start-up with one line), exports the network to ONNX once
for all children when the backend is ONNX Runtime, and draws one ``LANENAV_SECRET`` for
all of them when none is set, so that a track token signed by one process is accepted by
the others.
"""

from __future__ import annotations

import asyncio
import json
import logging
import os
import secrets
import time
from typing import Any

import h11
from uvicorn.protocols.http.h11_impl import H11Protocol

from service.http.metrics import Metrics
from service.http.middleware import METRICS_STATE_KEY, READ_TIMEOUT_KEY
from service.http.timing import FIRST_BYTE_KEY
from service.settings import Settings
from service.track_token import MAX_TOKEN_CHARS

log = logging.getLogger(__name__)

#: Seconds a ``--workers N`` process may take to answer its supervisor's health check,
#: while it starts (interpreter, imports, model) and afterwards. uvicorn's default, 5 s,
#: is less than a spawned interpreter takes merely to start on a busy shared machine:
#: the supervisor then kills each worker before it is up and starts another, for ever.
WORKER_HEALTHCHECK_S = 120

#: Longest request head (request line and headers) the HTTP parser takes, bytes: h11's
#: default (16 KiB) plus room for the longest track token the service accepts, so that the
#: multipart-free request can carry it in its query string, like the form in its body.
MAX_HEAD_BYTES = 16 * 1024 + MAX_TOKEN_CHARS


def _raw_error(status: int, reason: str, code: str, message: str) -> bytes:
    body = json.dumps({"error": {"code": code, "message": message}}).encode()
    head = (
        f"HTTP/1.1 {status} {reason}\r\ncontent-type: application/json\r\n"
        f"content-length: {len(body)}\r\nconnection: close\r\n\r\n"
    )
    return head.encode("latin-1") + body


class ReadDeadlineProtocol(H11Protocol):
    """uvicorn's h11 protocol with a deadline on receiving each request.

    ``read_timeout_s`` is a class attribute because uvicorn builds the protocol itself,
    one per connection; :func:`configure_process` sets it from the settings of the
    process before the server starts.
    """

    read_timeout_s: float = 10.0

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self._read_timer: asyncio.TimerHandle | None = None
        self._first_byte_s: float | None = None

    def connection_made(self, transport: asyncio.Transport) -> None:  # type: ignore[override]
        super().connection_made(transport)
        self._arm()

    def data_received(self, data: bytes) -> None:
        # the first bytes of a request, for its Server-Timing "head" stage
        # (service/http/timing.py); bytes that arrive while a request is in progress
        # belong to it (its body) or to a pipelined one, whose clock starts when parsed
        if self._first_byte_s is None and self.conn.their_state is h11.IDLE:
            self._first_byte_s = time.perf_counter()
        super().data_received(data)

    def handle_events(self) -> None:
        # Called on new bytes and, for a pipelined request, when the request before it is
        # answered: either way the request now being read gets its deadline.
        cycle = self.cycle
        super().handle_events()
        if self.cycle is not None and self.cycle is not cycle:  # a head parsed, its app task made
            first = self._first_byte_s
            self.cycle.scope[FIRST_BYTE_KEY] = first if first is not None else time.perf_counter()
            self._first_byte_s = None
        state = self.conn.their_state
        if state in (h11.DONE, h11.MUST_CLOSE, h11.CLOSED, h11.ERROR):
            self._disarm()  # the whole request is in (or the connection is over)
        elif self._read_timer is None and (
            state is h11.SEND_BODY or (state is h11.IDLE and self.conn.trailing_data[0])
        ):
            self._arm()  # the first bytes of a request (kept-alive or pipelined) are in

    def send_400_response(self, msg: str) -> None:
        # HTTP that h11 cannot parse (a negative Content-Length, a NUL in a header): the
        # envelope, not uvicorn's plain text (whose ``msg`` names no cause)
        self._disarm()
        self._count_protocol_error(400)
        message = "malformed HTTP request: its framing or headers do not parse"
        self.transport.write(_raw_error(400, "Bad Request", "bad_request", message))
        self.transport.close()

    def connection_lost(self, exc: Exception | None) -> None:
        self._disarm()
        super().connection_lost(exc)

    def _arm(self) -> None:
        self._disarm()
        self._read_timer = self.loop.call_later(self.read_timeout_s, self._read_timed_out)

    def _disarm(self) -> None:
        if self._read_timer is not None:
            self._read_timer.cancel()
            self._read_timer = None

    def _read_timed_out(self) -> None:
        self._read_timer = None
        if self.transport.is_closing():
            return
        cycle = self.cycle
        in_body = cycle is not None and not cycle.response_complete
        if in_body and cycle.response_started:
            self.transport.close()  # cannot answer any more; just end it
            return
        if in_body:
            # The app is waiting for body bytes: it gets a disconnect, and nothing it
            # sends afterwards reaches the wire.
            cycle.disconnected = True
            cycle.message_event.set()
        what = "body" if in_body else "headers"
        if in_body:
            cycle.scope[READ_TIMEOUT_KEY] = True
        else:
            self._count_protocol_error(408)
        log.warning(
            "closing a connection from %s: request %s not received within %g s",
            self.client[0] if self.client else "-",
            what,
            self.read_timeout_s,
        )
        self.transport.write(
            _raw_error(
                408,
                "Request Timeout",
                "request_timeout",
                f"request {what} not received within {self.read_timeout_s:g} s",
            )
        )
        self.transport.close()

    def _count_protocol_error(self, status: int) -> None:
        metrics = self.app_state.get(METRICS_STATE_KEY)
        if isinstance(metrics, Metrics):
            metrics.observe_protocol_error(status)


def configure_process(settings: Settings) -> None:
    """Per-process set-up: logging for our loggers (a spawned worker process has none),
    the read deadline of the connections this process will accept."""
    if not logging.getLogger().handlers:
        logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    ReadDeadlineProtocol.read_timeout_s = settings.read_timeout_s


def uvicorn_options(settings: Settings) -> dict[str, Any]:
    """What every uvicorn start of the service passes: our protocol, our access log."""
    return {
        "host": settings.host,
        "port": settings.port,
        "http": ReadDeadlineProtocol,
        "h11_max_incomplete_event_size": MAX_HEAD_BYTES,
        # service.http.middleware writes the access log (with credentials redacted)
        "access_log": False,
        "log_level": "info",
    }


def child_environment(settings: Settings, weights_path: str | None) -> dict[str, str]:
    """``LANENAV_*`` for the worker processes: the parent's settings as resolved, the
    weights they should load, and a shared secret (drawn here when none is set)."""
    env = {
        "LANENAV_WORKERS": str(settings.workers),
        "LANENAV_MODEL_THREADS": str(settings.threads_per_process()),
        "LANENAV_MODEL_SPINNING": "1" if settings.model_spinning else "0",
        "LANENAV_MAP_PATH": str(settings.map_path),
        "LANENAV_BACKEND": settings.backend,
        "LANENAV_HOST": settings.host,
        "LANENAV_PORT": str(settings.port),
    }
    if settings.map_origin is not None:
        env["LANENAV_MAP_ORIGIN"] = f"{settings.map_origin[0]!r},{settings.map_origin[1]!r}"
    if weights_path is not None:
        env["LANENAV_WEIGHTS_PATH"] = weights_path
    if not settings.secret:
        log.warning(
            "LANENAV_SECRET is not set: one random secret is shared by the %d processes; "
            "track tokens will not survive a restart",
            settings.workers,
        )
        env["LANENAV_SECRET"] = secrets.token_urlsafe(32)
    return env


def export_environment(env: dict[str, str]) -> None:
    """Put ``env`` into this process's environment, which spawned workers inherit."""
    os.environ.update(env)
