"""The lane model: chain algorithms against brute force over the joint (scale, offset,
lane) state, emission and transition terms, and what the offset state is for."""

from __future__ import annotations

import itertools
import math
import os
import subprocess
import sys
import textwrap
from dataclasses import dataclass, replace

import numpy as np
import pytest

from mapmatch.lanemodel import (
    RADIUS68_PER_SIGMA,
    LaneModel,
    LaneModelParams,
    LaneObservation,
    StepTransition,
    camera_mode_log_transition,
    camera_mode_terms,
    error_hypotheses,
    forward_backward,
    forward_step,
    gnss_log_likelihood,
    initial_log_state,
    lane_offsets_m,
    log_emission,
    log_transition,
    max_lane_changes,
    offset_log_prior,
    offset_log_transition,
    viterbi,
)


def _params(**kw) -> LaneModelParams:
    """Independent fixes (no offset, one scale) unless told otherwise."""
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
        gnss_offset_share=0.0,
        gnss_offset_tau_s=30.0,
        gnss_offset_cells=1,
        gnss_offset_span=3.0,
        gnss_scale_factors=(1.0,),
        gnss_scale_prior=(1.0,),
        gnss_white_prior=0.0,
        camera_modes=("locked",),
        camera_mode_prior=(1.0,),
        camera_mode_tau_s=10.0,
    )
    base.update(kw)
    return LaneModelParams(**base)


def _offset_params(**kw) -> LaneModelParams:
    """The offset state as the settings have it."""
    base = dict(
        jump=1e-4,
        camera_floor=1e-3,
        gnss_outlier_share=0.02,
        gnss_offset_share=0.75,
        gnss_offset_cells=15,
        gnss_scale_factors=(0.5, 1.0, 2.0),
        gnss_scale_prior=(0.25, 0.5, 0.25),
        gnss_white_prior=0.5,
    )
    base.update(kw)
    return _params(**base)


#: The camera modes as the settings have them (service/settings.py).
SHIFT_MODES = dict(
    camera_modes=("locked", "left", "right"),
    camera_mode_prior=(0.98, 0.01, 0.01),
    camera_mode_tau_s=3.0,
)


def _camera_params(**kw) -> LaneModelParams:
    """The offset state and the camera's persistent error in the state."""
    base = dict(
        camera_modes=("locked", "flat", "left", "right"),
        camera_mode_prior=(0.7, 0.1, 0.1, 0.1),
        camera_mode_tau_s=10.0,
    )
    base.update(kw)
    return _offset_params(**base)


def _random_chain(rng: np.random.Generator, sizes: list[int], s: int, b: int, modes: int = 1):
    """Random emissions ``(modes * s, b, n)`` and transitions; ``modes > 1`` gives the
    first axis a random camera-mode transition (mode-major: ``(C, G)``)."""
    emit = [np.log(rng.uniform(0.01, 1.0, (modes * s, b, n))) for n in sizes]
    trans = []
    for na, nb in itertools.pairwise(sizes):
        m = rng.uniform(0.01, 1.0, (na, nb))
        o = rng.uniform(0.01, 1.0, (b, b))
        c = rng.uniform(0.01, 1.0, (modes, modes)) if modes > 1 else np.ones((1, 1))
        trans.append(
            StepTransition(
                np.log(m / m.sum(axis=1, keepdims=True)),
                np.log(o / o.sum(axis=1, keepdims=True)),
                np.log(c / c.sum(axis=1, keepdims=True)),
            )
        )
    init = rng.uniform(0.1, 1.0, (modes * s, b, sizes[0]))
    return emit, trans, np.log(init / init.sum())


def _paths(sizes, s, b, modes: int = 1):
    """Every joint path: the receiver hypothesis fixed, camera mode, offset cell and lane
    free per step (state index ``c * s + g``)."""
    for g in range(s):
        per_step = [list(itertools.product(range(modes), range(b), range(n))) for n in sizes]
        for p in itertools.product(*per_step):
            yield tuple((c * s + g, z, j) for c, z, j in p)


def _joint(path, emit, trans, init, s: int = 1) -> float:
    v = init[path[0]] + emit[0][path[0]]
    for t in range(1, len(path)):
        (s0, z0, i0), (s1, z1, i1) = path[t - 1], path[t]
        tr = trans[t - 1]
        mode = tr.mode[s0 // s, s1 // s] if tr.mode.shape[0] > 1 else 0.0
        v += tr.lane[i0, i1] + tr.offset[z0, z1] + mode + emit[t][path[t]]
    return v


@pytest.mark.parametrize("seed", range(6))
def test_viterbi__matches_brute_force_over_the_joint(seed: int) -> None:
    rng = np.random.default_rng(seed)
    sizes = [int(x) for x in rng.integers(1, 3, size=4)]
    s, b = int(rng.integers(1, 3)), int(rng.integers(1, 4))
    modes = 1 if seed < 3 else 2  # with the camera mode in the state
    emit, trans, init = _random_chain(rng, sizes, s, b, modes)
    paths = list(_paths(sizes, s, b, modes))
    scores = [_joint(p, emit, trans, init, s) for p in paths]
    best = paths[int(np.argmax(scores))]
    path, logp = viterbi(emit, trans, init)
    assert tuple(path.tolist()) == tuple(j for _, _, j in best)
    assert logp == pytest.approx(max(scores), abs=1e-9)


@pytest.mark.parametrize("seed", range(6))
def test_forward_backward__matches_brute_force_over_the_joint(seed: int) -> None:
    rng = np.random.default_rng(100 + seed)
    sizes = [int(x) for x in rng.integers(1, 3, size=4)]
    s, b = int(rng.integers(1, 3)), int(rng.integers(1, 4))
    modes = 1 if seed < 3 else 3 - seed % 2  # with the camera mode in the state
    emit, trans, init = _random_chain(rng, sizes, s, b, modes)
    marg = [np.zeros((modes * s, b, n)) for n in sizes]
    total = 0.0
    for p in _paths(sizes, s, b, modes):
        w = math.exp(_joint(p, emit, trans, init, s))
        total += w
        for t, cell in enumerate(p):
            marg[t][cell] += w
    post, log_z, filt = forward_backward(emit, trans, init)
    assert log_z == pytest.approx(math.log(total), abs=1e-9)
    for got, want in zip(post, marg, strict=True):
        np.testing.assert_allclose(got, want / total, atol=1e-12)
    np.testing.assert_allclose(filt[-1], post[-1], atol=1e-12)


def test_forward_backward__two_state_closed_form() -> None:
    # two steps, symmetric flip probability q, emissions e0=(a, 1-a), e1=(b, 1-b), uniform init:
    # P(s0=0 | obs) = a (b(1-q) + (1-b) q) / Z
    a, b, q = 0.8, 0.3, 0.1
    emit = [np.log([a, 1 - a]).reshape(1, 1, 2), np.log([b, 1 - b]).reshape(1, 1, 2)]
    trans = [StepTransition(np.log([[1 - q, q], [q, 1 - q]]), np.zeros((1, 1)))]
    init = np.log(np.full((1, 1, 2), 0.5))
    post, _, _ = forward_backward(emit, trans, init)
    num0 = a * (b * (1 - q) + (1 - b) * q)
    num1 = (1 - a) * (b * q + (1 - b) * (1 - q))
    assert post[0][0, 0, 0] == pytest.approx(num0 / (num0 + num1), abs=1e-12)
    # and Viterbi keeps state 0 through: 0.8*0.9*0.3=0.216 > others (0.8*0.1*0.7=0.056, ...)
    path, _ = viterbi(emit, trans, init)
    assert path.tolist() == [0, 0]


def test_viterbi__long_chain_does_not_underflow() -> None:
    n = 3000
    emit = [np.log(np.tile([0.9, 0.1], (2, 3, 1)))] * n
    off = np.log(np.full((3, 3), 1 / 3))
    trans = [StepTransition(np.log([[0.99, 0.01], [0.01, 0.99]]), off)] * (n - 1)
    init = np.log(np.full((2, 3, 2), 1 / 12))
    path, logp = viterbi(emit, trans, init)
    post, log_z, _ = forward_backward(emit, trans, init)
    assert np.all(path == 0)
    assert np.isfinite(logp) and np.isfinite(log_z) and logp < -100
    assert all(abs(p.sum() - 1) < 1e-9 for p in post)


def test_chain__rejects_mismatched_shapes() -> None:
    e2, e3 = np.zeros((1, 1, 2)), np.zeros((1, 1, 3))
    init = np.zeros((1, 1, 2))
    with pytest.raises(ValueError, match="shape"):
        viterbi([e2, e3], [StepTransition(np.zeros((2, 2)), np.zeros((1, 1)))], init)
    with pytest.raises(ValueError, match="transitions"):
        forward_backward([e2], [StepTransition(np.zeros((2, 2)), np.zeros((1, 1)))], init)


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
    ll = gnss_log_likelihood([3.5, 3.5, 3.5], 0, -1.75, acc, p)[0, 0]  # fix on the 0|1 line
    s = acc / RADIUS68_PER_SIGMA
    d = np.array([-1.75, 1.75, 5.25])
    want = 0.9 * np.exp(-0.5 * (d / s) ** 2) / (math.sqrt(2 * math.pi) * s) + 0.1 / 10.5
    np.testing.assert_allclose(np.exp(ll), want, rtol=1e-12)
    assert ll[0] == pytest.approx(ll[1])


def test_gnss_log_likelihood__floor_for_overconfident_receivers() -> None:
    p = _params(gnss_sigma_floor_m=1.0)
    a = gnss_log_likelihood([3.5, 3.5], 0, -1.0, 0.01, p)  # claims 1 cm
    b = gnss_log_likelihood([3.5, 3.5], 0, -1.0, RADIUS68_PER_SIGMA * 1.0, p)  # sigma 1 m
    assert a.shape == (1, 1, 2)
    np.testing.assert_allclose(a, b)


def test_log_emission__camera_and_gnss_multiply() -> None:
    p = _params(camera_floor=0.0)
    lanes = [_Lane("a"), _Lane("b"), _Lane("c")]
    cam = (0.05, 0.05, 0.9)  # the frame says lane 2
    e = log_emission(_obs(lanes, cam=cam, nearest=0, offset=0.0, acc=1.5), p)
    g = gnss_log_likelihood([3.5] * 3, 0, 0.0, 1.5, p)
    np.testing.assert_allclose(e, np.log(np.array(cam))[None, None, :] + g)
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


def test_max_lane_changes__capped_by_the_lanes_not_by_the_gap() -> None:
    p = _params()
    years = 50 * 365 * 86400.0  # a fix of 1970 before one of now
    assert max_lane_changes(years, None, p, lane_limit=5) == 5
    assert max_lane_changes(years, 30.0, p, lane_limit=3) == 3
    assert max_lane_changes(math.inf, None, p, lane_limit=2) == 2
    assert max_lane_changes(3.0, None, p, lane_limit=9) == 2  # the time bound when smaller


def test_lane_transition__decades_between_fixes_stay_small_under_a_memory_cap() -> None:
    """Regression (issue 21): a gap of decades made the transition allocate arrays the
    length of the gap (21 GB). Run under a 1.5 GB address-space cap in a subprocess."""
    code = textwrap.dedent(
        """
        import resource, sys
        resource.setrlimit(resource.RLIMIT_AS, (1_500_000_000, 1_500_000_000))
        sys.path.insert(0, sys.argv[1])
        from tests.mapmatch.test_lanemodel import _Lane, _obs, _offset_params, _succ
        from mapmatch.lanemodel import LaneModel
        lanes = (_Lane("a"), _Lane("b"), _Lane("c"))
        model = LaneModel(_offset_params(), _succ(lanes))
        steps = [_obs(lanes, 0.0), _obs(lanes, 1.7e9), _obs(lanes, 1.7e9 + 1)]
        dec = model.decode(steps)
        post = model.step(None, None, None, steps[0])
        post = model.step(post, steps[0].lane_ids, 0.0, steps[1])
        print("ok", len(dec.path), post.shape)
        """
    )
    root = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    out = subprocess.run(
        [sys.executable, "-c", code, root], capture_output=True, text=True, timeout=120
    )
    assert out.returncode == 0, out.stderr[-2000:]
    assert out.stdout.startswith("ok 3")


def test_offset_transition__stationary_identity_and_turns() -> None:
    p = _offset_params()
    prior = np.exp(offset_log_prior(p))
    for dt in (0.1, 1.0, 10.0, 1e6):
        t = np.exp(offset_log_transition(dt, 0.0, p))
        np.testing.assert_allclose(t.sum(axis=1), 1.0, atol=1e-12)
        np.testing.assert_allclose(prior @ t, prior, atol=0.01)  # the prior is stationary
    np.testing.assert_allclose(np.exp(offset_log_transition(0.0, 0.0, p)), np.eye(15), atol=1e-9)
    # a slow drift: after 0.1 s at tau 30 s the offset mostly keeps its cell, but can move
    t = np.exp(offset_log_transition(0.1, 0.0, p))
    assert 0.9 < t[7, 7] < 0.999 and t[7, 8] > 1e-4
    # a U-turn: the lateral offset changes sign; a quarter turn forgets it
    flip = np.exp(offset_log_transition(0.0, 180.0, p))
    assert int(np.argmax(flip[2])) == 12
    np.testing.assert_allclose(np.exp(offset_log_transition(0.0, 90.0, p))[2], prior, atol=1e-9)


def test_gnss_log_likelihood__offset_summed_out_is_the_whole_error() -> None:
    """Summed over its prior, the offset gives back a Gaussian of the whole sigma (to
    the grid's resolution): the offset splits the error, it does not add to it."""
    p = _offset_params(gnss_outlier_share=0.0, gnss_offset_cells=61, gnss_offset_span=5.0)
    acc = 3.0
    ll = gnss_log_likelihood([3.5, 3.5, 3.5], 0, -1.0, acc, p)  # (6, 61, 3)
    one_scale = ll[1]  # scale 1 with the offset
    mixed = np.exp(offset_log_prior(p)) @ np.exp(one_scale)  # (3,)
    s = acc / RADIUS68_PER_SIGMA
    d = np.array([-1.0, 2.5, 6.0])
    want = np.exp(-0.5 * (d / s) ** 2) / (math.sqrt(2 * math.pi) * s)
    np.testing.assert_allclose(mixed, want, rtol=0.02)
    assert ll.shape == (len(error_hypotheses(p)), 61, 3)


@pytest.mark.parametrize("params", [_offset_params(), _camera_params()], ids=["v2", "camera"])
def test_lane_model__online_steps_equal_offline_filter(params) -> None:
    rng = np.random.default_rng(3)
    a = (_Lane("a0", successors=("b1",)), _Lane("a1", successors=("b2",)))
    b = (_Lane("b0"), _Lane("b1"), _Lane("b2", can_change_left=False))
    c = (_Lane("c0", width_m=3.0), _Lane("c1", width_m=3.8))  # not linked to b
    model = LaneModel(params, _succ(a + b + c))
    steps = []
    for k in range(16):
        lanes = a if k < 5 else b if k < 12 else c
        cam = rng.dirichlet(np.ones(len(lanes)))
        steps.append(
            replace(
                _obs(lanes, 0.7 * k, tuple(cam), int(rng.integers(len(lanes))), rng.normal(), 2.0),
                heading_deg=10.0 * k,
            )
        )
    dec = model.decode(steps)
    prior = None
    for k, o in enumerate(steps):
        prev = steps[k - 1] if k else None
        prior = model.step(
            prior,
            None if prev is None else prev.lane_ids,
            None if prev is None else prev.t_s,
            o,
            prior_heading_deg=None if prev is None else prev.heading_deg,
        )
        marginal = prior.sum(axis=(0, 1))
        np.testing.assert_allclose(marginal, dec.filtered[k], rtol=1e-10, atol=1e-13)
    np.testing.assert_allclose(dec.smoothed[-1], dec.filtered[-1], rtol=1e-10)


def test_forward_step__no_prior_is_the_initial_state_times_emission() -> None:
    p = _offset_params()
    e = np.log(np.random.default_rng(0).uniform(0.1, 1.0, (len(error_hypotheses(p)), 15, 3)))
    init = initial_log_state(p, 3)
    post = forward_step(None, e, None, init)
    want = np.exp(init + e)
    np.testing.assert_allclose(post, want / want.sum())


def test_lane_model__without_offset_is_the_independent_fix_hmm() -> None:
    """One cell and one scale: the joint model is the lane HMM it replaced (checked
    against the plain independent-fix forward-backward written out here)."""
    rng = np.random.default_rng(5)
    lanes = (_Lane("a"), _Lane("b"), _Lane("c"))
    p = _params(jump=1e-4, gnss_outlier_share=0.02)
    model = LaneModel(p, _succ(lanes))
    steps = [_obs(lanes, 1.0 * k, None, 1, rng.normal(0, 1.5), 2.5) for k in range(20)]
    dec = model.decode(steps)
    e = [log_emission(o, p)[0, 0] for o in steps]
    t = [
        np.exp(log_transition(x.lane_ids, y, 1.0, _succ(lanes), p))
        for x, y in itertools.pairwise(steps)
    ]
    alpha = [np.exp(e[0]) / 3]
    for k in range(1, 20):
        alpha.append((alpha[-1] @ t[k - 1]) * np.exp(e[k]))
    for k in range(20):
        np.testing.assert_allclose(dec.filtered[k], alpha[k] / alpha[k].sum(), rtol=1e-9)


def _widening_road(offset_m: float, n_single: int, n_double: int):
    """A one-lane road that widens into two lanes (its lane continues as the right one,
    a new lane opens on the left), lanes 2.8 m wide; the vehicle stays in its lane and
    every fix lies ``offset_m`` left of it (a constant GNSS offset), 1 Hz."""
    one = (
        _Lane("s", width_m=2.8, can_change_left=False, can_change_right=False, successors=("r",)),
    )
    two = (_Lane("l", width_m=2.8), _Lane("r", width_m=2.8))
    jitter = np.random.default_rng(0).normal(0.0, 0.2, n_single + n_double)
    steps = []
    for k in range(n_single + n_double):
        if k < n_single:
            steps.append(_obs(one, float(k), None, 0, offset_m + jitter[k], 2.5))
        else:  # offset 1.5 m left of the right lane's centre: 0.1 m into the left lane
            d = offset_m + jitter[k] - 2.8
            steps.append(_obs(two, float(k), None, 0, d, 2.5))
    return one + two, steps


def test_lane_model__constant_offset_is_learnt_not_counted_thirty_times() -> None:
    """A constant 1.5 m offset: the independent-fix model takes thirty fixes 0.1 m over
    the line as thirty votes for the left lane and moves there; the offset model learns
    the offset on the one-lane stretch and keeps the vehicle in its lane."""
    lanes, steps = _widening_road(1.5, 15, 30)
    succ = _succ(lanes)
    old = LaneModel(_params(jump=1e-4, camera_floor=1e-3, gnss_outlier_share=0.02), succ).decode(
        steps
    )
    new = LaneModel(_offset_params(), succ).decode(steps)
    truth = [0] * 15 + [1] * 30  # the right lane of the two-lane road
    wrong_old = sum(int(a != b) for a, b in zip(old.path, truth, strict=True))
    wrong_new = sum(int(a != b) for a, b in zip(new.path, truth, strict=True))
    assert wrong_old >= 20  # it follows the offset into the left lane
    assert wrong_new == 0
    assert new.offset_m[20] == pytest.approx(1.5, abs=0.5)  # and it knows the offset


def test_lane_model__optimistic_accuracy_does_not_flip_lanes() -> None:
    """A receiver that states half its true error (white, sigma 1.6 m, says 0.8 m) on a
    two-lane road: the independent-fix model believes every stray fix and flips lanes;
    the scale hypotheses learn that the receiver is optimistic."""
    lanes = (_Lane("l"), _Lane("r"))
    rng = np.random.default_rng(11)
    true_sigma = 1.6
    stated = RADIUS68_PER_SIGMA * true_sigma / 2
    steps = [
        _obs(lanes, float(k), None, 1, float(rng.normal(0.0, true_sigma)), stated)
        for k in range(120)
    ]
    succ = _succ(lanes)
    old = LaneModel(_params(jump=1e-4, camera_floor=1e-3, gnss_outlier_share=0.02), succ).decode(
        steps
    )
    new = LaneModel(_offset_params(), succ).decode(steps)
    acc_old = np.mean([int(j == 1) for j in old.path])
    acc_new = np.mean([int(j == 1) for j in new.path])
    assert acc_new >= 0.95 and acc_new >= acc_old + 0.05, (acc_old, acc_new)


def test_params__reject_out_of_range() -> None:
    with pytest.raises(ValueError, match="jump"):
        _params(jump=1.0)
    with pytest.raises(ValueError, match="lane_change_tau_s"):
        _params(lane_change_tau_s=0.0)
    with pytest.raises(ValueError, match="gnss_offset_cells"):
        _params(gnss_offset_cells=4)
    with pytest.raises(ValueError, match="gnss_scale_prior"):
        _params(gnss_scale_factors=(1.0, 2.0), gnss_scale_prior=(1.0,))


def test_camera_mode_terms__shifted_and_flat_values() -> None:
    f = [0.1, 0.2, 0.7]
    locked, flat, left, right = camera_mode_terms(f, ("locked", "flat", "left", "right"))
    mean = 1.0 / 3.0
    assert locked == f
    np.testing.assert_allclose(flat, [mean] * 3)
    # "left": the camera names the lane left of the true one (lane j reads f[j - 1])
    np.testing.assert_allclose(left, [mean, 0.1, 0.2])
    np.testing.assert_allclose(right, [0.2, 0.7, mean])


def test_camera_mode_transition__stays_then_forgets() -> None:
    p = _camera_params()
    pi = np.array(p.camera_mode_prior) / sum(p.camera_mode_prior)
    np.testing.assert_allclose(np.exp(camera_mode_log_transition(0.0, p)), np.eye(4), atol=1e-12)
    far = np.exp(camera_mode_log_transition(1e6, p))
    np.testing.assert_allclose(far, np.tile(pi, (4, 1)), atol=1e-12)
    one = np.exp(camera_mode_log_transition(10.0, p))
    np.testing.assert_allclose(one.sum(axis=1), 1.0)
    a = math.exp(-1.0)  # dt = tau
    assert one[0, 0] == pytest.approx(a + (1 - a) * pi[0], abs=1e-4)
    assert pi @ one == pytest.approx(pi, abs=1e-4)  # stationary
    assert camera_mode_log_transition(1.0, _offset_params()).shape == (1, 1)


def test_lane_model__camera_modes_without_frames_change_no_posterior() -> None:
    """Without a frame the camera mode keeps its prior at every step: the decode (which
    sums it out first) equals the full joint recursion and the one-mode model."""
    rng = np.random.default_rng(4)
    lanes = (_Lane("a"), _Lane("b"), _Lane("c"))
    steps = [_obs(lanes, 0.5 * k, None, 1, float(rng.normal(0, 1.5)), 2.5) for k in range(40)]
    with_modes = LaneModel(_camera_params(), _succ(lanes))
    full = with_modes._decode(steps)  # the recursion over every camera mode
    for dec in (with_modes.decode(steps), LaneModel(_offset_params(), _succ(lanes)).decode(steps)):
        assert dec.path == full.path
        for x, y in zip(dec.smoothed, full.smoothed, strict=True):
            np.testing.assert_allclose(x, y, rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(dec.offset_m, full.offset_m, rtol=1e-9, atol=1e-12)
        assert dec.log_evidence == pytest.approx(full.log_evidence, rel=1e-12)


def test_params__reject_bad_camera_modes() -> None:
    with pytest.raises(ValueError, match="camera_modes"):
        _params(camera_modes=("flat",), camera_mode_prior=(1.0,))
    with pytest.raises(ValueError, match="camera_modes"):
        _params(camera_modes=("locked", "sideways"), camera_mode_prior=(1.0, 1.0))
    with pytest.raises(ValueError, match="camera_modes"):
        _params(camera_modes=("locked", "locked"), camera_mode_prior=(1.0, 1.0))
    with pytest.raises(ValueError, match="camera_mode_prior"):
        _params(camera_modes=("locked", "flat"), camera_mode_prior=(1.0,))
    with pytest.raises(ValueError, match="camera_mode_prior"):
        _params(camera_modes=("locked", "flat"), camera_mode_prior=(1.0, 0.0))
    with pytest.raises(ValueError, match="camera_mode_tau_s"):
        _params(camera_mode_tau_s=0.0)


def _camera_one_lane_off(gnss_offset_m: float, seed: int):
    """Three lanes 3.5 m wide, the vehicle in the middle one for 60 s at 2 Hz; every frame's
    camera names the right lane with confidence 0.95 (one lane off, all drive long); the
    fixes are right, white noise of sigma 1.5 m (stated correctly) about the true lane
    plus ``gnss_offset_m``."""
    lanes = (_Lane("a"), _Lane("b"), _Lane("c"))
    rng = np.random.default_rng(seed)
    sigma = 1.5
    steps = [
        _obs(
            lanes,
            0.5 * k,
            (0.01, 0.04, 0.95),
            1,
            gnss_offset_m + float(rng.normal(0.0, sigma)),
            RADIUS68_PER_SIGMA * sigma,
        )
        for k in range(120)
    ]
    return lanes, steps


@pytest.mark.parametrize("gnss_offset_m", [0.0, 1.0])
def test_lane_model__camera_one_lane_off_is_learnt_not_counted_every_frame(gnss_offset_m) -> None:
    """The camera is consistently one lane off and the GNSS is right. Without the camera
    mode the offset state takes the fixes' lasting disagreement as one piece of evidence
    and the 120 frames as 120, and follows the camera; with it the camera's lasting error
    is one piece of evidence too, and the model follows the fixes to the true lane (and
    knows the camera is off)."""
    lanes, steps = _camera_one_lane_off(gnss_offset_m, seed=int(10 * gnss_offset_m))
    succ = _succ(lanes)
    v2 = LaneModel(_offset_params(), succ).decode(steps)
    with_mode = LaneModel(_camera_params(**SHIFT_MODES), succ).decode(steps)
    right_v2 = np.mean([j == 1 for j in v2.path])
    right_mode = np.mean([j == 1 for j in with_mode.path])
    assert right_v2 <= 0.1, right_v2  # it follows the camera into the right-hand lane
    assert right_mode >= 0.95, right_mode


def _junction():
    """An approach road A (lanes A0, A1) at a junction: straight on through the two
    connectors Y0, Y1 into road R (R0, R1); a right turn from A1 through the one-lane
    connector X into road P. Returns the lanes of A, Y, X, R and the predecessor lookup."""
    a = (_Lane("A0", successors=("Y0",)), _Lane("A1", successors=("Y1", "X")))
    y = (_Lane("Y0", successors=("R0",)), _Lane("Y1", successors=("R1",)))
    x = (_Lane("X", successors=("P0",)),)
    r = (_Lane("R0"), _Lane("R1"))
    preds: dict[str, list[str]] = {}
    for lane in a + y + x + r:
        for s in lane.successors:
            preds.setdefault(s, []).append(lane.id)
    return a, y, x, r, lambda lane: tuple(preds.get(lane, ()))


def test_lane_model__fix_on_another_turns_connector_links_through_its_siblings() -> None:
    """The vehicle goes straight on from A1 into R1; one fix in the junction is matched
    onto the right turn's connector X, whose successors never reach R. Through X's
    siblings (the other successors of its predecessor A1) the lane model still knows
    the next fixes are on R1; without the predecessors it starts the lane afresh."""
    a, y, x, r, preds = _junction()
    succ = _succ(a + y + x + r)
    p = _params(jump=1e-4)
    plain = LaneModel(p, succ)
    model = LaneModel(p, succ, preds)
    on_r = _obs(r, 1.0, speed=10.0)
    assert not plain.linked(("X",), on_r) and model.linked(("X",), on_r)
    assert plain.shift(_obs(x), on_r, 0, 1) is None and model.shift(_obs(x), on_r, 0, 1) == 0
    np.testing.assert_allclose(np.exp(plain.transition(("X",), on_r, 1.0).lane), 0.5)
    assert np.exp(model.transition(("X",), on_r, 1.0).lane)[0, 1] > 0.9
    # a sibling that is itself the next carriageway links at once (X, then Y)
    assert model.linked(("X",), _obs(y, 1.0)) and not plain.linked(("X",), _obs(y, 1.0))
    # where successors link, siblings are not asked: A1 reaches R1 through Y1
    np.testing.assert_array_equal(
        model.transition(("A0", "A1"), on_r, 3.0).lane,
        plain.transition(("A0", "A1"), on_r, 3.0).lane,
    )
    # the drive: sure of A1, then the fix on X, then fixes on R's lane line (no evidence)
    steps = [_obs(a, float(t), None, 1, 0.0, 1.0, 10.0) for t in range(5)]
    steps.append(_obs(x, 5.0, None, 0, 0.0, 3.0, 10.0))
    steps += [_obs(r, float(t), None, 0, -1.75, 3.0, 10.0) for t in range(6, 10)]
    assert model.decode(steps).path[6:] == (1, 1, 1, 1)
    assert plain.decode(steps).path[6:] != (1, 1, 1, 1)


def test_lane_model__siblings_fanning_over_several_lanes_link_nothing() -> None:
    """A one-lane road B0 turns into every lane of road R (connectors F0, F1) and right
    into P (connector X). A fix on X, then fixes on R: X's siblings reach both lanes of
    R, so they say nothing of which one; the lane starts afresh as without siblings
    (picking the nearest by position would always favour R0)."""
    b = (_Lane("B0", successors=("F0", "F1", "X")),)
    fan = (_Lane("F0", successors=("R0",)), _Lane("F1", successors=("R1",)))
    x = (_Lane("X", successors=("P0",)),)
    r = (_Lane("R0"), _Lane("R1"))
    preds = {"F0": ("B0",), "F1": ("B0",), "X": ("B0",), "R0": ("F0",), "R1": ("F1",)}
    model = LaneModel(_params(jump=1e-4), _succ(b + fan + x + r), lambda k: preds.get(k, ()))
    on_r = _obs(r, 1.0, speed=10.0)
    assert not model.linked(("X",), on_r)
    np.testing.assert_allclose(np.exp(model.transition(("X",), on_r, 1.0).lane), 0.5)
