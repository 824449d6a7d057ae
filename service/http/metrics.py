"""Prometheus text exposition (format 0.0.4), written by hand.

``prometheus_client`` is not a dependency of the project and three metric families do
not justify one. Thread-safe: requests finish on the event loop, stage timings are
recorded from inference threads.
"""

from __future__ import annotations

import threading
from collections import defaultdict

CONTENT_TYPE = "text/plain; version=0.0.4; charset=utf-8"

#: Latency buckets, seconds (upper bounds; +Inf is implicit).
BUCKETS_S: tuple[float, ...] = (
    0.001,
    0.0025,
    0.005,
    0.01,
    0.025,
    0.05,
    0.1,
    0.25,
    0.5,
    1.0,
    2.5,
    5.0,
    10.0,
)
STAGES = ("decode", "model", "map", "total")
#: HTTP methods that get their own label value; any other is counted as ``OTHER``.
METHODS = frozenset({"GET", "HEAD", "POST", "PUT", "DELETE", "PATCH", "OPTIONS"})


def _fmt(value: float) -> str:
    if value == float("inf"):
        return "+Inf"
    return repr(float(value)) if not float(value).is_integer() else str(int(value))


def _escape(value: str) -> str:
    return value.replace("\\", "\\\\").replace("\n", "\\n").replace('"', '\\"')


class _Histogram:
    __slots__ = ("counts", "sum", "count")

    def __init__(self) -> None:
        self.counts = [0] * len(BUCKETS_S)
        self.sum = 0.0
        self.count = 0

    def observe(self, value: float) -> None:
        for i, bound in enumerate(BUCKETS_S):
            if value <= bound:
                self.counts[i] += 1
        self.sum += value
        self.count += 1


class Metrics:
    """Counters and histograms of one app instance."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._requests: dict[tuple[str, str, int], int] = defaultdict(int)
        self._stages = {s: _Histogram() for s in STAGES}
        self._decisions = {"accepted": 0, "rejected": 0}
        self._overloaded = 0
        self._protocol_errors: dict[int, int] = {400: 0, 408: 0}

    def observe_request(self, method: str, route: str | None, status: int) -> None:
        """Count one answered request. ``route``: the matched route's path template, None
        when no route matched. Label values come from a fixed set only (:data:`METHODS`
        or ``OTHER``; a route template or ``unmatched``; a status code), so that clients
        cannot grow the exposition: every made-up method and path shares one series.
        """
        method = method if method in METHODS else "OTHER"
        route = route if route else "unmatched"
        with self._lock:
            self._requests[(method, route, int(status))] += 1

    def observe_stages(self, timings_ms: dict[str, float]) -> None:
        """``timings_ms``: stage name -> milliseconds, for the stages in :data:`STAGES`."""
        with self._lock:
            for stage, ms in timings_ms.items():
                if stage in self._stages:
                    self._stages[stage].observe(ms / 1000.0)

    def observe_decision(self, accepted: bool) -> None:
        with self._lock:
            self._decisions["accepted" if accepted else "rejected"] += 1

    def observe_overload(self) -> None:
        with self._lock:
            self._overloaded += 1

    def observe_protocol_error(self, status: int) -> None:
        """A request refused before it reached the app: 400 HTTP that does not parse,
        408 headers not received within the read deadline."""
        with self._lock:
            if status in self._protocol_errors:
                self._protocol_errors[status] += 1

    def render(self, in_flight: int = 0) -> str:
        """The exposition text; ``in_flight`` is the pool's current occupancy."""
        with self._lock:
            lines = [
                "# HELP lanenav_http_requests_total HTTP requests by method, route and status.",
                "# TYPE lanenav_http_requests_total counter",
            ]
            for (method, route, status), n in sorted(self._requests.items()):
                lines.append(
                    f'lanenav_http_requests_total{{method="{_escape(method)}",'
                    f'route="{_escape(route)}",status="{status}"}} {n}'
                )
            lines += [
                "# HELP lanenav_stage_seconds Latency of /localize stages (decode, model, map, total).",
                "# TYPE lanenav_stage_seconds histogram",
            ]
            for stage in STAGES:
                h = self._stages[stage]
                for bound, c in zip(BUCKETS_S, h.counts, strict=True):
                    lines.append(
                        f'lanenav_stage_seconds_bucket{{stage="{stage}",le="{_fmt(bound)}"}} {c}'
                    )
                lines.append(f'lanenav_stage_seconds_bucket{{stage="{stage}",le="+Inf"}} {h.count}')
                lines.append(f'lanenav_stage_seconds_sum{{stage="{stage}"}} {_fmt(h.sum)}')
                lines.append(f'lanenav_stage_seconds_count{{stage="{stage}"}} {h.count}')
            acc, rej = self._decisions["accepted"], self._decisions["rejected"]
            share = rej / (acc + rej) if acc + rej else 0.0
            lines += [
                "# HELP lanenav_decisions_total Lane decisions by outcome (rejected: uncertainty over threshold).",
                "# TYPE lanenav_decisions_total counter",
                f'lanenav_decisions_total{{outcome="accepted"}} {acc}',
                f'lanenav_decisions_total{{outcome="rejected"}} {rej}',
                "# HELP lanenav_rejected_share Share of lane decisions rejected since start.",
                "# TYPE lanenav_rejected_share gauge",
                f"lanenav_rejected_share {_fmt(share)}",
                "# HELP lanenav_overloaded_total Requests refused with 503 because the queue was full.",
                "# TYPE lanenav_overloaded_total counter",
                f"lanenav_overloaded_total {self._overloaded}",
                "# HELP lanenav_http_protocol_errors_total Requests refused before the app: "
                "400 malformed HTTP, 408 headers not received within the read timeout.",
                "# TYPE lanenav_http_protocol_errors_total counter",
                *(
                    f'lanenav_http_protocol_errors_total{{status="{st}"}} {n}'
                    for st, n in sorted(self._protocol_errors.items())
                ),
                "# HELP lanenav_inference_in_flight Requests running or waiting in the inference pool.",
                "# TYPE lanenav_inference_in_flight gauge",
                f"lanenav_inference_in_flight {in_flight}",
            ]
        return "\n".join(lines) + "\n"
