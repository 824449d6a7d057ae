"""The lane model's fast path (batched emissions, cached transitions, the recursions
without per-step rebuilding) gives the answers of the straightforward one
(``reference_lanemodel``), on code-built chains and on drives over real maps, with and
without the GNSS offset state; and the answers of the module as it was at ``e96da97``
(``reference_lanemodel_e96da97``, verbatim), before issue 24's decode-time work
restructured the Viterbi pass and the forward-backward."""

from __future__ import annotations

import dataclasses
from dataclasses import replace

import numpy as np
import pytest

from mapmatch import GnssFix, HDMap
from mapmatch.demo_map import demo_map_path
from mapmatch.lanemodel import (
    LaneModel,
    LaneObservation,
    StepTransition,
    log_emission,
    log_emissions,
    viterbi,
)
from tests.mapmatch import reference_lanemodel as ref
from tests.mapmatch import reference_lanemodel_e96da97 as before
from tests.mapmatch.conftest import SHARED, need
from tests.mapmatch.test_lanemodel import (
    _camera_params,
    _Lane,
    _obs,
    _offset_params,
    _params,
    _succ,
)

TOWN04 = SHARED / "data" / "maps" / "opendrive" / "carla" / "Town04.xodr"


def _settings():
    from service.settings import default_lane_model_params

    return default_lane_model_params()


def _v1():
    """Every fix and frame independent (lane model v1)."""
    from service.batch.autolabel import LANE_MODELS

    return LANE_MODELS["independent"](_settings())


def _v2():
    """The bias state of issue 24 (``docs/BENCHMARKS.md``, "Lane model v2: default")."""
    from service.batch.autolabel import LANE_MODELS

    return LANE_MODELS["offset"](_settings())


def assert_same_decode(got, want) -> None:
    assert got.path == want.path
    assert got.viterbi_path == want.viterbi_path
    for a, b in ((got.smoothed, want.smoothed), (got.filtered, want.filtered)):
        assert len(a) == len(b)
        for x, y in zip(a, b, strict=True):
            np.testing.assert_allclose(x, y, rtol=1e-9, atol=1e-12)
    assert got.log_evidence == pytest.approx(want.log_evidence, rel=1e-12, abs=1e-9)
    np.testing.assert_allclose(got.offset_m, want.offset_m, rtol=1e-9, atol=1e-12)


def _code_chain(rng, n_steps: int, camera_every: int):
    """Two carriageways linked through successors (a lane ends), then a third the graph
    does not link; a camera on some steps, a time step that repeats and one that does
    not, headings that turn."""
    a = (_Lane("a0", successors=("b1",)), _Lane("a1", successors=("b2",)))
    b = (_Lane("b0"), _Lane("b1"), _Lane("b2", can_change_left=False))
    c = (_Lane("c0", width_m=3.0), _Lane("c1", width_m=3.8))
    steps = []
    t = 0.0
    for k in range(n_steps):
        lanes = a if k < n_steps // 3 else b if k < 2 * n_steps // 3 else c
        cam = tuple(rng.dirichlet(np.ones(len(lanes)))) if k % camera_every == 0 else None
        t += 0.1 if k % 7 else float(rng.uniform(0.05, 3.0))
        o = _obs(lanes, t, cam, int(rng.integers(len(lanes))), float(rng.normal()), 2.0)
        steps.append(replace(o, heading_deg=float(5.0 * k % 360.0)))
    return a + b + c, steps


@pytest.mark.parametrize("params", [_params(), _params(jump=1e-4, camera_floor=1e-3), _offset_params(), _camera_params()], ids=["v1-bare", "v1", "v2", "camera"])  # fmt: skip
def test_decode__equals_the_reference_on_code_built_chains(params) -> None:
    rng = np.random.default_rng(5)
    lanes, steps = _code_chain(rng, 60, camera_every=3)
    model = LaneModel(params, _succ(lanes))
    assert_same_decode(model.decode(steps), ref.decode(model, steps))
    # a second decode through the filled caches answers the same again
    assert_same_decode(model.decode(steps), ref.decode(model, steps))


def _framed(steps, rng):
    """``steps`` with a camera likelihood at every step (the camera modes are not summed
    out)."""
    return [
        replace(o, camera_likelihood=tuple(rng.dirichlet(np.ones(len(o.lanes))))) for o in steps
    ]


def _before(model: LaneModel):
    return before.LaneModel(model.params, model._successors_of)


@pytest.mark.parametrize("params", [_params(jump=1e-4, camera_floor=1e-3), _offset_params(), _camera_params()], ids=["v1", "v2", "camera"])  # fmt: skip
def test_decode__equals_the_e96da97_code_on_code_built_chains(params) -> None:
    rng = np.random.default_rng(11)
    lanes, steps = _code_chain(rng, 90, camera_every=4)
    model = LaneModel(params, _succ(lanes))
    for chain in (steps, _framed(steps, rng), [replace(o, camera_likelihood=None) for o in steps]):
        assert_same_decode(model.decode(chain), _before(model).decode(chain))


@pytest.mark.parametrize("modes", [1, 3])
def test_viterbi__breaks_ties_as_the_e96da97_code(modes) -> None:
    """Equal emissions and transitions with repeated values: every state ties somewhere,
    and the traceback that recomputes the arguments must pick the first of them, as
    keeping every ``argmax`` did."""
    from tests.mapmatch.test_lanemodel import _random_chain

    rng = np.random.default_rng(6)
    sizes = [2, 3, 3, 1, 2, 4, 3]
    emit, trans, init = _random_chain(rng, sizes, s=2, b=5, modes=modes)
    for rounded in (False, True):
        if rounded:  # few distinct values: ties in every maximum
            emit = [np.round(e, 1) for e in emit]
            trans = [
                before.StepTransition(
                    np.round(t.lane, 1), np.round(t.offset, 1), np.round(t.mode, 1)
                )
                for t in trans
            ]
            init = np.zeros_like(init)
        flat = [np.zeros_like(e) for e in emit]
        for chain in (emit, flat):
            tr = [StepTransition(t.lane, t.offset, t.mode) for t in trans]
            path, best = viterbi(chain, tr, init)
            want, want_best = before.viterbi(chain, trans, init)
            assert path.tolist() == want.tolist()
            assert best == want_best


@pytest.mark.parametrize("params", [_params(jump=1e-4, camera_floor=1e-3), _offset_params(), _camera_params()], ids=["v1", "v2", "camera"])  # fmt: skip
def test_step__equals_the_reference_forward_step(params) -> None:
    rng = np.random.default_rng(8)
    lanes, steps = _code_chain(rng, 30, camera_every=2)
    model = LaneModel(params, _succ(lanes))
    prior = want = None
    for k, o in enumerate(steps):
        prev = steps[k - 1] if k else None
        got = model.step(
            prior,
            None if prev is None else prev.lane_ids,
            None if prev is None else prev.t_s,
            o,
            prior_heading_deg=None if prev is None else prev.heading_deg,
        )
        if prev is None:
            want = ref.forward_step(None, ref.log_emission(o, params), None, model.initial(o))
        else:
            dt = max(0.0, o.t_s - prev.t_s)
            tr = ref.transition(model, prev.lane_ids, o, dt, ref.turn_deg(prev, o))
            want = ref.forward_step(want, ref.log_emission(o, params), tr)
        np.testing.assert_allclose(got, want, rtol=1e-9, atol=1e-14)
        prior = got


def test_log_emissions__each_step_as_alone_and_as_the_reference() -> None:
    rng = np.random.default_rng(2)
    for params in (
        _params(jump=1e-4, camera_floor=1e-3, gnss_outlier_share=0.02),
        _offset_params(),
        _camera_params(),
    ):
        _, steps = _code_chain(rng, 40, camera_every=2)
        batch = log_emissions(steps, params)
        for o, e in zip(steps, batch, strict=True):
            assert np.array_equal(e, log_emission(o, params))
            np.testing.assert_allclose(e, ref.log_emission(o, params), rtol=1e-13, atol=1e-13)


def test_log_emissions__refuses_a_bad_camera_likelihood_like_the_reference() -> None:
    p = _params()
    lanes = (_Lane("a"), _Lane("b"))
    for bad in ((0.5, float("nan")), (-0.1, 1.0), (0.0, 0.0), (1.0, float("inf"))):
        o = _obs(lanes, 0.0, bad, 0, 0.0, 2.0)
        with pytest.raises(ValueError, match="camera likelihood must be 2 finite"):
            log_emission(o, p)
        with pytest.raises(ValueError, match="camera likelihood must be 2 finite"):
            ref.log_emission(o, p)


def test_transition__cached_arrays_are_the_computed_ones_and_read_only() -> None:
    p = _camera_params()
    a = (_Lane("a0", successors=("b1",)), _Lane("a1", successors=("b2",)))
    b = (_Lane("b0"), _Lane("b1"), _Lane("b2", can_change_left=False))
    model = LaneModel(p, _succ(a + b))
    o = _obs(b, 1.0, None, 0, 0.0, 2.0)
    first = model.transition(("a0", "a1"), o, 0.1, 3.0)
    again = model.transition(("a0", "a1"), o, 0.1, 3.0)
    assert again is first
    lane, offset, mode = ref.transition(model, ("a0", "a1"), o, 0.1, 3.0)
    assert np.array_equal(first.lane, lane) and np.array_equal(first.offset, offset)
    assert np.array_equal(first.mode, mode) and first.mode.shape == (4, 4)
    assert not first.lane.flags.writeable and not first.lane_p.flags.writeable
    assert not first.mode_p.flags.writeable
    # another time step is another mode transition
    assert not np.array_equal(model.transition(("a0", "a1"), o, 0.7, 3.0).mode, first.mode)
    # what the key leaves out must not matter; what it holds must
    blocked = replace(o, lanes=(b[0], dataclasses.replace(b[1], can_change_right=False), b[2]))
    other = model.transition(("a0", "a1"), blocked, 0.1, 3.0)
    assert not np.array_equal(other.lane, first.lane)
    assert np.array_equal(other.lane, ref.transition(model, ("a0", "a1"), blocked, 0.1, 3.0)[0])
    slow = model.transition(("a0", "a1"), replace(o, speed_mps=0.0), 0.1, 3.0)
    assert np.array_equal(slow.lane, ref.transition(model, ("a0", "a1"), replace(o, speed_mps=0.0), 0.1, 3.0)[0])  # fmt: skip


# ------------------------------------------------------------------ real maps


def _walk_fixes(hdmap: HDMap, rng, drives: int, steps: int) -> list[GnssFix]:
    """Fixes along lanes and their successors at 10 Hz, 1.2 m apart, with a drifting
    lateral error and white noise; drives laid end to end in time."""
    ids = hdmap.lane_ids
    out: list[GnssFix] = []
    t = 100.0
    for _ in range(drives):
        lane = ids[int(rng.integers(len(ids)))]
        pts: list[np.ndarray] = []
        while len(pts) < steps:
            c = hdmap.lane_geometry(lane).centerline_m
            s = np.r_[0.0, np.cumsum(np.hypot(*np.diff(c, axis=0).T))]
            st = np.arange(0.0, s[-1], 1.2)
            pts += [np.array([np.interp(v, s, c[:, 0]), np.interp(v, s, c[:, 1])]) for v in st]
            succ = hdmap.lane_info(lane).successors
            if not succ:
                break
            lane = succ[int(rng.integers(len(succ)))]
        bias = rng.normal(0.0, 1.0, 2)
        for k, p in enumerate(pts[:steps]):
            bias = 0.98 * bias + rng.normal(0.0, 0.2, 2)
            q = p + bias + rng.normal(0.0, 0.5, 2)
            nxt = pts[min(k + 1, len(pts) - 1)] - pts[max(k - 1, 0)]
            head = float(np.degrees(np.arctan2(nxt[0], nxt[1])) % 360.0)
            lat, lon = hdmap.to_wgs84(float(q[0]), float(q[1]))
            out.append(GnssFix(lat, lon, head, 2.5, t_s=t))
            t += 0.1
        t += 5.0
    return out


def _map_chain(hdmap: HDMap, seed: int):
    rng = np.random.default_rng(seed)
    fixes = _walk_fixes(hdmap, rng, drives=4, steps=80)
    matches = hdmap.match_batch(fixes)
    return [
        LaneObservation.from_match(m, f.accuracy_m, f.t_s)
        for f, m in zip(fixes, matches, strict=True)
        if m is not None
    ]


def _successors(hdmap: HDMap):
    from service.localize import successors_lookup

    return successors_lookup(hdmap)


@pytest.fixture(scope="module")
def demo_map() -> HDMap:
    return HDMap.load(demo_map_path())


@pytest.mark.parametrize("version", ["v1", "v2", "settings"])
def test_decode__equals_the_reference_on_demo_map_drives(demo_map, version) -> None:
    params = {"v1": _v1, "v2": _v2, "settings": _settings}[version]()
    steps = _map_chain(demo_map, 1)
    assert len(steps) > 250
    model = LaneModel(params, _successors(demo_map))
    assert_same_decode(model.decode(steps), ref.decode(model, steps))


@pytest.mark.parametrize("version", ["v1", "v2", "camera"])
def test_decode__equals_the_e96da97_code_on_demo_map_drives(demo_map, version) -> None:
    from service.batch.autolabel import LANE_MODELS

    params = {"v1": _v1, "v2": _v2, "camera": lambda: LANE_MODELS["camera"](_settings())}[version]()
    rng = np.random.default_rng(4)
    steps = _map_chain(demo_map, 4)
    model = LaneModel(params, _successors(demo_map))
    for chain in (steps, _framed(steps, rng)):
        assert_same_decode(model.decode(chain), _before(model).decode(chain))


@pytest.mark.parametrize("version", ["v1", "v2"])
def test_decode__equals_the_reference_on_mapping_example_drives(example_map, version) -> None:
    params = _v1() if version == "v1" else _v2()
    steps = _map_chain(example_map, 2)
    model = LaneModel(params, _successors(example_map))
    assert_same_decode(model.decode(steps), ref.decode(model, steps))


@pytest.mark.slow
def test_decode__equals_the_reference_on_town04_drives() -> None:
    hdmap = HDMap.load(need(TOWN04))
    model = LaneModel(_v1(), _successors(hdmap))
    steps = _map_chain(hdmap, 3)
    assert_same_decode(model.decode(steps), ref.decode(model, steps))


def test_settings__camera_modes_are_those_the_lane_model_tests_use() -> None:
    """The synthetic camera-one-lane-off test runs the camera modes of the opt-in
    ``camera`` lane model; the settings' default keeps the camera locked (v1)."""
    from service.batch.autolabel import LANE_MODELS
    from tests.mapmatch.test_lanemodel import SHIFT_MODES

    p = LANE_MODELS["camera"](_settings())
    assert {k: getattr(p, k) for k in SHIFT_MODES} == SHIFT_MODES
    assert _settings().camera_modes == ("locked",)
