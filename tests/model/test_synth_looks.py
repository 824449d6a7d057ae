"""Looks, map-stretch scenes and dense lane maps of the synthetic engine.

The dense-label checks compare the renderer's lane map with the scene geometry projected
independently here (``Camera.project`` of sampled 3-D points), not with the renderer's
own clipping and rasterising code.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from model.synth.augment import mirror_homography
from model.synth.camera import Camera
from model.synth.dataset import (
    render_frame,
    render_map_frame,
    sample_map_setup,
    sample_setup,
)
from model.synth.generator import SceneRecipe, make_scene
from model.synth.labels import LANE_EGO, LANE_MARK, LANE_OFF, frame_labels
from model.synth.look import HELD_OUT_LOOK, LOOK_FAMILIES, TRAIN_LOOKS, Look, sample_look
from model.synth.render import render
from model.synth.scene import Marking, SynthError, scene_from_polylines
from model.synth.stream import DENSE_CLASSES, SynthStream, dense_targets
from tests.model.synth_fingerprint import curved_stretch

SIZE = (192, 128)


def test_families_and_held_out_look():
    assert len(LOOK_FAMILIES) >= 3
    assert HELD_OUT_LOOK in LOOK_FAMILIES
    assert HELD_OUT_LOOK not in TRAIN_LOOKS
    assert set(TRAIN_LOOKS) | {HELD_OUT_LOOK} == set(LOOK_FAMILIES)


@pytest.mark.parametrize("family", LOOK_FAMILIES)
def test_every_family_renders_with_valid_labels(family):
    for i in range(3):
        img, lab = render_frame("phone-horizontal", "test", 5, i, SIZE, look=family, dense=True)
        assert img.shape == (SIZE[1], SIZE[0], 3) and img.dtype == np.uint8
        assert lab.lane_map.shape == img.shape[:2]
        if lab.left >= 0:
            assert lab.lane_count == lab.left + lab.right + 1


def test_look_is_drawn_independently_of_geometry():
    """Same geometry seed, different look family: the carriageway is the same."""
    recipe = SceneRecipe()
    a = make_scene(np.random.default_rng(3), recipe, replace(Look("plain"), surroundings="none"))
    b = make_scene(np.random.default_rng(3), recipe, replace(Look("plain"), surroundings="none"))
    c = make_scene(
        np.random.default_rng(3),
        recipe,
        replace(Look("photo"), asphalt_bgr=(20, 20, 20), line_width_m=0.3, surroundings="none"),
    )
    np.testing.assert_array_equal(a.offsets_m, b.offsets_m)
    np.testing.assert_array_equal(a.offsets_m, c.offsets_m)
    for ba, bc in zip(a.scene.carriageway, c.scene.carriageway, strict=True):
        np.testing.assert_array_equal(ba.points_m, bc.points_m)


def test_families_differ_in_look():
    rng = np.random.default_rng(0)
    recipe = SceneRecipe()
    plain = [sample_look("plain", rng, recipe) for _ in range(20)]
    wild = [sample_look("wild", rng, recipe) for _ in range(20)]
    assert all(
        lk.surface == "flat" and lk.texture == 0 and lk.surroundings == "none" for lk in plain
    )
    assert len({lk.roadside for lk in wild}) >= 3
    assert len({lk.asphalt_bgr for lk in wild}) == 20
    mixed = {sample_look(None, rng, recipe).family for _ in range(60)}
    assert mixed == set(TRAIN_LOOKS)


def test_unknown_look_is_a_clear_error():
    with pytest.raises(SynthError, match="unknown look"):
        render_frame("mms-urban", "test", 0, 0, SIZE, look="sepia")
    with pytest.raises(SynthError, match="unknown look"):
        SynthStream("mms-urban", looks={"sepia": 1.0})


def test_render_frame_is_reproducible_per_look():
    a, la = render_frame("mms-rural", "val", 2, 7, SIZE, look="photo", dense=True)
    b, lb = render_frame("mms-rural", "val", 2, 7, SIZE, look="photo", dense=True)
    np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(la.lane_map, lb.lane_map)


# ----------------------------------------------------------------------------- dense maps


def _quiet_setup(seed: int, split="mms-urban", look="plain"):
    """A setup without traffic or objects, so nothing hides the road."""
    rng = np.random.default_rng(seed)
    setup = sample_setup(split, rng, None, look=look)
    scene = replace(setup.scene, solids=(), shadows=())
    return replace(setup, scene=scene), rng


def test_point_ten_metres_ahead_on_the_ego_centreline_is_the_ego_lane():
    checked = 0
    for seed in range(40):
        setup, rng = _quiet_setup(seed)
        from model.synth.dataset import camera_of

        cam = camera_of(setup)
        lab = frame_labels(setup.scene, cam)
        if lab.left < 0:
            continue
        ego = setup.ego_lane
        centre = 0.5 * (setup.offsets_m[ego] + setup.offsets_m[ego + 1])
        p = setup.road.point(10.0, centre)
        uv, z = cam.project(p)
        u, v = (int(round(x)) for x in uv[0])
        if not (z[0] > 0 and 0 <= u < cam.width_px and 0 <= v < cam.height_px):
            continue
        img, lab = render(setup.scene, cam, rng, setup.photometric, dense=True)
        assert lab.lane_map[v, u] == LANE_EGO, (seed, lab.lane_map[v, u])
        checked += 1
    assert checked >= 20


def _straight_scene(markings, width=0.02):
    left = np.array([[0.0, -20.0], [0.0, 200.0]])
    bounds = [left + [3.5 * i, 0.0] for i in range(4)]
    marks = [
        Marking(kind=k, width_m=width) if k != "none" else Marking(kind="none") for k in markings
    ]
    return scene_from_polylines(bounds, marks), bounds


def _dist_to_polyline(px: np.ndarray, poly: np.ndarray) -> np.ndarray:
    a, b = poly[:-1], poly[1:]
    ab = b - a
    t = np.clip(
        np.einsum("pkj,kj->pk", px[:, None, :] - a[None], ab) / np.maximum((ab * ab).sum(1), 1e-12),
        0,
        1,
    )
    foot = a[None] + t[..., None] * ab[None]
    return np.linalg.norm(px[:, None, :] - foot, axis=2).min(1)


@pytest.mark.parametrize(
    "kinds", [("solid", "solid", "solid", "solid"), ("solid", "none", "solid", "none")]
)
def test_boundary_pixels_lie_within_one_pixel_of_the_projected_boundary(kinds):
    scene, bounds = _straight_scene(kinds)
    cam = Camera.from_pose(np.array([5.25, 0.0, 2.2]), 3.0, 2.0, 1.0, 80.0, (480, 320))
    _, lab = render(scene, cam, np.random.default_rng(0), dense=True)
    lm = lab.lane_map
    polys = []
    for b in bounds:
        y = np.arange(3.0, 150.0, 0.05)
        pts = np.column_stack([np.full_like(y, b[0, 0]), y, np.zeros_like(y)])
        uv, z = cam.project(pts)
        polys.append(uv[z > 0.5])
    vs, us = np.nonzero(lm == LANE_MARK)
    assert len(vs) > 100
    px = np.column_stack([us, vs]).astype(np.float64)
    # rows of road 8 m to 60 m ahead (flat road, level camera: row offset f h / depth from
    # the horizon): a 2 cm stripe is under a pixel wide there, so its pixels must hug
    # the boundary's projection
    f, hz = cam.K[1, 1], lab.vp_px[1]
    far = (vs > hz + f * 2.2 / 60.0) & (vs < hz + f * 2.2 / 8.0)
    d = np.min([_dist_to_polyline(px[far], p) for p in polys], axis=0)
    assert np.max(d) <= 1.0 + 1e-9, np.max(d)
    # an unpainted boundary still shows in the map along its whole projection
    for p, kind in zip(polys, kinds, strict=True):
        if kind != "none":
            continue
        inside = (p[:, 0] >= 0) & (p[:, 0] < cam.width_px - 1) & (p[:, 1] < cam.height_px - 1)
        inside &= p[:, 1] > hz + f * 2.2 / 60.0
        q = np.round(p[inside]).astype(int)
        mark = np.pad(lm == LANE_MARK, 1)
        hit = np.zeros(len(q), bool)
        for dv in (0, 1, 2):  # within one pixel (padded by one)
            for du in (0, 1, 2):
                hit |= mark[q[:, 1] + dv, q[:, 0] + du]
        assert hit.mean() > 0.99


def test_lane_values_count_lanes_from_the_ego_lane():
    scene, bounds = _straight_scene(("solid", "dashed", "dashed", "solid"), width=0.15)
    cam = Camera.from_pose(np.array([5.25, 0.0, 2.2]), 0.0, 4.0, 0.0, 90.0, (480, 320))
    _, lab = render(scene, cam, np.random.default_rng(0), dense=True)
    assert (lab.left, lab.right) == (1, 1)
    for x, want in ((1.75, LANE_EGO - 1), (5.25, LANE_EGO), (8.75, LANE_EGO + 1), (14.0, LANE_OFF)):
        uv, _ = cam.project(np.array([[x, 15.0, 0.0]]))
        u, v = (int(round(c)) for c in uv[0])
        assert lab.lane_map[v, u] == want, (x, lab.lane_map[v, u])


def test_objects_and_the_cars_body_hide_the_road():
    img, lab = render_frame("phone-horizontal", "test", 1, 3, SIZE, look="classic", dense=True)
    # the dashboard covers the bottom rows of a dashboard phone's frame
    assert np.all(lab.lane_map[-2:] == LANE_OFF)


def test_mirror_swaps_lane_offsets():
    img, lab = render_frame("mms-urban", "test", 0, 4, SIZE, look="classic", dense=True)
    w, h = SIZE
    m = lab.transformed(mirror_homography(w), w, h)
    flipped = lab.lane_map[:, ::-1]
    road = flipped <= LANE_EGO + 5
    np.testing.assert_array_equal(m.lane_map[road], 2 * LANE_EGO - flipped[road])
    np.testing.assert_array_equal(m.lane_map[~road], flipped[~road])


def test_dense_targets():
    lm = np.full((32, 48), LANE_OFF, np.uint8)
    lm[16:, 10:20] = LANE_EGO
    lm[16:, 20:22] = LANE_MARK
    lm[16:, 22:40] = LANE_EGO + 1
    t = dense_targets(lm, 4, known=True)
    assert t["dense_lane"].shape == (8, 12) and t["dense_mark"].shape == (8, 12)
    assert t["dense_lane"][6, 3] == 5 and t["dense_lane"][6, 7] == 6
    assert t["dense_lane"][0, 0] == DENSE_CLASSES - 1
    assert 0 < t["dense_mark"][6, 5] <= 1
    assert np.all(dense_targets(lm, 4, known=False)["dense_lane"] == -1)


def test_stream_yields_dense_targets_at_the_stride():
    s = SynthStream("mms-urban", input_size=SIZE, dense_stride=4, looks="wild", augment=True)
    out = s.sample(0)
    assert out["dense_lane"].shape == (SIZE[1] // 4, SIZE[0] // 4)
    assert out["dense_mark"].dtype == np.float32


# ----------------------------------------------------------------------------- map stretches


@pytest.mark.parametrize("ego", [0, 1, 2])
def test_map_stretch_frames_have_the_maps_labels(ego):
    st = curved_stretch(ego=ego)
    for i in range(4):
        img, lab = render_map_frame(st, "mms-urban", np.random.default_rng(i), SIZE, dense=True)
        assert (lab.left, lab.right, lab.lane_count) == (ego, 2 - ego, 3)
        assert lab.lane_map.shape == img.shape[:2]


def test_map_setup_keeps_the_stretch_and_its_heading():
    st = curved_stretch()
    setup = sample_map_setup(st, "phone-pan", np.random.default_rng(0), SIZE)
    assert setup.stretch is st and setup.ego_lane == 1
    assert abs(((setup.road.heading_deg(0.0) - st.heading_deg) + 180) % 360 - 180) < 2.0


def test_stream_mixes_map_stretches():
    st = curved_stretch()
    s = SynthStream("mms-urban", input_size=SIZE, stretches=[st], map_share=1.0, augment=False)
    for i in range(3):
        out = s.sample(i)
        assert tuple(out["labels"]) == (1, 1)
    with pytest.raises(SynthError, match="stretches"):
        SynthStream("mms-urban", map_share=0.5)
