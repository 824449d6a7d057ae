"""HMM: Viterbi and forward-backward against brute-force enumeration; the lane model."""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass

import numpy as np
import pytest

from service.batch.hmm import (
    LaneHmmParams,
    forward_backward,
    lane_center_offsets_m,
    lane_emission,
    lane_transition,
    viterbi,
)


def _random_chain(rng: np.random.Generator, sizes: list[int]):
    emit = [np.log(rng.uniform(0.01, 1.0, s)) for s in sizes]
    trans = []
    for a, b in itertools.pairwise(sizes):
        m = rng.uniform(0.01, 1.0, (a, b))
        trans.append(np.log(m / m.sum(axis=1, keepdims=True)))
    init = rng.uniform(0.1, 1.0, sizes[0])
    return emit, trans, np.log(init / init.sum())


def _joint(path, emit, trans, init) -> float:
    s = init[path[0]] + emit[0][path[0]]
    for t in range(1, len(path)):
        s += trans[t - 1][path[t - 1], path[t]] + emit[t][path[t]]
    return s


@pytest.mark.parametrize("seed", range(5))
def test_viterbi__matches_brute_force(seed: int) -> None:
    rng = np.random.default_rng(seed)
    sizes = [int(x) for x in rng.integers(1, 4, size=5)]
    emit, trans, init = _random_chain(rng, sizes)
    paths = list(itertools.product(*[range(s) for s in sizes]))
    scores = [_joint(p, emit, trans, init) for p in paths]
    best = paths[int(np.argmax(scores))]
    path, logp = viterbi(emit, trans, init)
    assert tuple(path.tolist()) == best
    assert logp == pytest.approx(max(scores), abs=1e-9)


@pytest.mark.parametrize("seed", range(5))
def test_forward_backward__matches_brute_force(seed: int) -> None:
    rng = np.random.default_rng(100 + seed)
    sizes = [int(x) for x in rng.integers(1, 4, size=4)]
    emit, trans, init = _random_chain(rng, sizes)
    paths = list(itertools.product(*[range(s) for s in sizes]))
    joint = np.exp([_joint(p, emit, trans, init) for p in paths])
    marg = [np.zeros(s) for s in sizes]
    for p, w in zip(paths, joint, strict=True):
        for t, s in enumerate(p):
            marg[t][s] += w
    post, log_z = forward_backward(emit, trans, init)
    assert log_z == pytest.approx(math.log(joint.sum()), abs=1e-9)
    for got, want in zip(post, marg, strict=True):
        np.testing.assert_allclose(got, want / joint.sum(), atol=1e-12)


def test_forward_backward__two_state_closed_form() -> None:
    # two steps, symmetric flip probability q, emissions e0=(a, 1-a), e1=(b, 1-b), uniform init:
    # P(s0=0 | obs) = a (b(1-q) + (1-b) q) / Z
    a, b, q = 0.8, 0.3, 0.1
    emit = [np.log([a, 1 - a]), np.log([b, 1 - b])]
    trans = [np.log([[1 - q, q], [q, 1 - q]])]
    post, _ = forward_backward(emit, trans)
    num0 = a * (b * (1 - q) + (1 - b) * q)
    num1 = (1 - a) * (b * q + (1 - b) * (1 - q))
    assert post[0][0] == pytest.approx(num0 / (num0 + num1), abs=1e-12)
    # and Viterbi keeps state 0 through: 0.8*0.9*0.3=0.216 > others (0.8*0.1*0.7=0.056, ...)
    path, _ = viterbi(emit, trans)
    assert path.tolist() == [0, 0]


def test_viterbi__long_chain_does_not_underflow() -> None:
    n = 5000
    emit = [np.log([0.9, 0.1])] * n
    trans = [np.log([[0.99, 0.01], [0.01, 0.99]])] * (n - 1)
    path, logp = viterbi(emit, trans)
    post, log_z = forward_backward(emit, trans)
    assert np.all(path == 0)
    assert np.isfinite(logp) and np.isfinite(log_z) and logp < -100
    assert all(abs(p.sum() - 1) < 1e-9 for p in post)


def test_hmm__rejects_mismatched_shapes() -> None:
    with pytest.raises(ValueError, match="shape"):
        viterbi([np.zeros(2), np.zeros(3)], [np.zeros((2, 2))])
    with pytest.raises(ValueError, match="transitions"):
        forward_backward([np.zeros(2)], [np.zeros((2, 2))])


@dataclass(frozen=True)
class _Lane:
    id: str
    width_m: float = 3.5
    can_change_left: bool = True
    can_change_right: bool = True
    successors: tuple[str, ...] = ()


def _row_probs(logt: np.ndarray) -> np.ndarray:
    return np.exp(logt)


def test_lane_transition__same_carriageway_stay_and_change() -> None:
    lanes = (
        _Lane("a", can_change_left=False),
        _Lane("b"),
        _Lane("c", can_change_right=False),
    )
    params = LaneHmmParams(tau_s=8.0, jump=0.0)
    t = _row_probs(lane_transition(lanes, lanes, 1.0, params))
    np.testing.assert_allclose(t.sum(axis=1), 1.0, atol=1e-12)
    p = 1 - math.exp(-1 / 8)
    # middle lane: stay 1-p, left/right p/2 each (normalised)
    w = np.array([p / 2, 1 - p, p / 2])
    np.testing.assert_allclose(t[1], w / w.sum(), atol=1e-12)
    assert t[0, 0] > 0.85 and t[0, 1] > t[0, 2]


def test_lane_transition__solid_line_blocks_change() -> None:
    lanes = (_Lane("a", can_change_right=False), _Lane("b", can_change_left=False))
    params = LaneHmmParams(jump=0.0, forbidden_factor=1e-3)
    t = _row_probs(lane_transition(lanes, lanes, 1.0, params))
    free = _row_probs(
        lane_transition((_Lane("a"), _Lane("b")), (_Lane("a"), _Lane("b")), 1.0, params)
    )
    assert t[0, 1] == pytest.approx(free[0, 1] * 1e-3 / (free[0, 0] + free[0, 1] * 1e-3), rel=1e-9)


def test_lane_transition__follows_successors_across_junction() -> None:
    # a 2-lane road continues into a 3-lane road where a new lane opens on the left:
    # a0 -> b1, a1 -> b2 (via an intermediate lanelet m); b0 has no predecessor here
    a = (_Lane("a0", successors=("b1",)), _Lane("a1", successors=("m",)))
    b = (_Lane("b0"), _Lane("b1"), _Lane("b2"))
    t = _row_probs(lane_transition(a, b, 0.5, LaneHmmParams(jump=0.0), {"m": ("b2",)}.get))
    assert np.argmax(t[0]) == 1 and np.argmax(t[1]) == 2
    assert t[0, 1] > 0.9 and t[1, 2] > 0.9


def test_lane_transition__unrelated_roads_are_uniform() -> None:
    t = _row_probs(lane_transition((_Lane("x"),), (_Lane("p"), _Lane("q")), 1.0, LaneHmmParams()))
    np.testing.assert_allclose(t, 0.5)


def test_lane_center_offsets__sign_and_size() -> None:
    # fix 0.5 m left of lane 1's centre on a road of 3.0, 3.5, 4.0 m lanes
    off = lane_center_offsets_m([3.0, 3.5, 4.0], 1, 0.5)
    np.testing.assert_allclose(off, [0.5 - 3.25, 0.5, 0.5 + 3.75])


def test_lane_emission__frame_dominates_weak_gnss() -> None:
    params = LaneHmmParams()
    off = lane_center_offsets_m([3.5, 3.5, 3.5], 0, 0.0)  # GNSS says lane 0
    e = lane_emission(np.array([0.05, 0.05, 0.9]), off, 5.0, params)  # frame says lane 2
    assert np.argmax(e) == 2
    e_none = lane_emission(None, off, 5.0, params)
    assert np.argmax(e_none) == 0 and e_none[0] > e_none[1] > e_none[2]
