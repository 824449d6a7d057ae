"""Batch matching and snapping through the segment grid (issue 22) answer exactly as the
code before it (``tests/mapmatch/reference_snapping.py``, a verbatim copy): the same
matches (carriageway, lanes, station, offset, likelihood: every float bit for bit), the
same reasons for the fixes left unmatched and the same snapped positions, on the bench's
drives (``lanenav bench map --mode snap``) and on random fixes over every radius level,
on the demo map and on real maps (skipped without ``../shared``)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

import mapmatch.hdmap as hdmap_mod
from mapmatch import GnssFix, HDMap
from mapmatch.demo_map import demo_map_path
from mapmatch.records import from_columns
from mapmatch.segment_grid import BASE_RADIUS_M
from mapmatch.segments import Projections, SegmentIndex
from mapmatch.types import RoadMatch, SnappedPosition
from service.commands.bench_map import _drive_fixes
from tests.mapmatch.conftest import SHARED, need
from tests.mapmatch.reference_snapping import ReferenceMatcher, ReferenceSegmentIndex

TOWN04 = SHARED / "data" / "maps" / "opendrive" / "carla" / "Town04.xodr"


def _assert_same(got: Projections, want) -> None:
    for name in ("fix", "lane", "dist_m", "station_m", "seg", "foot_m"):
        assert np.array_equal(getattr(got, name), getattr(want, name)), name


def _random_fixes(hdmap: HDMap, n: int, rng: np.random.Generator) -> list[GnssFix]:
    """Fixes near random lanes with accuracies over every grid level (radius 5.9 to 100 m),
    some without a heading, some with the opposite heading (the gate), some far off."""
    ids = hdmap.lane_ids
    x0, y0, x1, y1 = hdmap.bounds_m
    out = []
    for i in range(n):
        c = hdmap.lane_geometry(ids[int(rng.integers(len(ids)))]).centerline_m
        k = int(rng.integers(len(c)))
        if i % 7 == 3:
            x, y = c[k]  # on a vertex
        else:
            x, y = c[k] + rng.normal(0.0, 3.0, 2)
        if i % 11 == 5:
            x, y = rng.uniform(x0 - 150, x1 + 150), rng.uniform(y0 - 150, y1 + 150)
        d = c[min(k + 1, len(c) - 1)] - c[max(k - 1, 0)]
        h = float(np.degrees(np.arctan2(d[0], d[1])) + rng.normal(0.0, 10.0))
        if i % 9 == 4:
            h += 180.0
        acc = float(np.exp(rng.uniform(np.log(0.3), np.log(40.0))))
        lat, lon = hdmap.to_wgs84(float(x), float(y))
        out.append(GnssFix(lat, lon, heading_deg=None if i % 4 == 0 else h, accuracy_m=acc))
    return out


def _check_same(hdmap: HDMap, fixes: list[GnssFix]) -> None:
    ref = ReferenceMatcher(hdmap)
    got = hdmap.match_batch_with_reasons(fixes)
    want = ref.match_batch_with_reasons(fixes)
    assert got[1] == want[1]  # the reasons, None where matched
    assert got[0] == want[0]  # dataclass equality: every field, floats exactly
    good = [m for m in got[0] if m is not None]
    assert len(good) > 0.5 * len(fixes)
    # Snapped onto the lane holding the fix (the bench, `lanenav correct`) and onto every
    # other lane of the cross-section (some beyond the search radius).
    near = [m.nearest_lane_index for m in good]
    assert hdmap.snap_batch(good, near) == ref.snap_batch(good, near)
    every = [(m, k) for m in good for k in range(m.lane_count)]
    ms, ks = [m for m, _ in every], [k for _, k in every]
    assert hdmap.snap_batch(ms, ks) == ref.snap_batch(ms, ks)
    # one fix at a time too (batches of a few skip the pruning)
    for f, m in zip(fixes[:40], got[0][:40], strict=True):
        assert hdmap.match(f) == m
        if m is not None:
            k = m.lane_count - 1
            assert hdmap.snap(m, k) == ref.snap_batch([m], [k])[0]


def test_snap_fast__demo_map_bench_drives_as_before() -> None:
    hdmap = HDMap.load(demo_map_path())
    _check_same(hdmap, _drive_fixes(hdmap, 3000, seed=0))


def test_snap_fast__demo_map_random_fixes_as_before(monkeypatch) -> None:
    hdmap = HDMap.load(demo_map_path())
    fixes = _random_fixes(hdmap, 3000, np.random.default_rng(5))
    _check_same(hdmap, fixes)
    # batches cut anywhere (every level in one batch, one level per batch)
    for chunk in (97, 5):
        monkeypatch.setattr(hdmap_mod, "BATCH_CHUNK", chunk)
        _check_same(hdmap, fixes)


def test_snap_fast__mapping_example_as_before(example_map) -> None:
    _check_same(example_map, _drive_fixes(example_map, 2000, seed=1))
    _check_same(example_map, _random_fixes(example_map, 2000, np.random.default_rng(6)))


@pytest.mark.slow
def test_snap_fast__town04_as_before() -> None:
    hdmap = HDMap.load(need(TOWN04))
    _check_same(hdmap, _drive_fixes(hdmap, 4000, seed=2))
    _check_same(hdmap, _random_fixes(hdmap, 3000, np.random.default_rng(7)))


def _lines(rng: np.random.Generator) -> list[np.ndarray]:
    """Wiggly lanes of 1 to 400 segments, a closed loop (a point equally near every
    segment), a lane doubling back on itself (ties between far-apart chunks), a lane with
    zero-length segments and two lanes on top of each other."""
    lines = [
        np.cumsum(rng.normal(0.0, 1.5, (int(rng.integers(2, 400)), 2)), axis=0) for _ in range(30)
    ]
    ang = np.linspace(0.0, 2 * np.pi, 181)
    lines.append(np.column_stack([10 * np.cos(ang), 10 * np.sin(ang)]))
    out = np.column_stack([np.linspace(0, 60, 61), np.zeros(61)])
    lines.append(np.vstack([out, out[-2::-1] + [0.0, 2.0]]))
    lines.append(np.array([[0.0, 5.0], [3.0, 5.0], [3.0, 5.0], [3.0, 5.0], [6.0, 9.0]]))
    lines += [np.array([[-5.0, -5.0], [5.0, 5.0]])] * 2
    return lines


def test_segment_index__near_as_before_on_every_level() -> None:
    rng = np.random.default_rng(10)
    lines = _lines(rng)
    idx, ref = SegmentIndex(lines), ReferenceSegmentIndex(lines)
    n = 1500
    x, y = rng.uniform(-40, 60, n), rng.uniform(-40, 40, n)
    x[:30], y[:30] = 0.0, 0.0  # the loop's centre: every segment at 10 m
    y[30:60] = 1.0  # midway between the two runs of the doubled lane
    x[60:90], y[60:90] = lines[0][:30, 0], lines[0][:30, 1]  # on vertices
    r = np.exp(rng.uniform(np.log(0.5), np.log(120.0), n))  # levels 0 to 3
    r[:30] = 10.0  # exactly the distance of the loop
    got = idx.near(x, y, r)
    _assert_same(got, ref.near(x, y, r))
    assert len(got.fix) > 3 * n and len(np.unique(got.fix)) > 0.6 * n
    # one level alone (a batch of one radius), and radii right at a level's
    for radius in (3.0, BASE_RADIUS_M, BASE_RADIUS_M * 2):
        rr = np.full(n, radius)
        _assert_same(idx.near(x, y, rr), ref.near(x, y, rr))


def test_segment_index__onto_as_before_near_and_far() -> None:
    rng = np.random.default_rng(11)
    lines = _lines(rng)
    idx, ref = SegmentIndex(lines), ReferenceSegmentIndex(lines)
    n = 2000
    lane = rng.integers(0, len(lines), n)
    # points near their lane (the grid answers) and anywhere (most look at every chunk)
    k = rng.integers(0, 1 << 30, n) % np.array([len(lines[i]) for i in lane])
    near = np.array([lines[i][j] for i, j in zip(lane, k, strict=True)])
    x, y = near[:, 0] + rng.normal(0, 3.0, n), near[:, 1] + rng.normal(0, 3.0, n)
    far = np.arange(n) % 3 == 0
    x[far], y[far] = rng.uniform(-200, 200, far.sum()), rng.uniform(-200, 200, far.sum())
    lane[:30], x[:30], y[:30] = len(lines) - 5, 0.0, 0.0  # the loop's centre
    _assert_same(idx.onto(x, y, lane), ref.onto(x, y, lane))


def test_segment_grid__levels_built_once_from_many_threads() -> None:
    from concurrent.futures import ThreadPoolExecutor

    lines = _lines(np.random.default_rng(13))
    idx, ref = SegmentIndex(lines), ReferenceSegmentIndex(lines)
    x, y = np.zeros(50), np.linspace(-30.0, 30.0, 50)
    radii = [np.full(50, r) for r in (20.0, 40.0, 70.0, 120.0)] * 4
    with ThreadPoolExecutor(8) as pool:
        got = list(pool.map(lambda r: idx.near(x, y, r), radii))
    for r, p in zip(radii, got, strict=True):
        _assert_same(p, ref.near(x, y, r))
    levels = idx.grid._levels
    assert sorted(levels) == [0, 1, 2, 3]
    assert [levels[j].radius_m for j in range(4)] == [BASE_RADIUS_M * 2**j for j in range(4)]


def test_segment_index__empty_batches() -> None:
    idx = SegmentIndex(_lines(np.random.default_rng(12)))
    e = np.zeros(0)
    assert len(idx.near(e, e, e).fix) == 0
    assert len(idx.onto(e, e, np.zeros(0, np.int64)).fix) == 0
    far = idx.near(np.array([1e5]), np.array([1e5]), np.array([20.0]))
    assert len(far.fix) == 0
    with pytest.raises(ValueError, match="finite"):
        idx.near(np.array([0.0]), np.array([0.0]), np.array([np.inf]))


def test_from_columns__equals_the_constructor() -> None:
    cols = {
        "lat_deg": [1.0, 2.5],
        "lon_deg": [3.0, -4.0],
        "lane_id": ["a", "b"],
        "road_id": ["r", "s"],
        "lateral_correction_m": [0.25, -1.5],
        "heading_deg": [90.0, 359.5],
    }
    got = from_columns(SnappedPosition, 2, cols, map_precision="approximate")
    want = [
        SnappedPosition(*v, map_precision="approximate") for v in zip(*cols.values(), strict=True)
    ]
    assert got == want and [hash(g) for g in got] == [hash(w) for w in want]
    with pytest.raises(dataclasses.FrozenInstanceError):
        got[0].lat_deg = 0.0
    with pytest.raises(TypeError, match="fields"):
        from_columns(SnappedPosition, 2, cols)  # map_precision missing
    with pytest.raises(ValueError, match="values for 3"):
        from_columns(SnappedPosition, 3, cols, map_precision="surveyed")
    with pytest.raises(TypeError, match="__post_init__"):
        from_columns(GnssFix, 1, {"lat_deg": [0.0]})
    assert (
        from_columns(RoadMatch, 0, {}, **{f.name: None for f in dataclasses.fields(RoadMatch)})
        == []
    )
