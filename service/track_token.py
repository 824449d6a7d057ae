"""Stateless temporal smoothing: the lane model's filter state in a signed track token.

The service keeps no per-client state. Each answer carries a *track token*: the lane
model's joint posterior over (camera mode x receiver hypothesis, GNSS offset cell, lane)
on the matched
carriageway, the lane posterior (counted from the left), the ids of those lanes, the road
id, the travel direction, the time and the map it belongs to, signed with HMAC-SHA256
under a server secret. The next request sends it back and the lane model
(:mod:`mapmatch.lanemodel`) runs one forward step from it, the very step the offline
filter runs, so the online answer equals the batch path's filtered posterior.

Size: the joint travels as little-endian float32 (4 bytes a cell, base64 inside the
base64 payload: about 7.1 bytes of token a cell), at most :data:`MAX_STATE_CELLS` cells
(a larger state, which no real carriageway needs, travels as the lane posterior alone and
the offset restarts from its prior). With the default settings (v1) the joint is one cell
a lane; with lane model v2 and the camera modes (3 camera modes x 5 receiver hypotheses x
15 offset cells: 225 cells a lane) a token is 3.4 KB for two lanes,
5.1 KB for three and 10 KB for six; up to 13 lanes carry their state, and no token is
more than about 23 KB (``tests/service/test_track_token.py`` measures them). float32 rounding is the only loss: the online posteriors agree with the
offline filter to within 1e-6 (``tests/service/batch/test_online_offline.py`` checks
it). The lane probabilities travel as JSON floats, which round-trip exactly (``repr``).

A token that does not verify, or whose payload is out of range in any field, is ignored
with a warning; :meth:`TrackCodec.decode` never raises.
"""

from __future__ import annotations

import base64
import binascii
import hashlib
import hmac
import json
import math
from dataclasses import dataclass
from typing import Any

import numpy as np

TOKEN_VERSION = "t3"
#: Clock disagreement tolerated between the token's time and the request's, seconds.
CLOCK_SLACK_S = 2.0
#: Limits of a decoded payload (a signed token still only carries what we minted).
MAX_LANES = 64
#: Most cells of a joint state (hypotheses x offset cells x lanes): 23 KB of token at most.
MAX_STATE_CELLS = 3072
#: Longest token accepted (the largest state and 64 long lane ids fit).
MAX_TOKEN_CHARS = 32_768
_STATE_SUM_TOLERANCE = 1e-4  # float32 cells
MAX_ID_CHARS = 128
MAX_TIME_S = 1e11
_SUM_TOLERANCE = 1e-6
_SIG_BYTES = 16  # truncated HMAC-SHA256: 128 bits is plenty against forgery
_MALFORMED = "track token ignored: malformed"


@dataclass(frozen=True, slots=True)
class LaneTrack:
    """Lane posterior on one carriageway at one time (the lane model's filter state).

    ``probs_from_left[i]`` is the probability of being in lane ``lane_ids[i]``, lane
    ``i`` counted from the left in the direction of travel; the entries sum to 1.
    ``t_s`` is seconds on the client's clock (its ``timestamp``) or, when the client sends
    none, the server's Unix time. ``map_id`` identifies the map the ids belong to.
    ``state``: the lane model's joint posterior ``(S, B, lane_count)`` (float64 in memory,
    float32 in the token), None when only the lane posterior is known; ``heading_deg``:
    the travel direction at ``t_s`` (clockwise from north), None when unknown;
    ``fix_xy_m``: the raw fix in the map's local frame (metres), for the speed of a
    client that sends none.
    """

    road_id: str
    lane_ids: tuple[str, ...]
    probs_from_left: tuple[float, ...]
    t_s: float
    map_id: str
    state: np.ndarray | None = None
    heading_deg: float | None = None
    fix_xy_m: tuple[float, float] | None = None

    @property
    def lane_count(self) -> int:
        return len(self.lane_ids)


def map_fingerprint(name: str, bounds_deg: tuple[float, float, float, float]) -> str:
    """Short id of a map, so that a token minted against another map is recognised."""
    text = f"{name}|" + ",".join(f"{b:.7f}" for b in bounds_deg)
    return hashlib.sha256(text.encode()).hexdigest()[:10]


def _b64(data: bytes) -> str:
    return base64.urlsafe_b64encode(data).rstrip(b"=").decode("ascii")


def _unb64(text: str) -> bytes:
    return base64.urlsafe_b64decode(text + "=" * (-len(text) % 4))


def _is_real(x: Any) -> bool:
    if isinstance(x, bool) or not isinstance(x, int | float):
        return False
    if isinstance(x, int):  # JSON ints are unbounded; float() of a huge one overflows
        return abs(x) <= MAX_TIME_S
    return math.isfinite(x)


def _short_str(x: Any) -> bool:
    return isinstance(x, str) and 0 < len(x) <= MAX_ID_CHARS


def _parse(payload: Any) -> LaneTrack | None:
    """The payload as a track when every field has its type and range, else None."""
    if not isinstance(payload, dict):
        return None
    m, r, ids, p, t = (payload.get(k) for k in ("m", "r", "l", "p", "t"))
    if not (_short_str(m) and _short_str(r) and _is_real(t) and abs(t) <= MAX_TIME_S):
        return None
    if not (isinstance(ids, list) and isinstance(p, list) and 1 <= len(ids) <= MAX_LANES):
        return None
    if len(p) != len(ids) or not all(_short_str(x) for x in ids):
        return None
    if not all(_is_real(x) and 0.0 <= x <= 1.0 for x in p):
        return None
    total = math.fsum(p)
    if abs(total - 1.0) > _SUM_TOLERANCE:
        return None
    h = payload.get("h")
    if h is not None and not (_is_real(h) and 0.0 <= h < 360.0):
        return None
    state = _parse_state(payload.get("c"), payload.get("s"), len(ids))
    if state is False:
        return None
    xy = payload.get("x")
    if xy is not None and not (
        isinstance(xy, list) and len(xy) == 2 and all(_is_real(v) and abs(v) <= 1e8 for v in xy)
    ):
        return None
    return LaneTrack(
        r,
        tuple(ids),
        tuple(float(x) / total for x in p),
        float(t),
        m,
        state=state,
        heading_deg=None if h is None else float(h),
        fix_xy_m=None if xy is None else (float(xy[0]), float(xy[1])),
    )


def _parse_state(cells: Any, data: Any, n_lanes: int) -> np.ndarray | None | bool:
    """The joint ``(S, B, n_lanes)``, None when the payload has none, False when it is
    malformed."""
    if cells is None and data is None:
        return None
    if not (isinstance(cells, list) and len(cells) == 2 and isinstance(data, str)):
        return False
    if not all(isinstance(c, int) and not isinstance(c, bool) and c >= 1 for c in cells):
        return False
    size = cells[0] * cells[1] * n_lanes
    if size > MAX_STATE_CELLS or len(data) != -(-16 * size // 3):  # unpadded base64 of 4 B a cell
        return False
    try:
        arr = np.frombuffer(_unb64(data), dtype="<f4")
    except (ValueError, binascii.Error):
        return False
    return _state_of_cells(arr, cells, n_lanes)


def _state_of_cells(arr_f4: np.ndarray, cells: list[int], n_lanes: int) -> np.ndarray | bool:
    """The joint ``(S, B, n_lanes)`` of the token's float32 cells, False when they are
    not a distribution of that size (what :meth:`TrackCodec.encode` checks before it
    mints a token, so that it never mints one that decode refuses)."""
    arr = arr_f4.astype(np.float64)
    if arr.size != cells[0] * cells[1] * n_lanes or arr.size > MAX_STATE_CELLS:
        return False
    if not np.all(np.isfinite(arr)) or np.any(arr < 0):
        return False
    total = float(arr.sum())
    if abs(total - 1.0) > _STATE_SUM_TOLERANCE:
        return False
    return (arr / total).reshape(cells[0], cells[1], n_lanes)


class TrackCodec:
    """Signs and verifies track tokens: ``t3.<payload b64url>.<hmac b64url>``.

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

    def _seal(self, payload: dict[str, Any]) -> str:
        body = _b64(json.dumps(payload, separators=(",", ":"), allow_nan=False).encode())
        return f"{TOKEN_VERSION}.{body}.{self._sign(body)}"

    def encode(self, track: LaneTrack) -> str:
        """The signed token of ``track``; raises ``ValueError`` for a track that
        :meth:`decode` would refuse (so the service can never mint a bad token)."""
        payload = {
            "m": track.map_id,
            "r": track.road_id,
            "l": list(track.lane_ids),
            "p": [float(x) for x in track.probs_from_left],
            "t": float(track.t_s),
        }
        if track.heading_deg is not None:
            payload["h"] = float(track.heading_deg) % 360.0
        if track.fix_xy_m is not None:
            payload["x"] = [float(track.fix_xy_m[0]), float(track.fix_xy_m[1])]
        # Every field is checked as decode checks it; the state on its float32 cells
        # rather than through a base64 round trip of them.
        if _parse(payload) is None:
            raise ValueError("track out of range: cannot encode it")
        if track.state is not None:
            st = np.asarray(track.state, dtype=np.float64)
            if st.ndim != 3 or st.shape[2] != len(track.lane_ids):
                raise ValueError("track state shape does not match its lanes")
            cells = [int(st.shape[0]), int(st.shape[1])]
            f4 = st.astype("<f4")
            if _state_of_cells(f4.ravel(), cells, len(track.lane_ids)) is False:
                raise ValueError("track out of range: cannot encode it")
            payload["c"] = cells
            payload["s"] = _b64(f4.tobytes())
        return self._seal(payload)

    def decode(self, token: str, now_s: float) -> tuple[LaneTrack | None, str | None]:
        """The track in ``token`` at time ``now_s``, or ``(None, reason)`` to start afresh."""
        if len(token) > MAX_TOKEN_CHARS:
            return None, _MALFORMED
        parts = token.strip().split(".")
        # compare_digest raises TypeError on non-ASCII str; such a token is malformed anyway
        if not token.isascii() or len(parts) != 3:
            return None, _MALFORMED
        if parts[0] != TOKEN_VERSION:
            return None, f"track token ignored: version {parts[0][:8]!r}, expected {TOKEN_VERSION}"
        _, body, sig = parts
        if not hmac.compare_digest(sig, self._sign(body)):
            return None, "track token ignored: bad signature"
        try:
            track = _parse(json.loads(_unb64(body)))
        except (ValueError, TypeError, binascii.Error, RecursionError):
            # Only reachable with the server's key (a signed but odd payload): still no error.
            track = None
        if track is None:
            return None, _MALFORMED
        if track.map_id != self.map_id:
            return None, "track token ignored: minted for another map"
        age = now_s - track.t_s
        if age > self.ttl_s:
            return None, f"track token ignored: expired ({age:.1f} s old)"
        if age < -CLOCK_SLACK_S:
            return None, "track token ignored: its time is after the request's"
        return track, None
