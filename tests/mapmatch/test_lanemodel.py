"""The lane model: chain algorithms against brute force, emission and transition terms."""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass

import numpy as np
import pytest

from mapmatch.lanemodel import (
    RADIUS68_PER_SIGMA,
    LaneModel,
    LaneModelParams,
    LaneObservation,
    forward_backward,
    forward_step,
    gnss_log_likelihood,
    lane_offsets_m,
    log_emission,
    log_transition,
    max_lane_changes,
    viterbi,
)


def _params(**kw) -> LaneModelParams:
    base = dict(
        lane_change_tau_s=8.0,
        lane_change_min_s=2.0,
        lane_change_min_m=25.0,
        forbidden_factor=1e-3,
        jump=0.0,
        camera_floor=0.0,
        gnss_radius_to_sigma=1.0 / RADIUS68_PER_SIGMA,
        gnss_sigma_floor_m=0.5,
        gnss_outlier_share=0.0,
        max_hops=4,
    )
    base.update(kw)
    return LaneModelParams(**base)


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
    post, log_z, _ = forward_backward(emit, trans, init)
    assert log_z == pytest.approx(math.log(joint.sum()), abs=1e-9)
    for got, want in zip(post, marg, strict=True):
        np.testing.assert_allclose(got, want / joint.sum(), atol=1e-12)


def test_forward_backward__two_state_closed_form() -> None:
    # two steps, symmetric flip probability q, emissions e0=(a, 1-a), e1=(b, 1-b), uniform init:
    # P(s0=0 | obs) = a (b(1-q) + (1-b) q) / Z
    a, b, q = 0.8, 0.3, 0.1
    emit = [np.log([a, 1 - a]), np.log([b, 1 - b])]
    trans = [np.log([[1 - q, q], [q, 1 - q]])]
    post, _, _ = forward_backward(emit, trans)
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
    post, log_z, _ = forward_backward(emit, trans)
    assert np.all(path == 0)
    assert np.isfinite(logp) and np.isfinite(log_z) and logp < -100
    assert all(abs(p.sum() - 1) < 1e-9 for p in post)


def test_chain__rejects_mismatched_shapes() -> None:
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


def _obs(lanes, t_s=0.0, cam=None, nearest=0, offset=0.0, acc=3.0, speed=None):
    return LaneObservation(tuple(lanes), nearest, offset, acc, t_s, cam, speed)


def _succ(lanes, extra=None):
    table = {ln.id: ln.successors for ln in lanes}
    table.update(extra or {})
    return lambda x: table.get(x, ())


def _trans(ids_a, lanes_b, dt, params, succ=None, speed=None):
    succ = succ or _succ(lanes_b)
    return np.exp(log_transition(ids_a, _obs(lanes_b, speed=speed), dt, succ, params))


def test_radius68__is_one_point_five_sigma() -> None:
    # P(r <= R) of a circular Gaussian = 1 - exp(-R^2 / 2 sigma^2) = 0.68
    assert RADIUS68_PER_SIGMA == pytest.approx(1.5096, abs=1e-4)
    assert 1 - math.exp(-(RADIUS68_PER_SIGMA**2) / 2) == pytest.approx(0.68)


def test_lane_offsets__sign_and_size() -> None:
    # fix 0.5 m left of lane 1's centre on a road of 3.0, 3.5, 4.0 m lanes
    off = lane_offsets_m([3.0, 3.5, 4.0], 1, 0.5)
    np.testing.assert_allclose(off, [0.5 - 3.25, 0.5, 0.5 + 3.75])


def test_gnss_log_likelihood__closed_form_with_radius_convention_and_outliers() -> None:
    p = _params(gnss_outlier_share=0.1)
    acc = 3.0  # 68 % radius -> sigma = 3 / 1.5096 = 1.987 m
    ll = gnss_log_likelihood([3.5, 3.5, 3.5], 0, -1.75, acc, p)  # fix on the 0|1 line
    s = acc / RADIUS68_PER_SIGMA
    d = np.array([-1.75, 1.75, 5.25])
    want = 0.9 * np.exp(-0.5 * (d / s) ** 2) / (math.sqrt(2 * math.pi) * s) + 0.1 / 10.5
    np.testing.assert_allclose(np.exp(ll), want, rtol=1e-12)
    assert ll[0] == pytest.approx(ll[1])


def test_gnss_log_likelihood__floor_for_overconfident_receivers() -> None:
    p = _params(gnss_sigma_floor_m=1.0)
    a = gnss_log_likelihood([3.5, 3.5], 0, -1.0, 0.01, p)  # claims 1 cm
    b = gnss_log_likelihood([3.5, 3.5], 0, -1.0, RADIUS68_PER_SIGMA * 1.0, p)  # sigma 1 m
    np.testing.assert_allclose(a, b)


def test_log_emission__camera_and_gnss_multiply() -> None:
    p = _params(camera_floor=0.0)
    lanes = [_Lane("a"), _Lane("b"), _Lane("c")]
    cam = (0.05, 0.05, 0.9)  # the frame says lane 2
    e = log_emission(_obs(lanes, cam=cam, nearest=0, offset=0.0, acc=1.5), p)
    g = gnss_log_likelihood([3.5] * 3, 0, 0.0, 1.5, p)
    np.testing.assert_allclose(e, np.log(np.array(cam)) + g)
    # no frame: GNSS alone
    np.testing.assert_allclose(log_emission(_obs(lanes, nearest=0, acc=1.5), p), g)


def test_max_lane_changes__time_and_speed_bounds() -> None:
    p = _params()
    assert max_lane_changes(0.0, None, p) == 0
    assert max_lane_changes(0.2, None, p) == 1
    assert max_lane_changes(2.0, None, p) == 1  # no more than one lane in two seconds
    assert max_lane_changes(2.5, None, p) == 2
    assert max_lane_changes(10.0, 0.0, p) == 0  # standing still: no lane change
    assert max_lane_changes(10.0, 5.0, p) == 2  # 50 m of travel at 25 m a change


def test_lane_transition__poisson_crossings_on_one_carriageway() -> None:
    lanes = (_Lane("a"), _Lane("b"), _Lane("c"))
    ids = [ln.id for ln in lanes]
    t = _trans(ids, lanes, 1.0, _params())
    np.testing.assert_allclose(t.sum(axis=1), 1.0, atol=1e-12)
    lam = 1.0 / 8.0
    p0, p1 = math.exp(-lam), lam * math.exp(-lam)  # k_max = 1 in one second
    w = np.array([p1 / 2, p0, p1 / 2])
    np.testing.assert_allclose(t[1], w / w.sum(), atol=1e-12)
    assert t[0, 2] == 0.0  # two lanes in one second: impossible
    t5 = _trans(ids, lanes, 5.0, _params())
    assert t5[0, 2] > 0.0  # ... but not in five


def test_lane_transition__not_crossable_line_blocks_change() -> None:
    lanes = (_Lane("a", can_change_right=False), _Lane("b", can_change_left=False))
    free = (_Lane("a"), _Lane("b"))
    p = _params(forbidden_factor=1e-3)
    t = _trans(["a", "b"], lanes, 1.0, p)
    f = _trans(["a", "b"], free, 1.0, p)
    assert t[0, 1] == pytest.approx(f[0, 1] * 1e-3 / (f[0, 0] + f[0, 1] * 1e-3), rel=1e-9)


def test_lane_transition__lane_count_changes_through_the_lane_graph() -> None:
    # a 2-lane road continues into a 3-lane road where a new lane opens on the left:
    # a0 -> b1, a1 -> b2 (via an intermediate lanelet m); b0 has no predecessor here
    b = (_Lane("b0"), _Lane("b1"), _Lane("b2"))
    succ = _succ((_Lane("a0", successors=("b1",)), _Lane("a1", successors=("m",))), {"m": ("b2",)})
    t = _trans(["a0", "a1"], b, 0.5, _params(), succ)
    assert np.argmax(t[0]) == 1 and np.argmax(t[1]) == 2
    assert t[0, 1] > 0.9 and t[1, 2] > 0.9
    # a merge: three lanes into two, the left lane ends (no successor): it lands next to
    # its neighbour's continuation
    c = (_Lane("c0"), _Lane("c1"))
    succ = _succ((), {"b1": ("c0",), "b2": ("c1",)})
    t = _trans(["b0", "b1", "b2"], c, 0.5, _params(), succ)
    assert t.shape == (3, 2) and np.argmax(t[1]) == 0 and np.argmax(t[2]) == 1
    np.testing.assert_allclose(t[0], [1.0, 0.0], atol=0.1)  # expected at -1: spread


def test_lane_transition__unrelated_roads_are_uniform() -> None:
    t = _trans(["x"], (_Lane("p"), _Lane("q")), 1.0, _params(jump=1e-4))
    np.testing.assert_allclose(t, 0.5)


def test_lane_model__online_steps_equal_offline_filter() -> None:
    rng = np.random.default_rng(3)
    a = (_Lane("a0", successors=("b1",)), _Lane("a1", successors=("b2",)))
    b = (_Lane("b0"), _Lane("b1"), _Lane("b2", can_change_left=False))
    model = LaneModel(_params(jump=1e-4, camera_floor=1e-3), _succ(a + b))
    steps = []
    for k in range(12):
        lanes = a if k < 5 else b
        cam = rng.dirichlet(np.ones(len(lanes)))
        steps.append(
            _obs(lanes, 0.4 * k, tuple(cam), int(rng.integers(len(lanes))), rng.normal(), 2.0)
        )
    dec = model.decode(steps)
    prior = None
    for k, o in enumerate(steps):
        prev = steps[k - 1] if k else None
        prior = model.step(
            prior, None if prev is None else prev.lane_ids, None if prev is None else prev.t_s, o
        )
        np.testing.assert_allclose(prior, dec.filtered[k], rtol=1e-10, atol=1e-13)
    np.testing.assert_allclose(dec.smoothed[-1], dec.filtered[-1], rtol=1e-10)


def test_forward_step__no_prior_is_normalised_emission() -> None:
    post = forward_step(None, np.log([0.2, 0.6, 0.2]), None)
    np.testing.assert_allclose(post, [0.2, 0.6, 0.2])


def test_params__reject_out_of_range() -> None:
    with pytest.raises(ValueError, match="jump"):
        _params(jump=1.0)
    with pytest.raises(ValueError, match="lane_change_tau_s"):
        _params(lane_change_tau_s=0.0)
