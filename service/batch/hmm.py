"""Offline HMM over (carriageway, lane) states: Viterbi and forward-backward.

Two layers:

* generic chain algorithms on log-probabilities with a *varying* state set per step:
  :func:`viterbi` (most probable state sequence) and :func:`forward_backward` (posterior
  marginals), both in log space so long drives do not underflow;
* the lane model: :func:`lane_transition` (from the lanes of one fix's carriageway to the
  next fix's) and :func:`lane_emission` (fused two-head probabilities plus a weak GNSS
  lateral term).

Transition model, per step of ``dt_s`` seconds (``p = 1 - exp(-dt_s / tau_s)``, the chance
of at least one lane change in the step): moving ``k`` lanes sideways has weight
``1 - p`` for ``k = 0`` and ``(p / 2) ** |k|`` otherwise; a move across a boundary the
map forbids (solid line) is multiplied by ``forbidden_factor``. Which lane of the next
carriageway "continues" a lane is found from lane ids: the same lane, or a successor
reachable within ``max_hops`` successor steps; lanes without a continuation are placed by
their nearest neighbour that has one. A small ``jump`` share of every row is spread over
all next states so that a wrong carriageway match can never dead-end the chain.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

NEG_INF = -np.inf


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


def viterbi(
    log_emit: Sequence[np.ndarray],
    log_trans: Sequence[np.ndarray],
    log_init: np.ndarray | None = None,
) -> tuple[np.ndarray, float]:
    """Most probable state path.

    Args:
        log_emit: per step ``t`` an array ``(S_t,)`` of log emission likelihoods.
        log_trans: per step ``t < T-1`` an array ``(S_t, S_{t+1})``, ``log P(j | i)``.
        log_init: ``(S_0,)`` log prior of the first state (default uniform).
    Returns:
        ``(path (T,) int, log joint probability of the path)``. Ties go to the lower index.
    """
    _check(log_emit, log_trans)
    s0 = len(log_emit[0])
    init = np.full(s0, -math.log(s0)) if log_init is None else np.asarray(log_init, float)
    delta = init + np.asarray(log_emit[0], float)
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


def forward_backward(
    log_emit: Sequence[np.ndarray],
    log_trans: Sequence[np.ndarray],
    log_init: np.ndarray | None = None,
) -> tuple[list[np.ndarray], float]:
    """Posterior marginals ``P(state_t = i | all observations)``.

    Same arguments as :func:`viterbi`. Returns ``(posteriors, log evidence)``: one array
    ``(S_t,)`` per step, each summing to 1, and ``log P(observations)``.
    """
    _check(log_emit, log_trans)
    s0 = len(log_emit[0])
    init = np.full(s0, -math.log(s0)) if log_init is None else np.asarray(log_init, float)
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
    post = []
    for a, b in zip(alpha, beta, strict=True):
        p = np.exp(a + b - log_z)
        post.append(p / p.sum())
    return post, log_z


# ------------------------------------------------------------------ lane model


@dataclass(frozen=True, slots=True)
class LaneHmmParams:
    """Parameters of the lane model (see the module docstring).

    ``tau_s``: mean time between lane changes, seconds (the service's HMM uses the same
    constant). ``forbidden_factor``: weight of a move across a boundary marked as not
    crossable — small, not zero, because maps and matches can be wrong. ``jump``: share
    of each transition row spread over all next states. ``emission_floor``: no frame makes
    a lane impossible. ``gnss_sigma_scale``: the GNSS lateral term uses a Gaussian of
    ``gnss_sigma_scale * accuracy_m`` (weak: GNSS has metre-level bias). ``max_hops``:
    successor steps searched to link lanes of consecutive fixes.
    """

    tau_s: float = 8.0
    forbidden_factor: float = 1e-3
    jump: float = 1e-4
    emission_floor: float = 0.02
    gnss_sigma_scale: float = 2.0
    min_gnss_sigma_m: float = 2.0
    max_hops: int = 4


def lane_center_offsets_m(
    widths_m: Sequence[float], nearest_index: int, lateral_offset_m: float
) -> np.ndarray:
    """Signed lateral offset (L,) of the raw fix from each lane's centre, metres.

    ``lateral_offset_m`` is the fix's offset from the centre of lane ``nearest_index``
    (> 0: left of the travel direction); lanes are ordered left to right. Snapping onto
    lane ``j`` moves the fix by ``-offsets[j]`` (> 0: to the left).
    """
    w = np.asarray(widths_m, dtype=np.float64)
    # centre of each lane measured from the left edge, growing to the right
    centers = np.cumsum(w) - w / 2.0
    return lateral_offset_m + (centers - centers[nearest_index])


def lane_emission(
    fused_from_left: np.ndarray | None,
    offsets_m: np.ndarray,
    accuracy_m: float,
    params: LaneHmmParams,
) -> np.ndarray:
    """Log emission ``(L,)`` for the lanes of one carriageway.

    ``fused_from_left``: the frame's distribution over lanes from the left (fused two
    heads), or None when the fix has no frame (then only the GNSS term speaks).
    ``offsets_m``: :func:`lane_center_offsets_m`.
    """
    n = len(offsets_m)
    if fused_from_left is None:
        model = np.full(n, 1.0 / n)
    else:
        f = np.asarray(fused_from_left, dtype=np.float64)
        model = f / max(f.sum(), 1e-12)
    fl = params.emission_floor
    sigma = max(params.min_gnss_sigma_m, params.gnss_sigma_scale * float(accuracy_m))
    return np.log(fl + (1.0 - fl) * model) - 0.5 * (np.asarray(offsets_m) / sigma) ** 2


def _continuations(
    lanes_a: Sequence[Any],
    lanes_b: Sequence[Any],
    successors_of: Callable[[str], Sequence[str]],
    max_hops: int,
) -> dict[int, int]:
    """Index in ``lanes_b`` of the lane that continues each lane of ``lanes_a`` (if any)."""
    where_b = {lane.id: j for j, lane in enumerate(lanes_b)}
    out: dict[int, int] = {}
    for i, lane in enumerate(lanes_a):
        frontier, seen = [lane.id], {lane.id}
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


def lane_transition(
    lanes_a: Sequence[Any],
    lanes_b: Sequence[Any],
    dt_s: float,
    params: LaneHmmParams,
    successors_of: Callable[[str], Sequence[str]] | None = None,
) -> np.ndarray:
    """Log transition matrix ``(len(lanes_a), len(lanes_b))`` between two fixes' lanes.

    ``lanes_*`` are ``LaneInfo``-like (``id``, ``successors``, ``can_change_left``,
    ``can_change_right``), left to right. ``successors_of`` looks up successors of lane
    ids that are in neither list (default: only those two lists are known).
    """
    known = {lane.id: tuple(lane.successors) for lane in (*lanes_a, *lanes_b)}

    def succ(x: str) -> Sequence[str]:
        if x in known:
            return known[x]
        return successors_of(x) if successors_of is not None else ()

    na, nb = len(lanes_a), len(lanes_b)
    cont = _continuations(lanes_a, lanes_b, succ, params.max_hops)
    weights = np.zeros((na, nb))
    if cont:
        p = 1.0 - math.exp(-max(dt_s, 0.0) / params.tau_s)
        for i in range(na):
            has_own = i in cont
            expected = _expected_index(cont, i)
            for j in range(nb):
                k = j - expected
                w = (1.0 - p) if k == 0 else (0.5 * p) ** abs(k)
                if has_own and k != 0 and not _crossing_allowed(lanes_a, i, k):
                    w *= params.forbidden_factor
                weights[i, j] = w
        weights /= np.maximum(weights.sum(axis=1, keepdims=True), 1e-300)
        weights = (1.0 - params.jump) * weights + params.jump / nb
    else:
        weights[:] = 1.0 / nb  # unrelated carriageways: no structure to follow
    return np.log(weights)


def _expected_index(cont: dict[int, int], i: int) -> int:
    """Where lane ``i`` continues in the next carriageway: its own continuation, else
    its nearest neighbour's shifted by the lanes between them."""
    if i in cont:
        return cont[i]
    anchor = min(cont, key=lambda a: (abs(a - i), a))
    return cont[anchor] + (i - anchor)


def lane_shift(
    lanes_a: Sequence[Any],
    lanes_b: Sequence[Any],
    i: int,
    j: int,
    params: LaneHmmParams,
    successors_of: Callable[[str], Sequence[str]] | None = None,
) -> int | None:
    """Lanes moved sideways (> 0: to the right) going from lane ``i`` of ``lanes_a`` to
    lane ``j`` of ``lanes_b``; None when the two carriageways are not linked."""
    known = {lane.id: tuple(lane.successors) for lane in (*lanes_a, *lanes_b)}

    def succ(x: str) -> Sequence[str]:
        if x in known:
            return known[x]
        return successors_of(x) if successors_of is not None else ()

    cont = _continuations(lanes_a, lanes_b, succ, params.max_hops)
    return j - _expected_index(cont, i) if cont else None


def _crossing_allowed(lanes: Sequence[Any], i: int, k: int) -> bool:
    """Whether moving ``k`` lanes from lane ``i`` (> 0: right) crosses only boundaries
    the map lets vehicles cross; moves beyond the lane list are checked as far as known."""
    step = 1 if k > 0 else -1
    pos = i
    for _ in range(abs(k)):
        if not 0 <= pos < len(lanes):
            return True
        lane = lanes[pos]
        if not (lane.can_change_right if step > 0 else lane.can_change_left):
            return False
        pos += step
    return True
