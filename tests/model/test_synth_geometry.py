"""Label geometry of the synthetic renderer: camera model, lane counts, vp and horizon."""

from __future__ import annotations

import math

import numpy as np
import pytest

from model.synth import Camera, frame_labels, project_boundaries, render, scene_from_polylines
from model.synth.camera import angles_from_rotation, intrinsics, rotation_from_angles
from model.synth.dataset import render_frame
from model.synth.photometric import Photometric
from model.synth.splits import SPLITS


def _straight_scene(n_lanes: int = 4, width: float = 3.5, length: float = 200.0):
    ys = np.linspace(-20, length, 30)
    bounds = [np.stack([np.full_like(ys, i * width), ys], axis=1) for i in range(n_lanes + 1)]
    return scene_from_polylines(bounds)


def _flat_camera(x: float, *, yaw=0.0, pitch=0.0, roll=0.0, size=(96, 64), hfov=80.0, h=1.5):
    return Camera.from_pose(np.array([x, 0.0, h]), yaw, pitch, roll, hfov, size)


def test_camera__level_camera_projects_forward_to_principal_point():
    cam = _flat_camera(0.0)
    px, z = cam.project(np.array([[0.0, 50.0, 1.5]]))
    assert z[0] == pytest.approx(50.0)
    assert px[0] == pytest.approx([(96 - 1) / 2, (64 - 1) / 2])


def test_camera__ground_point_below_horizon_and_right_point_to_the_right():
    cam = _flat_camera(0.0, size=(100, 80))
    px, _ = cam.project(np.array([[2.0, 10.0, 0.0]]))
    assert px[0, 0] > 49.5  # right of centre
    assert px[0, 1] > 39.5  # ground is below the horizon (y down)
    f = intrinsics(100, 80, 80.0)[0, 0]
    assert px[0, 0] == pytest.approx(49.5 + f * 2.0 / 10.0)
    assert px[0, 1] == pytest.approx(39.5 + f * 1.5 / 10.0)


@pytest.mark.parametrize(
    "angles", [(0.0, 0.0, 0.0), (12.0, 5.0, -7.0), (-30.0, 20.0, 25.0), (200.0, -3.0, 1.0)]
)
def test_camera__angles_round_trip(angles):
    R = rotation_from_angles(*angles)
    assert R @ R.T == pytest.approx(np.eye(3), abs=1e-12)
    assert np.linalg.det(R) == pytest.approx(1.0)
    h, p, r = angles_from_rotation(R)
    assert ((h - angles[0] + 180) % 360 - 180) == pytest.approx(0.0, abs=1e-9)
    assert (p, r) == pytest.approx(angles[1:], abs=1e-9)


@pytest.mark.parametrize(
    ("x", "left", "right"),
    [(1.7, 0, 3), (5.0, 1, 2), (8.9, 2, 1), (12.6, 3, 0)],
)
def test_labels__camera_lane_in_four_lane_road(x, left, right):
    labels = frame_labels(_straight_scene(4), _flat_camera(x))
    assert (labels.left, labels.right, labels.lane_count) == (left, right, 4)
    lane = int(x // 3.5)
    assert labels.lateral_m == pytest.approx(x - lane * 3.5)
    assert labels.lane_width_m == pytest.approx(3.5)
    assert labels.camera_height_m == pytest.approx(1.5)


def test_labels__straddling_camera_takes_the_side_of_its_centre():
    scene = _straight_scene(3)
    assert frame_labels(scene, _flat_camera(3.49)).left == 0
    assert frame_labels(scene, _flat_camera(3.51)).left == 1


def test_labels__off_road_and_gap_are_unknown():
    assert frame_labels(_straight_scene(2), _flat_camera(-2.0)).left == -1
    ys = np.linspace(40, 200, 10)  # boundaries start ahead of the camera: an intersection
    scene = scene_from_polylines([np.stack([np.full_like(ys, i * 3.5), ys], 1) for i in range(3)])
    lab = frame_labels(scene, _flat_camera(5.0))
    assert (lab.left, lab.right, lab.lane_count) == (-1, -1, -1)
    assert lab.geo_valid  # vp/horizon still come from the lane direction


def test_labels__pose_in_a_rotated_map_frame():
    """The same road rotated to heading 60 deg (map frame): same labels, same vp."""
    ys = np.linspace(-20, 200, 30)
    a = math.radians(60.0)
    rot = np.array([[math.cos(a), math.sin(a)], [-math.sin(a), math.cos(a)]])  # +y -> heading 60
    bounds = [np.stack([np.full_like(ys, i * 3.5), ys], 1) @ rot.T for i in range(4)]
    scene = scene_from_polylines(bounds)
    pos = np.array([5.0, 0.0]) @ rot.T
    cam = Camera.from_pose(np.array([pos[0], pos[1], 1.5]), 60.0, 2.0, 0.0, 80.0, (96, 64))
    lab = frame_labels(scene, cam)
    ref = frame_labels(_straight_scene(3), _flat_camera(5.0, pitch=2.0))
    assert (lab.left, lab.right) == (1, 1)
    assert lab.vp_px == pytest.approx(ref.vp_px, abs=1e-6)
    assert lab.horizon == pytest.approx(ref.horizon, abs=1e-9)
    assert lab.yaw_deg == pytest.approx(0.0, abs=1e-9)


def _check_vp_horizon(lab: dict):
    K, R = np.array(lab["K"]), np.array(lab["R"])
    vp = K @ R @ np.array([0.0, 1.0, 0.0])
    assert lab["vp"] == pytest.approx(vp[:2] / vp[2], abs=1e-6)
    hz = -np.linalg.inv(K).T @ R @ np.array([0.0, 0.0, 1.0])
    hz = hz / np.hypot(hz[0], hz[1])
    assert lab["horizon"] == pytest.approx(hz, abs=1e-9)
    a, b, c = lab["horizon"]
    assert a * lab["vp"][0] + b * lab["vp"][1] + c == pytest.approx(0.0, abs=1e-6)
    # the road side is positive: the image of a ground point below/ahead of the camera
    ground = K @ R @ np.array([0.0, 10.0, -lab["camera_height_m"]])
    g = ground[:2] / ground[2]
    assert a * g[0] + b * g[1] + c > 0


@pytest.mark.parametrize("split", SPLITS)
def test_labels__written_labels_satisfy_vp_and_horizon_identities(split):
    for i in range(2):
        _, lab = render_frame(split, "val", 3, i, (96, 64))
        d = lab.to_dict()
        _check_vp_horizon(d)
        assert d["width"] == 96 and d["height"] == 64
        if d["left"] >= 0:
            assert d["lane_count"] == d["left"] + d["right"] + 1


def test_labels__far_lane_line_points_converge_on_vp():
    scene = _straight_scene(4, length=3000.0)
    cam = _flat_camera(5.0, yaw=4.0, pitch=3.0, roll=6.0, size=(192, 128))
    lab = frame_labels(scene, cam)
    lines = project_boundaries(scene, cam, step_m=5.0, max_dist_m=3000.0)
    for ln in lines:
        assert np.linalg.norm(ln[-1] - np.array(lab.vp_px)) < 1.0


def test_labels__curved_generated_road_lines_head_towards_vp():
    """In generated frames the lane lines' tangents at the camera point at vp: lines
    seen near the bottom, extended, pass close to the vanishing point."""
    hits = 0
    for i in range(6):
        img, lab, lines = render_frame("mms-urban", "val", 11, i, (192, 128), with_lines=True)
        vp = np.array(lab.vp_px)
        for ln in lines:
            if len(ln) < 10:
                continue
            p0, p1 = ln[2], ln[6]  # a few metres ahead of the camera
            d = p1 - p0
            if np.linalg.norm(d) < 1.0:
                continue
            n = np.array([-d[1], d[0]]) / np.linalg.norm(d)
            assert abs((vp - p0) @ n) < 12.0  # pixels, at 192x128 with curvature
            hits += 1
    assert hits > 5


def test_render__constructed_scene_draws_road_and_sky():
    scene = _straight_scene(3)
    cam = _flat_camera(5.0, size=(96, 64))
    img, lab = render(
        scene, cam, np.random.default_rng(0), Photometric(noise_sigma=0.0, vignette=0.0)
    )
    assert img.shape == (64, 96, 3) and img.dtype == np.uint8
    sky = img[2, 48].astype(int)
    road = img[60, 48].astype(int)
    assert sky.sum() > road.sum() + 150  # bright sky above, dark asphalt below
    assert (lab.left, lab.right) == (1, 1)


def test_distort__zero_is_identity_and_barrel_pulls_corners_in():
    from model.synth.render import distort

    img = np.zeros((64, 96, 3), np.uint8)
    img[:, ::8] = 255
    K = intrinsics(96, 64, 80.0)
    same = distort(img, K, 0.0)
    assert np.abs(same.astype(int) - img).max() <= 1
    bent = distort(img, K, -0.05)
    assert not np.array_equal(bent, img)
    assert np.array_equal(bent[32, 44:52], img[32, 44:52])  # the centre hardly moves
