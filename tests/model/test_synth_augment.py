"""Augmentation keeps labels consistent: homographies, mirror, rotations, masks."""

from __future__ import annotations

import numpy as np
import pytest

from model.geometry import transform_line, transform_point
from model.synth.augment import (
    AugmentConfig,
    apply_mask,
    augment_frame,
    color_jitter,
    mirror_homography,
    occlusion_mask,
    random_homography,
    random_rectangles,
    warp,
)
from model.synth.dataset import camera_of, render_frame, render_setup, sample_setup
from model.synth.render import frame_labels
from model.synth.splits import frame_rng

W, H = 96, 64


@pytest.fixture(scope="module")
def frame():
    return render_frame("mms-urban", "val", 5, 0, (W, H))


def test_homography__warped_vp_and_points_on_warped_horizon(frame):
    _, lab = frame
    rng = np.random.default_rng(1)
    hz = np.asarray(lab.horizon)
    a, b, c = hz
    xs = np.array([-50.0, 0.0, 40.0, 150.0])
    pts = np.stack([xs, -(a * xs + c) / b], axis=1)  # points on the horizon
    for _ in range(20):
        Hm = random_homography(rng, W, H, AugmentConfig())
        out = lab.transformed(Hm, W, H)
        assert out.vp_px == pytest.approx(transform_point(Hm, np.asarray(lab.vp_px)), abs=1e-9)
        wp = transform_point(Hm, pts)
        res = wp @ np.asarray(out.horizon[:2]) + out.horizon[2]
        assert np.abs(res).max() < 1e-6
        assert np.hypot(*out.horizon[:2]) == pytest.approx(1.0)
        # the road side stays positive: a point well below the horizon
        road = np.array([lab.vp_px[0], lab.vp_px[1] + 20.0])
        rw = transform_point(Hm, road)
        assert rw @ np.asarray(out.horizon[:2]) + out.horizon[2] > 0


def test_mirror__swaps_left_right_and_keeps_horizon_sign(frame):
    img, lab = frame
    M = mirror_homography(W)
    out = lab.transformed(M, W, H)
    assert (out.left, out.right) == (lab.right, lab.left)
    assert out.vp_px[0] == pytest.approx(W - 1 - lab.vp_px[0])
    assert out.vp_px[1] == pytest.approx(lab.vp_px[1])
    a, b, c = out.horizon
    assert b == pytest.approx(lab.horizon[1])  # still points down to the road
    assert a == pytest.approx(-lab.horizon[0])
    mirrored = warp(img, M, W, H)
    assert np.array_equal(mirrored, img[:, ::-1])
    # K stays consistent with the labels: vp ~ K R (0,1,0)
    v = out.K @ out.R @ np.array([0.0, 1.0, 0.0])
    assert out.vp_px == pytest.approx(v[:2] / v[2], abs=1e-6)


def rotation_homography(K: np.ndarray, R_old: np.ndarray, R_new: np.ndarray) -> np.ndarray:
    """Image homography of a pure camera rotation: ``K R_new R_old^T K^-1``."""
    return K @ R_new @ R_old.T @ np.linalg.inv(K)


def test_rotation__homography_labels_match_rendered_camera_with_changed_yaw_roll():
    rng = frame_rng("phone-horizontal", "val", 2, 0)
    setup = sample_setup("phone-horizontal", rng, (W, H))
    cam0 = camera_of(setup)
    lab0 = frame_labels(setup.scene, cam0)
    from dataclasses import replace

    moved = replace(setup, mount_yaw_deg=setup.mount_yaw_deg + 7.0, roll_deg=setup.roll_deg - 5.0)
    cam1 = camera_of(moved)
    lab1 = frame_labels(moved.scene, cam1)
    Hr = rotation_homography(cam0.K, cam0.R, cam1.R)
    pred = lab0.transformed(Hr, cam0.width_px, cam0.height_px)
    assert pred.vp_px == pytest.approx(lab1.vp_px, abs=1e-6)
    assert pred.horizon == pytest.approx(lab1.horizon, abs=1e-9)
    assert (pred.left, pred.right) == (lab1.left, lab1.right)


def test_occlusion_mask__grows_from_edges_towards_vp():
    vp = (60.0, 20.0)
    shares = [occlusion_mask((W, H), vp, r).mean() for r in (0.0, 0.25, 0.5, 0.75, 1.0)]
    assert shares[0] == 0.0 and shares[-1] == 1.0
    assert all(a < b for a, b in zip(shares, shares[1:], strict=False))
    m = occlusion_mask((W, H), vp, 0.5)
    assert not m[20, 60]  # the vp stays visible
    assert m[0, 0] and m[H - 1, W - 1] and m[0, W - 1]  # edges go first
    assert shares[2] == pytest.approx(1 - 0.5**2, abs=0.05)
    # vp outside the image: clamped, still a valid mask
    assert 0 < occlusion_mask((W, H), (-500.0, 1e9), 0.3).mean() < 1


def test_masks__rectangles_and_apply_report_share():
    rng = np.random.default_rng(0)
    m = random_rectangles(rng, (W, H), 3, 0.3)
    img = np.full((H, W, 3), 200, np.uint8)
    out, share = apply_mask(img, m)
    assert share == pytest.approx(m.mean()) and 0 < share < 0.5
    assert (out[m] == 0).all() and (out[~m] == 200).all()


def test_color_jitter__changes_colours_not_shape():
    rng = np.random.default_rng(3)
    img = (np.random.default_rng(0).random((H, W, 3)) * 255).astype(np.uint8)
    out = color_jitter(img, rng, 0.4)
    assert out.shape == img.shape and out.dtype == np.uint8
    assert np.abs(out.astype(int) - img).mean() > 1.0


def test_augment_frame__labels_follow_the_image(frame):
    img, lab = frame
    for seed in range(8):
        rng = np.random.default_rng(seed)
        out_img, out_lab, occ = augment_frame(
            img, lab, rng, AugmentConfig(mirror_prob=0.5, occlusion_prob=0.5)
        )
        assert out_img.shape == img.shape
        assert 0.0 <= occ <= 1.0
        v = out_lab.K @ out_lab.R @ np.array([0.0, 1.0, 0.0])
        assert out_lab.vp_px == pytest.approx(v[:2] / v[2], abs=1e-5)
        assert {out_lab.left, out_lab.right} == {lab.left, lab.right}
        hz = transform_line(np.eye(3), np.asarray(out_lab.horizon))
        assert out_lab.vp_px @ hz[:2] + hz[2] == pytest.approx(0.0, abs=1e-5)


def test_render_direct_crop__matches_native_render_then_crop_resize():
    rng = frame_rng("phone-vertical", "val", 0, 1)
    setup = sample_setup("phone-vertical", rng, (W, H))
    state = rng.bit_generator.state
    r1 = np.random.default_rng()
    r1.bit_generator.state = state
    img_d, lab_d = render_setup(setup, r1, (W, H))
    r2 = np.random.default_rng()
    r2.bit_generator.state = state
    img_n, lab_n = render_setup(setup, r2, (W, H), via_native=True)
    assert img_d.shape == img_n.shape
    assert lab_d.vp_px == pytest.approx(lab_n.vp_px, abs=1e-6)
    assert lab_d.horizon == pytest.approx(lab_n.horizon, abs=1e-9)
    assert np.asarray(lab_d.K) == pytest.approx(np.asarray(lab_n.K), abs=1e-9)
