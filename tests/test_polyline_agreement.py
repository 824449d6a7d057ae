"""``model`` and ``mapmatch`` never import each other, so each has its own polyline
helpers; here they must agree, with + left of travel in both (``../shared/DESIGN.md``)."""

from __future__ import annotations

import numpy as np
import pytest

from mapmatch import polyline as map_poly
from model.synth import scene as synth_poly

# a gentle S-bend running roughly north-east, vertices 5-20 m apart
BEND = np.array([[0.0, 0.0], [4.0, 10.0], [10.0, 25.0], [13.0, 30.0], [20.0, 48.0]])


def test_arc_length__model_and_mapmatch_agree() -> None:
    np.testing.assert_array_equal(synth_poly.arc_length(BEND), map_poly.arc_length(BEND))
    assert map_poly.arc_length(BEND)[-1] > 50.0


@pytest.mark.parametrize("offset_m", [2.5, -1.75])
def test_offset_polyline__same_side_and_distance(offset_m: float) -> None:
    ours = synth_poly.offset_polyline(BEND, offset_m)[:, :2]
    theirs = map_poly.offset_polyline(BEND, offset_m)
    # the ends are plain segment normals in both: identical
    np.testing.assert_allclose(ours[[0, -1]], theirs[[0, -1]], atol=1e-12)
    # interior vertices: the same direction; mapmatch mitres, so it moves at most
    # 1/cos(half the turn) further (the bend turns by less than 15 degrees a vertex)
    shift_ours, shift_theirs = ours - BEND, theirs - BEND
    cos = np.einsum("ij,ij->i", shift_ours, shift_theirs) / (
        np.linalg.norm(shift_ours, axis=1) * np.linalg.norm(shift_theirs, axis=1)
    )
    np.testing.assert_allclose(cos, 1.0, atol=1e-12)
    ratio = np.linalg.norm(shift_theirs, axis=1) / np.linalg.norm(shift_ours, axis=1)
    assert np.all(ratio >= 1.0) and np.all(ratio < 1.01)
    # + is left: heading north-east, left is north-west
    assert np.sign(ours[0, 0] - BEND[0, 0]) == -np.sign(offset_m)


@pytest.mark.parametrize("heading_deg", [0.0, 21.8, 45.0])
def test_crossings__model_and_mapmatch_agree(heading_deg: float) -> None:
    lines = [BEND + (dx, 0.0) for dx in (-7.0, -3.5, 0.0, 3.5)]
    pose = np.array([9.0, 22.0])
    h = np.radians(heading_deg)
    d = np.array([np.sin(h), np.cos(h)])
    theirs = map_poly.lateral_offsets_m(lines, pose, heading_deg)
    ours = [synth_poly.section_crossings(p, pose, d)[0] for p in lines]
    assert all(len(o) == 1 for o in ours)
    np.testing.assert_allclose([o[0] for o in ours], theirs, atol=1e-9)
    # boundaries left to right: decreasing, the line west of the pose is on the left
    assert np.all(np.diff(theirs) < 0) and theirs[0] > 0
