"""Plain polyline geometry: arc length, clipping, sideways offsets (+ left), crossings."""

from __future__ import annotations

import math

import numpy as np
import pytest

from mapmatch.polyline import arc_length, clip_polyline, lateral_offsets_m, offset_polyline


def test_arc_length__cumulative_metres() -> None:
    line = np.array([[0.0, 0.0], [3.0, 4.0], [3.0, 10.0]])
    np.testing.assert_allclose(arc_length(line), [0.0, 5.0, 11.0])


def test_clip_polyline__cuts_long_segments_exactly() -> None:
    line = np.array([[0.0, 0.0], [0.0, 400.0], [10.0, 400.0]])
    np.testing.assert_allclose(clip_polyline(line, 100.0, 250.0), [[0, 100], [0, 250]])
    np.testing.assert_allclose(clip_polyline(line, 390.0, 405.0), [[0, 390], [0, 400], [5, 400]])
    np.testing.assert_allclose(clip_polyline(line, -50.0, 1e9), line)
    assert clip_polyline(line, 500.0, 600.0).shape == (2, 2)  # beyond the end


def test_offset_polyline__positive_is_left_of_travel() -> None:
    north = np.array([[0.0, 0.0], [0.0, 10.0]])
    np.testing.assert_allclose(offset_polyline(north, 2.0), [[-2.0, 0.0], [-2.0, 10.0]])
    east = np.array([[0.0, 0.0], [10.0, 0.0]])
    np.testing.assert_allclose(offset_polyline(east, -1.5), [[0.0, -1.5], [10.0, -1.5]])


def test_offset_polyline__mitred_corner_keeps_each_segment_at_the_offset() -> None:
    corner = np.array([[0.0, 0.0], [0.0, 10.0], [10.0, 10.0]])  # north, then east
    out = offset_polyline(corner, 1.0)
    np.testing.assert_allclose(out, [[-1.0, 0.0], [-1.0, 11.0], [10.0, 11.0]], atol=1e-12)


def test_lateral_offsets_m__crossings_square_to_the_heading() -> None:
    east2 = np.array([[2.0, -50.0], [2.0, 50.0]])  # a line 2 m east, running north
    ahead = np.array([[-3.0, 10.0], [-3.0, 20.0]])  # west, but only ahead of the pose
    zigzag = np.array([[5.0, -1.0], [-4.0, 0.5], [6.0, 2.0]])  # crosses y = 0 once
    off = lateral_offsets_m([east2, ahead, zigzag], np.zeros(2), 0.0)
    assert off[0] == pytest.approx(-2.0) and math.isnan(off[1])
    assert off[2] == pytest.approx(-(5.0 - 9.0 / 1.5))
    # heading south: east is to the left
    assert lateral_offsets_m([east2], np.zeros(2), 180.0)[0] == pytest.approx(2.0)
    # heading east (90 deg): a line 3 m south is 3 m to the right
    south3 = np.array([[-10.0, -3.0], [10.0, -3.0]])
    assert lateral_offsets_m([south3], np.zeros(2), 90.0)[0] == pytest.approx(-3.0)
