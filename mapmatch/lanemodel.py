"""The lane model: one hidden Markov model of the ego lane, online and offline (pure NumPy).

States are the lanes of the matched carriageway, counted from the left in the direction of
travel. The service (one forward step per request, the state travelling in the track
token) and the batch path (Viterbi and forward-backward over a whole drive) use this one
module, so that they cannot disagree.

Emission of one step (:func:`log_emission`), the product of two independent sources:

* the **camera**: a likelihood over the lanes computed outside ``mapmatch`` (the two heads
  fused over the map's lane count and calibrated, see ``model.calibration``), floored by
  ``camera_floor`` so that no frame can make a lane impossible; uniform when a step has no
  frame;
* the **GNSS lateral term**: the signed lateral offset ``d_j`` of the raw fix from lane
  ``j``'s centreline (:func:`lane_offsets_m`) under a Gaussian of per-axis sigma
  ``sigma = max(gnss_radius_to_sigma * accuracy_m, gnss_sigma_floor_m)``, mixed with a
  uniform outlier density over the carriageway's width (share ``gnss_outlier_share``:
  multipath and map offsets produce errors no Gaussian explains).

  Accuracy convention: ``accuracy_m`` is the **68 % horizontal radius**, as phone
  platforms report it (Android ``Location.getAccuracy``, iOS ``horizontalAccuracy``). For
  a circular Gaussian of per-axis sigma ``s``, ``P(r <= R) = 1 - exp(-R^2 / 2 s^2)``, so
  the 68 % radius is ``R = s * sqrt(-2 ln 0.32) = 1.5096 s`` and
  ``gnss_radius_to_sigma = 1 / 1.5096``. The floor keeps receivers that state
  centimetres (or lie) from overruling the camera on a map that is itself only good to
  decimetres.

Transition between two steps ``dt_s`` apart (:func:`log_transition`): the vehicle crosses
``k`` lane boundaries with probability ``Poisson(k; dt_s / lane_change_tau_s)`` truncated
to ``k <= k_max`` and renormalised, each side equally likely. ``k_max`` bounds lane changes
by time and travel (:func:`max_lane_changes`): a change takes at least
``lane_change_min_s`` seconds and ``lane_change_min_m`` metres of forward travel, so at
normal speed no more than one lane in about two seconds, and none while standing.
Crossing a boundary the map marks as not crossable (``LaneInfo.can_change_left/right``
of the current carriageway) is multiplied by ``forbidden_factor`` (small, not zero: maps
and matches can be wrong). Which lane of the current carriageway continues a lane of the
previous one comes from the lane graph: the same lane id, or a successor within
``max_hops`` steps, so lane counts change at merges and splits; lanes without a
continuation (a lane that ends) are placed by their nearest neighbour that has one.
Carriageways that the graph does not link get a uniform transition. A share ``jump`` of
every row is spread over all states so that a wrong match can never dead-end the chain.

The online step (:meth:`LaneModel.step`) is exactly the forward recursion of the offline
filter (:meth:`LaneModel.decode`): the same emission and transition arrays, normalised
at every step.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from mapmatch.types import RADIUS68_PER_SIGMA  # noqa: F401  (re-exported; defined with GnssFix)


@dataclass(frozen=True, slots=True)
class LaneModelParams:
    """Every number of the lane model (see the module docstring). No defaults here: the
    service's settings are their one home (``service.settings.Settings``)."""

    lane_change_tau_s: float
    lane_change_min_s: float
    lane_change_min_m: float
    forbidden_factor: float
    jump: float
    camera_floor: float
    gnss_radius_to_sigma: float
    gnss_sigma_floor_m: float
    gnss_outlier_share: float
    max_hops: int

    def __post_init__(self) -> None:
        for name in ("lane_change_tau_s", "lane_change_min_s", "gnss_radius_to_sigma"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)}")
        for name in ("lane_change_min_m", "gnss_sigma_floor_m"):
            if not getattr(self, name) >= 0:
                raise ValueError(f"{name} must be >= 0, got {getattr(self, name)}")
        for name in ("forbidden_factor", "jump", "camera_floor", "gnss_outlier_share"):
            if not 0.0 <= getattr(self, name) < 1.0:
                raise ValueError(f"{name} must be in [0, 1), got {getattr(self, name)}")
        if self.max_hops < 0:
            raise ValueError(f"max_hops must be >= 0, got {self.max_hops}")


@dataclass(frozen=True, slots=True)
class LaneObservation:
    """What one step knows about the lanes of its carriageway.

    ``lanes``: ``LaneInfo``-like (``id``, ``width_m``, ``can_change_left``,
    ``can_change_right``), left to right. ``nearest_lane_index`` / ``lateral_offset_m``:
    the lane the raw fix lies in and its signed offset from that lane's centreline
    (> 0: left), as in ``RoadMatch``. ``accuracy_m``: the fix's 68 % horizontal radius.
    ``camera_likelihood``: ``(len(lanes),)`` non-negative, or None (no frame).
    ``t_s``: time of the step; ``speed_mps``: speed over ground if known.
    """

    lanes: tuple[Any, ...]
    nearest_lane_index: int
    lateral_offset_m: float
    accuracy_m: float
    t_s: float
    camera_likelihood: tuple[float, ...] | None = None
    speed_mps: float | None = None

    @property
    def lane_ids(self) -> tuple[str, ...]:
        return tuple(str(lane.id) for lane in self.lanes)

    @classmethod
    def from_match(
        cls,
        match: Any,
        accuracy_m: float,
        t_s: float,
        camera_likelihood: Sequence[float] | None = None,
        speed_mps: float | None = None,
    ) -> LaneObservation:
        """From a ``RoadMatch`` of the fix."""
        cam = None
        if camera_likelihood is not None:
            cam = tuple(float(x) for x in camera_likelihood)
            if len(cam) != len(match.lanes):
                raise ValueError(
                    f"camera likelihood has {len(cam)} lanes, the road {len(match.lanes)}"
                )
        return cls(
            lanes=tuple(match.lanes),
            nearest_lane_index=int(match.nearest_lane_index),
            lateral_offset_m=float(match.lateral_offset_m),
            accuracy_m=float(accuracy_m),
            t_s=float(t_s),
            camera_likelihood=cam,
            speed_mps=None if speed_mps is None else float(speed_mps),
        )


@dataclass(frozen=True, slots=True)
class DecodedChain:
    """Offline decode of a chain of observations: ``path`` (T,) the Viterbi lanes,
    ``smoothed`` / ``filtered`` one posterior per step (forward-backward / forward only,
    each summing to 1), ``log_evidence`` ``log P(observations)``."""

    path: tuple[int, ...]
    smoothed: tuple[np.ndarray, ...]
    filtered: tuple[np.ndarray, ...]
    log_evidence: float


# ------------------------------------------------------------------ geometry and terms


def lane_offsets_m(
    widths_m: Sequence[float], nearest_index: int, lateral_offset_m: float
) -> np.ndarray:
    """Signed lateral offset ``(L,)`` of the raw fix from each lane's centreline, metres.

    ``lateral_offset_m`` is the fix's offset from the centre of lane ``nearest_index``
    (> 0: left of the travel direction); lanes are ordered left to right. Snapping onto
    lane ``j`` moves the fix by about ``-offsets[j]`` (> 0: to the left).
    """
    w = np.asarray(widths_m, dtype=np.float64)
    centres = np.cumsum(w) - w / 2.0  # metres right of the left edge
    return lateral_offset_m + (centres - centres[nearest_index])


def gnss_sigma_m(accuracy_m: float, params: LaneModelParams) -> float:
    """Per-axis sigma of the fix from its stated 68 % radius, floored."""
    return max(params.gnss_radius_to_sigma * float(accuracy_m), params.gnss_sigma_floor_m)


def gnss_log_likelihood(
    widths_m: Sequence[float],
    nearest_index: int,
    lateral_offset_m: float,
    accuracy_m: float,
    params: LaneModelParams,
) -> np.ndarray:
    """``log p(fix | lane j)`` ``(L,)`` of the lateral offset (densities per metre)."""
    d = lane_offsets_m(widths_m, nearest_index, lateral_offset_m)
    s = gnss_sigma_m(accuracy_m, params)
    road_w = max(float(np.sum(widths_m)), 1e-3)
    eps = params.gnss_outlier_share
    gauss = np.exp(-0.5 * (d / s) ** 2) / (math.sqrt(2.0 * math.pi) * s)
    return np.log((1.0 - eps) * gauss + eps / road_w + 1e-300)


def camera_log_likelihood(likelihood: Sequence[float] | None, n: int, floor: float) -> np.ndarray:
    """``log`` of the floored, normalised camera likelihood ``(n,)``; zeros without one."""
    if likelihood is None:
        return np.zeros(n)
    c = np.asarray(likelihood, dtype=np.float64)
    if c.shape != (n,) or not np.all(np.isfinite(c)) or np.any(c < 0) or c.sum() <= 0:
        raise ValueError(f"camera likelihood must be {n} finite non-negative values")
    return np.log(floor + (1.0 - floor) * c / c.sum())


def log_emission(obs: LaneObservation, params: LaneModelParams) -> np.ndarray:
    """Log emission ``(L,)`` of one step: camera term + GNSS lateral term."""
    widths = [lane.width_m for lane in obs.lanes]
    return camera_log_likelihood(
        obs.camera_likelihood, len(widths), params.camera_floor
    ) + gnss_log_likelihood(
        widths, obs.nearest_lane_index, obs.lateral_offset_m, obs.accuracy_m, params
    )


def max_lane_changes(dt_s: float, speed_mps: float | None, params: LaneModelParams) -> int:
    """Most boundaries crossable in ``dt_s`` at ``speed_mps`` (None: by time alone)."""
    if dt_s <= 0:
        return 0
    room = dt_s / params.lane_change_min_s
    if speed_mps is not None and params.lane_change_min_m > 0:
        room = min(room, speed_mps * dt_s / params.lane_change_min_m)
    if room <= 0:
        return 0
    return max(1, math.ceil(room - 1e-9))


def _crossing_count_probs(dt_s: float, k_max: int, params: LaneModelParams) -> np.ndarray:
    lam = max(dt_s, 0.0) / params.lane_change_tau_s
    k = np.arange(k_max + 1)
    logp = k * math.log(max(lam, 1e-300)) - lam - np.array([math.lgamma(x + 1) for x in k])
    if lam == 0.0:
        logp = np.where(k == 0, 0.0, -np.inf)
    p = np.exp(logp - logp.max())
    return p / p.sum()


def _continuations(
    ids_a: Sequence[str],
    ids_b: Sequence[str],
    successors_of: Callable[[str], Sequence[str]],
    max_hops: int,
) -> dict[int, int]:
    """Index in ``ids_b`` of the lane that continues each lane of ``ids_a`` (if any)."""
    where_b = {lane: j for j, lane in enumerate(ids_b)}
    out: dict[int, int] = {}
    for i, lane in enumerate(ids_a):
        frontier, seen = [lane], {lane}
        for _hop in range(max_hops + 1):
            hit = [where_b[x] for x in frontier if x in where_b]
            if hit:
                out[i] = min(hit, key=lambda j, i=i: abs(j - i))
                break
            nxt = []
            for x in frontier:
                for s in successors_of(x):
                    if s not in seen:
                        seen.add(s)
                        nxt.append(s)
            frontier = nxt
            if not frontier:
                break
    return out


def _expected_index(cont: dict[int, int], i: int) -> int:
    """Where lane ``i`` continues: its own continuation, else its nearest neighbour's
    shifted by the lanes between them."""
    if i in cont:
        return cont[i]
    anchor = min(cont, key=lambda a: (abs(a - i), a))
    return cont[anchor] + (i - anchor)


def _crossing_allowed(lanes: Sequence[Any], start: int, k: int) -> bool:
    """Whether moving ``k`` lanes from position ``start`` of ``lanes`` (> 0: right)
    crosses only boundaries the map lets vehicles cross; positions beyond the lane list
    (a lane that ended) are not checked."""
    step = 1 if k > 0 else -1
    pos = start
    for _ in range(abs(k)):
        if 0 <= pos < len(lanes):
            lane = lanes[pos]
            if not (lane.can_change_right if step > 0 else lane.can_change_left):
                return False
        pos += step
    return True


def lane_shift(
    ids_a: Sequence[str],
    ids_b: Sequence[str],
    i: int,
    j: int,
    successors_of: Callable[[str], Sequence[str]],
    params: LaneModelParams,
) -> int | None:
    """Lanes moved sideways (> 0: to the right) from lane ``i`` of carriageway ``ids_a``
    to lane ``j`` of ``ids_b``; None when the lane graph does not link them."""
    cont = _continuations(ids_a, ids_b, successors_of, params.max_hops)
    return j - _expected_index(cont, i) if cont else None


def log_transition(
    ids_a: Sequence[str],
    obs_b: LaneObservation,
    dt_s: float,
    successors_of: Callable[[str], Sequence[str]],
    params: LaneModelParams,
) -> np.ndarray:
    """Log transition ``(len(ids_a), len(obs_b.lanes))`` from the previous step's lanes
    (by id) to the current carriageway; rows sum to 1 in probability."""
    lanes_b = obs_b.lanes
    ids_b = obs_b.lane_ids
    na, nb = len(ids_a), len(ids_b)
    cont = _continuations(ids_a, ids_b, successors_of, params.max_hops)
    if not cont:
        return np.full((na, nb), -math.log(nb))  # unrelated carriageways
    k_max = max_lane_changes(dt_s, obs_b.speed_mps, params)
    pk = _crossing_count_probs(dt_s, k_max, params)
    weights = np.zeros((na, nb))
    for i in range(na):
        e = _expected_index(cont, i)
        for j in range(nb):
            k = j - e
            if abs(k) > k_max:
                continue
            w = pk[0] if k == 0 else 0.5 * pk[abs(k)]
            if k != 0 and not _crossing_allowed(lanes_b, e, k):
                w *= params.forbidden_factor
            weights[i, j] = w
    rows = weights.sum(axis=1, keepdims=True)
    # a lane continuing beyond the current lanes with no reachable one: spread evenly
    weights = np.where(rows > 0, weights / np.where(rows > 0, rows, 1.0), 1.0 / nb)
    weights = (1.0 - params.jump) * weights + params.jump / nb
    with np.errstate(divide="ignore"):  # jump = 0 leaves impossible moves at -inf
        return np.log(weights)


# ------------------------------------------------------------------ chain algorithms


def _logsumexp(a: np.ndarray, axis: int) -> np.ndarray:
    m = np.max(a, axis=axis, keepdims=True)
    m = np.where(np.isfinite(m), m, 0.0)
    with np.errstate(divide="ignore"):
        out = np.log(np.sum(np.exp(a - m), axis=axis, keepdims=True)) + m
    return np.squeeze(out, axis=axis)


def _check(log_emit: Sequence[np.ndarray], log_trans: Sequence[np.ndarray]) -> None:
    if len(log_emit) < 1:
        raise ValueError("need at least one step")
    if len(log_trans) != len(log_emit) - 1:
        raise ValueError(f"{len(log_emit)} steps need {len(log_emit) - 1} transitions")
    for t, tr in enumerate(log_trans):
        shape = (len(log_emit[t]), len(log_emit[t + 1]))
        if tr.shape != shape:
            raise ValueError(f"transition {t} has shape {tr.shape}, expected {shape}")


def _init(log_emit: Sequence[np.ndarray], log_init: np.ndarray | None) -> np.ndarray:
    s0 = len(log_emit[0])
    return np.full(s0, -math.log(s0)) if log_init is None else np.asarray(log_init, float)


def viterbi(
    log_emit: Sequence[np.ndarray],
    log_trans: Sequence[np.ndarray],
    log_init: np.ndarray | None = None,
) -> tuple[np.ndarray, float]:
    """Most probable state path over a chain whose state set may change per step.

    Args:
        log_emit: per step ``t`` an array ``(S_t,)`` of log emission likelihoods.
        log_trans: per step ``t < T-1`` an array ``(S_t, S_{t+1})``, ``log P(j | i)``.
        log_init: ``(S_0,)`` log prior of the first state (default uniform).
    Returns:
        ``(path (T,) int, log joint probability of the path)``. Ties go to the lower index.
    """
    _check(log_emit, log_trans)
    delta = _init(log_emit, log_init) + np.asarray(log_emit[0], float)
    back: list[np.ndarray] = []
    for t, tr in enumerate(log_trans):
        scores = delta[:, None] + tr  # (S_t, S_t+1)
        arg = np.argmax(scores, axis=0)
        back.append(arg)
        delta = scores[arg, np.arange(scores.shape[1])] + np.asarray(log_emit[t + 1], float)
    path = np.empty(len(log_emit), dtype=np.int64)
    path[-1] = int(np.argmax(delta))
    best = float(delta[path[-1]])
    for t in range(len(back) - 1, -1, -1):
        path[t] = back[t][path[t + 1]]
    return path, best


def forward_step(
    prior: np.ndarray | None, log_emit: np.ndarray, log_trans: np.ndarray | None
) -> np.ndarray:
    """One normalised forward step: ``post ∝ (prior @ T) * exp(log_emit)``.

    Without a prior the prior is uniform. The one recursion both :meth:`LaneModel.step`
    (online) and :func:`forward_backward` (offline) run.
    """
    e = np.asarray(log_emit, dtype=np.float64)
    if prior is None:
        log_pred = np.full(e.size, -math.log(e.size))
    else:
        with np.errstate(divide="ignore"):
            log_pred = _logsumexp(np.log(np.asarray(prior, float))[:, None] + log_trans, axis=0)
    a = log_pred + e
    p = np.exp(a - np.max(a))
    return p / p.sum()


def forward_backward(
    log_emit: Sequence[np.ndarray],
    log_trans: Sequence[np.ndarray],
    log_init: np.ndarray | None = None,
) -> tuple[list[np.ndarray], float, list[np.ndarray]]:
    """Posterior marginals ``P(state_t = i | all observations)``.

    Same arguments as :func:`viterbi`. Returns ``(smoothed, log evidence, filtered)``:
    one array ``(S_t,)`` per step for the smoothed and the filtered (forward only,
    ``P(state_t | observations up to t)``) posteriors, each summing to 1.
    """
    _check(log_emit, log_trans)
    init = _init(log_emit, log_init)
    alpha = [init + np.asarray(log_emit[0], float)]
    for t, tr in enumerate(log_trans):
        alpha.append(
            _logsumexp(alpha[-1][:, None] + tr, axis=0) + np.asarray(log_emit[t + 1], float)
        )
    beta = [np.zeros(len(log_emit[-1]))]
    for t in range(len(log_trans) - 1, -1, -1):
        nxt = np.asarray(log_emit[t + 1], float) + beta[0]
        beta.insert(0, _logsumexp(log_trans[t] + nxt[None, :], axis=1))
    log_z = float(_logsumexp(alpha[-1], axis=0))
    post, filt = [], []
    for a, b in zip(alpha, beta, strict=True):
        p = np.exp(a + b - log_z)
        post.append(p / p.sum())
        f = np.exp(a - np.max(a))
        filt.append(f / f.sum())
    return post, log_z, filt


# ------------------------------------------------------------------ the model


class LaneModel:
    """The lane HMM on one map: parameters plus the lane graph's successor lookup.

    ``successors_of(lane_id)`` gives the ids that follow a lane (``HDMap.lane_info``);
    it must answer ``()`` for ids it does not know.
    """

    def __init__(
        self, params: LaneModelParams, successors_of: Callable[[str], Sequence[str]]
    ) -> None:
        self.params = params
        self._successors_of = successors_of
        self._succ_cache: dict[str, tuple[str, ...]] = {}

    def successors(self, lane_id: str) -> tuple[str, ...]:
        hit = self._succ_cache.get(lane_id)
        if hit is None:
            if len(self._succ_cache) > 100_000:
                self._succ_cache.clear()
            hit = self._succ_cache[lane_id] = tuple(self._successors_of(lane_id))
        return hit

    def emission(self, obs: LaneObservation) -> np.ndarray:
        return log_emission(obs, self.params)

    def transition(self, prev_ids: Sequence[str], obs: LaneObservation, dt_s: float) -> np.ndarray:
        return log_transition(prev_ids, obs, dt_s, self.successors, self.params)

    def linked(self, prev_ids: Sequence[str], obs: LaneObservation) -> bool:
        """Whether the lane graph links any of ``prev_ids`` to ``obs``'s lanes (else the
        transition is uniform: the same as starting afresh)."""
        return bool(_continuations(prev_ids, obs.lane_ids, self.successors, self.params.max_hops))

    def step(
        self,
        prior_probs: Sequence[float] | None,
        prior_ids: Sequence[str] | None,
        prior_t_s: float | None,
        obs: LaneObservation,
    ) -> np.ndarray:
        """Online forward step: the posterior ``(len(obs.lanes),)`` given the previous
        step's posterior (over the lanes ``prior_ids``, at ``prior_t_s``)."""
        e = self.emission(obs)
        if prior_probs is None or prior_ids is None or prior_t_s is None:
            return forward_step(None, e, None)
        dt = max(0.0, obs.t_s - float(prior_t_s))
        return forward_step(np.asarray(prior_probs, float), e, self.transition(prior_ids, obs, dt))

    def chain(self, steps: Sequence[LaneObservation]) -> tuple[list[np.ndarray], list[np.ndarray]]:
        """Log emissions and transitions of a chain of observations (times must not go
        backwards; a backwards step counts as ``dt = 0``)."""
        emit = [self.emission(o) for o in steps]
        trans = [
            self.transition(a.lane_ids, b, max(0.0, b.t_s - a.t_s))
            for a, b in zip(steps, steps[1:], strict=False)
        ]
        return emit, trans

    def decode(self, steps: Sequence[LaneObservation]) -> DecodedChain:
        """Viterbi path, smoothed and filtered posteriors of a whole chain."""
        emit, trans = self.chain(steps)
        path, _ = viterbi(emit, trans)
        smoothed, log_z, filtered = forward_backward(emit, trans)
        return DecodedChain(
            path=tuple(int(x) for x in path),
            smoothed=tuple(smoothed),
            filtered=tuple(filtered),
            log_evidence=log_z,
        )

    def shift(self, a: LaneObservation, b: LaneObservation, i: int, j: int) -> int | None:
        """Lanes moved sideways from lane ``i`` at step ``a`` to lane ``j`` at step ``b``."""
        return lane_shift(a.lane_ids, b.lane_ids, i, j, self.successors, self.params)
