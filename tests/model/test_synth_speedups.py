"""The renderer's fast paths give exactly what the general code gives.

Each speed-up of the synthetic engine replaces array code by plain floats, a cached
table or a batch; these tests compare the fast path with the general one bit for bit on
random inputs, so a later edit of one side cannot drift silently (the fingerprints in
``test_synth_fingerprints.py`` guard the whole frames).
"""

from __future__ import annotations

import numpy as np

from model.synth.generator import SceneRecipe, make_reference


def _road(seed: int):
    return make_reference(np.random.default_rng(seed), SceneRecipe(straight_prob=0.0))


def test_road_frame_point__few_stations_match_the_array_path():
    rng = np.random.default_rng(0)
    for seed in range(20):
        rf = _road(seed)
        for k in (1, 2, 4, 8):
            s = rng.uniform(-60, 300, k)  # beyond both ends too (clamped)
            lat = rng.uniform(-30, 30, k)
            np.testing.assert_array_equal(rf.point(s, lat), rf._point_arrays(s, lat))
            np.testing.assert_array_equal(rf.point(s, 1.5), rf._point_arrays(s, 1.5))
            as_tuples = rf.point(tuple(s.tolist()), tuple(lat.tolist()))
            np.testing.assert_array_equal(as_tuples, rf._point_arrays(s, lat))
        assert rf.point(7.25, -2.0).shape == (1, 3)


def test_road_frame_point__own_stations_match_the_array_path():
    for seed in range(20):
        rf = _road(seed)
        lat = np.random.default_rng(seed).uniform(-30, 30, len(rf.s))
        np.testing.assert_array_equal(rf.point(rf.s, lat), rf._point_arrays(rf.s, lat))
        np.testing.assert_array_equal(rf.point(rf.s.copy(), 3.0), rf._point_arrays(rf.s, 3.0))
        # stations that are not its own take the array path (and interpolate)
        s = rf.s + 0.5
        np.testing.assert_array_equal(rf.point(s, 3.0), rf._point_arrays(s, 3.0))


def test_clip_polygon_near__few_vertices_match_the_array_path():
    from model.synth.render import NEAR_M, _clip_few_near, _clip_near_arrays

    rng = np.random.default_rng(1)
    cut = 0
    for _ in range(500):
        n = int(rng.integers(3, 9))
        pc = rng.normal(0, 2, (n, 3))
        pc[:, 2] += rng.uniform(-2, 3)
        if rng.random() < 0.2:
            pc[0, 2] = pc[1, 2] = NEAR_M  # an edge on the plane: dz = 0
        few, arr = _clip_few_near(pc, NEAR_M), _clip_near_arrays(pc, NEAR_M)
        assert (few is None) == (arr is None)
        if few is not None:
            np.testing.assert_array_equal(few, arr)
            cut += few is not pc
    assert cut > 100  # most polygons were really cut
