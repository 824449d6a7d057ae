"""Stateless temporal smoothing: a signed track token and one step of a lane HMM.

The service keeps no per-client state. Each answer carries a *track token*: the lane
posterior over the matched carriageway's lanes (counted from the left), the road id,
the lane count, the time and the map it belongs to, signed with HMAC-SHA256 under a
server secret. The next request sends it back; :func:`hmm_step` then runs one
predict/update step so that a single bad frame does not flip the lane.

Transition model (per step of ``dt_s`` seconds, lane-change time constant ``tau_s``):
``p_change = 1 - exp(-dt_s / tau_s)`` is the probability of leaving the current lane; it
is split evenly between the left and the right neighbour (``p_change / 2`` each), and the
share of a neighbour that does not exist (edge lanes) stays in the lane. So a lane can
move by at most one per step, and a long gap (large ``dt_s``) lets the frame decide.
"""

from __future__ import annotations

import base64
import binascii
import hashlib
import hmac
import json
import math
from dataclasses import dataclass

import numpy as np

TOKEN_VERSION = "t1"
#: Probabilities travel as integers in units of 1e-4 (keeps the token short).
_PROB_SCALE = 10_000
#: Likelihood floor: no frame can make a lane impossible, so one bad frame is recoverable.
LIKELIHOOD_FLOOR = 1e-3
#: Clock disagreement tolerated between the token's time and the request's, seconds.
CLOCK_SLACK_S = 2.0
_SIG_BYTES = 16  # truncated HMAC-SHA256: 128 bits is plenty against forgery


@dataclass(frozen=True, slots=True)
class LaneTrack:
    """Lane posterior on one carriageway at one time.

    ``probs_from_left[i]`` is the probability of being in lane ``i`` counted from the
    left in the direction of travel; it has ``lane_count`` entries summing to 1.
    ``t_s`` is seconds on the client's clock (its ``timestamp``) or, when the client sends
    none, the server's Unix time. ``map_id`` identifies the map the road id belongs to.
    """

    road_id: str
    lane_count: int
    probs_from_left: tuple[float, ...]
    t_s: float
    map_id: str


def transition_matrix(lane_count: int, dt_s: float, tau_s: float) -> np.ndarray:
    """``T[i, j] = P(lane j at t + dt | lane i at t)``, shape ``(lane_count, lane_count)``.

    Rows sum to 1. ``dt_s <= 0`` gives the identity.
    """
    if lane_count < 1:
        raise ValueError(f"lane_count must be >= 1, got {lane_count}")
    if tau_s <= 0:
        raise ValueError(f"tau_s must be > 0, got {tau_s}")
    p_change = 1.0 - math.exp(-max(dt_s, 0.0) / tau_s)
    half = 0.5 * p_change
    t = np.zeros((lane_count, lane_count))
    for i in range(lane_count):
        stay = 1.0
        if i > 0:
            t[i, i - 1] = half
            stay -= half
        if i < lane_count - 1:
            t[i, i + 1] = half
            stay -= half
        t[i, i] = stay
    return t


def hmm_step(
    prior: np.ndarray | None,
    likelihood: np.ndarray,
    dt_s: float,
    tau_s: float,
    floor: float = LIKELIHOOD_FLOOR,
) -> np.ndarray:
    """One forward step: ``posterior ∝ (prior @ T(dt)) * (floor + (1 - floor) * likelihood)``.

    ``likelihood`` is the frame's distribution over lanes from the left (e.g. the fused
    two-head output); without a prior the posterior is the floored likelihood,
    renormalised. Returns a float64 array summing to 1.
    """
    lik = np.asarray(likelihood, dtype=np.float64)
    if lik.ndim != 1 or lik.size < 1 or not np.all(np.isfinite(lik)) or np.any(lik < 0):
        raise ValueError("likelihood must be a finite non-negative 1-D array")
    lik = floor + (1.0 - floor) * lik / max(lik.sum(), 1e-12)
    if prior is None:
        post = lik
    else:
        p = np.asarray(prior, dtype=np.float64)
        if p.shape != lik.shape:
            raise ValueError(f"prior has {p.shape} lanes, likelihood {lik.shape}")
        post = (p @ transition_matrix(lik.size, dt_s, tau_s)) * lik
    return post / post.sum()


def map_fingerprint(name: str, bounds_deg: tuple[float, float, float, float]) -> str:
    """Short id of a map, so that a token minted against another map is recognised."""
    text = f"{name}|" + ",".join(f"{b:.7f}" for b in bounds_deg)
    return hashlib.sha256(text.encode()).hexdigest()[:10]


def _b64(data: bytes) -> str:
    return base64.urlsafe_b64encode(data).rstrip(b"=").decode("ascii")


def _unb64(text: str) -> bytes:
    return base64.urlsafe_b64decode(text + "=" * (-len(text) % 4))


class TrackCodec:
    """Signs and verifies track tokens: ``t1.<payload b64url>.<hmac b64url>``.

    The payload is compact JSON; the signature covers the version and the payload.
    :meth:`decode` never raises on a bad token: it answers ``(None, warning)``.
    """

    def __init__(self, secret: bytes, map_id: str, ttl_s: float) -> None:
        if len(secret) < 16:
            raise ValueError("track secret must be at least 16 bytes")
        self._key = secret
        self.map_id = map_id
        self.ttl_s = ttl_s

    def _sign(self, payload_b64: str) -> str:
        mac = hmac.new(self._key, f"{TOKEN_VERSION}.{payload_b64}".encode(), hashlib.sha256)
        return _b64(mac.digest()[:_SIG_BYTES])

    def encode(self, track: LaneTrack) -> str:
        q = [int(round(p * _PROB_SCALE)) for p in track.probs_from_left]
        payload = {
            "m": track.map_id,
            "r": track.road_id,
            "n": track.lane_count,
            "p": q,
            "t": round(track.t_s, 3),
        }
        body = _b64(json.dumps(payload, separators=(",", ":")).encode())
        return f"{TOKEN_VERSION}.{body}.{self._sign(body)}"

    def decode(self, token: str, now_s: float) -> tuple[LaneTrack | None, str | None]:
        """The track in ``token`` at time ``now_s``, or ``(None, reason)`` to start afresh."""
        parts = token.strip().split(".")
        # compare_digest raises TypeError on non-ASCII str; such a token is malformed anyway
        if not token.isascii() or len(parts) != 3 or parts[0] != TOKEN_VERSION:
            return None, "track token ignored: malformed"
        _, body, sig = parts
        if not hmac.compare_digest(sig, self._sign(body)):
            return None, "track token ignored: bad signature"
        try:
            payload = json.loads(_unb64(body))
            map_id = str(payload["m"])
            road_id = str(payload["r"])
            n = int(payload["n"])
            q = [float(x) for x in payload["p"]]
            t_s = float(payload["t"])
        except (ValueError, KeyError, TypeError, binascii.Error):
            # Only reachable with the server's key (a signed but odd payload): still no error.
            return None, "track token ignored: malformed"
        if map_id != self.map_id:
            return None, "track token ignored: minted for another map"
        if n < 1 or len(q) != n or not all(math.isfinite(x) and x >= 0 for x in q) or sum(q) <= 0:
            return None, "track token ignored: malformed"
        if not math.isfinite(t_s):
            return None, "track token ignored: malformed"
        age = now_s - t_s
        if age > self.ttl_s:
            return None, f"track token ignored: expired ({age:.1f} s old)"
        if age < -CLOCK_SLACK_S:
            return None, "track token ignored: its time is after the request's"
        total = sum(q)
        probs = tuple(x / total for x in q)
        return LaneTrack(road_id, n, probs, t_s, map_id), None
