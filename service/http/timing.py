"""Where one request's time goes on the server's own clock: the ``Server-Timing`` header.

The answer's ``timing_ms`` covers the work on the inference thread (decode, model, map:
``total``). A client sees more: the HTTP head parsed, the body received and parsed, the
hand-off to the inference thread and back, the answer validated and encoded as JSON.
Every response therefore carries ``Server-Timing`` (W3C Server Timing) with those stages,
in milliseconds, so that a profile (``lanenav bench service --profile``) can tell them
apart from the network and the client; the figures cost a few ``perf_counter`` calls.

Stages, each from the previous mark (absent when the request never got that far):

* ``head``: the request's first byte read by the server until the app was called (the
  HTTP head parsed by the protocol, the app's task started); the server's protocol puts
  the first byte's time in the scope (:data:`FIRST_BYTE_KEY`);
* ``body``: until the last body byte reached the app (:meth:`ServerTiming.body_done`,
  from the body-limit layer that counts the bytes);
* ``parse``: until the route function started: the rest of the multipart parsing,
  field validation, dependencies (auth, state);
* ``handoff``: the wait for the inference thread, both ways, outside ``timing_ms.total``;
* ``infer``: ``timing_ms.total`` itself (decode, model, map);
* ``respond``: from the inference's end until the response started: the track token
  signed, the answer built, validated and encoded as JSON;
* ``app``: from the app's call to the response start, all of the above but ``head``.
"""

from __future__ import annotations

import time

from starlette.types import Scope

#: Scope key under which the server's protocol stores ``time.perf_counter()`` at the
#: request's first byte (``service/http/server.py``).
FIRST_BYTE_KEY = "lanenav.first_byte_s"
#: Key of the request's :class:`ServerTiming` in the scope's ``state``
#: (``request.state.server_timing``).
STATE_KEY = "server_timing"


class ServerTiming:
    """The marks of one request, set by the layers it passes (all ``perf_counter`` s)."""

    __slots__ = ("first_byte_s", "app_s", "body_s", "route_s", "infer_ms", "handoff_ms",
                 "inferred_s")  # fmt: skip

    def __init__(self, scope: Scope) -> None:
        self.app_s = time.perf_counter()
        self.first_byte_s: float | None = scope.get(FIRST_BYTE_KEY)
        self.body_s: float | None = None
        self.route_s: float | None = None
        self.infer_ms: float | None = None
        self.handoff_ms: float | None = None
        self.inferred_s: float | None = None

    def body_done(self) -> None:
        """The last body byte has reached the app."""
        if self.body_s is None:
            self.body_s = time.perf_counter()

    def route_started(self) -> None:
        self.route_s = time.perf_counter()

    def inferred(self, waited_s: float, total_ms: float) -> None:
        """The inference thread's work took ``total_ms`` of the ``waited_s`` the route
        waited for it; the rest is the hand-off."""
        self.inferred_s = time.perf_counter()
        self.infer_ms = total_ms
        self.handoff_ms = max(0.0, waited_s * 1e3 - total_ms)

    def header(self, now_s: float) -> bytes:
        """The ``Server-Timing`` value at the response start ``now_s``."""
        parts: list[tuple[str, float]] = []
        if self.first_byte_s is not None and self.first_byte_s <= self.app_s:
            parts.append(("head", (self.app_s - self.first_byte_s) * 1e3))
        last = self.app_s
        for name, mark in (("body", self.body_s), ("parse", self.route_s)):
            if mark is not None:
                parts.append((name, (mark - last) * 1e3))
                last = mark
        if self.handoff_ms is not None and self.infer_ms is not None:
            parts += [("handoff", self.handoff_ms), ("infer", self.infer_ms)]
        if self.inferred_s is not None:
            parts.append(("respond", (now_s - self.inferred_s) * 1e3))
        parts.append(("app", (now_s - self.app_s) * 1e3))
        return ", ".join(f"{name};dur={ms:.3f}" for name, ms in parts).encode("ascii")


def of(scope: Scope) -> ServerTiming | None:
    """The request's :class:`ServerTiming` (None outside the request middleware)."""
    return scope.get("state", {}).get(STATE_KEY)
