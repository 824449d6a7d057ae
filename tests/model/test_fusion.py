"""fuse_heads: distribution over lanes from the left, sums to 1, sensible mass placement."""

from __future__ import annotations

import numpy as np
import pytest

from model.fusion import fuse_heads, lane_from_left

ONE_HOT = [np.eye(3)[i] for i in range(3)]


@pytest.mark.parametrize("lane_count", [1, 2, 3, 4, 5, 6])
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_fuse_heads__sums_to_one_nonnegative(lane_count, seed):
    rng = np.random.default_rng(seed)
    pl, pr = rng.dirichlet(np.ones(3)), rng.dirichlet(np.ones(3))
    ul, ur = rng.random(), rng.random()
    f = fuse_heads(pl, pr, ul, ur, lane_count)
    assert f.shape == (lane_count,)
    assert f.sum() == pytest.approx(1.0, abs=1e-12)
    assert bool((f >= 0).all())


def test_fuse_heads__confident_heads_agree():
    # 4 lanes, ego in lane 1: left head class 1, right head class 2.
    f = fuse_heads(ONE_HOT[1], ONE_HOT[2], 0.0, 0.0, 4)
    np.testing.assert_allclose(f, [0, 1, 0, 0])


def test_fuse_heads__out_of_range_head_is_outvoted_by_the_other():
    # 5 lanes, ego rightmost: the left head cannot count that far (u = 1, uniform over
    # the 5 lanes); the right head says class 0. Weights 0.01 (floor only) and 1.01.
    f = fuse_heads(np.ones(3) / 3, ONE_HOT[0], 1.0, 0.0, 5)
    c_l, c_r = 0.01, 1.01
    expected = (c_l * np.full(5, 0.2) + c_r * np.array([0, 0, 0, 0, 1.0])) / (c_l + c_r)
    np.testing.assert_allclose(f, expected)
    assert int(f.argmax()) == 4


def test_fuse_heads__confidence_weighting():
    # Left head 80 % confident in class 0, right 20 % confident in class 0 (lane 2 of 3).
    f = fuse_heads(ONE_HOT[0], ONE_HOT[0], 0.2, 0.8, 3)
    # left: 0.8 on lane 0 + 0.2/3 each; right: 0.2 on lane 2 + 0.8/3 each; averaged
    # with weights 1 - u + 0.01 (0.81 and 0.21).
    left = np.array([0.8 + 0.2 / 3, 0.2 / 3, 0.2 / 3])
    right = np.array([0.8 / 3, 0.8 / 3, 0.2 + 0.8 / 3])
    np.testing.assert_allclose(f, (0.81 * left + 0.21 * right) / 1.02)


def test_fuse_heads__confident_head_outvotes_uncertain_one():
    # 4 lanes, ego in lane 1: the left head is sure (u 0.1); the right head is unsure
    # (u 0.9, e.g. its side is occluded).
    f = fuse_heads([0.1, 0.8, 0.1], [0.1, 0.1, 0.8], 0.1, 0.9, 4)
    assert int(f.argmax()) == 1


def test_fuse_heads__classes_beyond_lane_count_become_leftover():
    # 2 lanes; left head (u=0) puts 0.5 on class 2, which names no lane of this road.
    f = fuse_heads([0.5, 0.0, 0.5], [1 / 3, 1 / 3, 1 / 3], 0.0, 1.0, 2)
    # left: lane0 0.5 + 0.25, lane1 0.25; right: uniform 0.5/0.5; weights 1.01 : 0.01.
    np.testing.assert_allclose(
        f, [(1.01 * 0.75 + 0.01 * 0.5) / 1.02, (1.01 * 0.25 + 0.01 * 0.5) / 1.02]
    )


def test_fuse_heads__single_lane_and_total_ignorance():
    np.testing.assert_allclose(fuse_heads(ONE_HOT[2], ONE_HOT[1], 0.1, 0.1, 1), [1.0])
    np.testing.assert_allclose(fuse_heads(ONE_HOT[0], ONE_HOT[0], 1.0, 1.0, 3), np.ones(3) / 3)
    # 6 lanes, both heads fully uncertain: total ignorance is uniform.
    np.testing.assert_allclose(fuse_heads(ONE_HOT[0], ONE_HOT[0], 1.0, 1.0, 6), np.ones(6) / 6)


@pytest.mark.parametrize(
    "args",
    [
        ([0.5, 0.5, 0.5], ONE_HOT[0], 0.1, 0.1, 3),  # does not sum to 1
        ([-0.5, 1.0, 0.5], ONE_HOT[0], 0.1, 0.1, 3),
        (ONE_HOT[0], ONE_HOT[0], 1.5, 0.1, 3),
        (ONE_HOT[0], ONE_HOT[0], float("nan"), 0.1, 3),
        (ONE_HOT[0], ONE_HOT[0], 0.1, 0.1, 0),
        (ONE_HOT[0], ONE_HOT[0], 0.1, 0.1, 2.5),
        (ONE_HOT[0], [0.5, 0.5], 0.1, 0.1, 3),
    ],
)
def test_fuse_heads__bad_input_raises(args):
    with pytest.raises(ValueError):
        fuse_heads(*args)


def test_lane_from_left__both_heads():
    assert lane_from_left("left", 1, 4) == 1
    assert lane_from_left("right", 0, 4) == 3
    with pytest.raises(ValueError):
        lane_from_left("middle", 0, 4)
