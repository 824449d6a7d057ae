"""Exact labels of a rendered frame, from the scene's geometry and the camera alone.

Labels (``../shared/DESIGN.md``): the *label frame* has ``y`` along the ego lane at the
camera (3-D, following grade), ``z`` the road normal there and ``x = y x z`` to the right.
``R`` in the labels maps that frame to the camera, so ``vp ~ K R (0, 1, 0)`` and
``horizon ~ -K^-T R (0, 0, 1)`` with ``(a, b)`` a unit vector pointing to the road side.
The dense lane map is drawn by the renderer (``render(..., dense=True)``) in the same pass
as the image; its values are defined here (:data:`LANE_OFF`, :data:`LANE_MARK`,
:func:`lane_value`).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from model.geometry import normalize_horizon, transform_line, transform_point
from model.synth.camera import Camera, angles_from_rotation
from model.synth.scene import Scene, arc_length, section_crossings

LANE_OFF = 255
"""Dense lane map: off the carriageway, sky, or hidden by an object or the car's body."""
LANE_MARK = 254
"""Dense lane map: a lane marking or a carriageway boundary."""
LANE_EGO = 100
"""Dense lane map: ``100 + k`` is a road pixel of the lane ``k`` positions right of the ego
lane (``k`` = -5..5)."""
LANE_MAX_OFFSET = 5


def lane_value(index_from_left: int, ego_from_left: int) -> int | None:
    """Lane-map value of lane ``index_from_left`` seen from the ego lane, or None when it is
    more than :data:`LANE_MAX_OFFSET` lanes away."""
    k = int(index_from_left) - int(ego_from_left)
    return LANE_EGO + k if abs(k) <= LANE_MAX_OFFSET else None


@dataclass(frozen=True, slots=True)
class FrameLabels:
    """Labels of one frame, in pixels of the image they belong to.

    ``left``/``right``: lanes between the ego lane and the carriageway's left/right
    boundary (-1 = unknown, then ``lane_count`` is -1 too). ``vp_px`` (x, y),
    ``horizon`` (a, b, c) with (a, b) unit and pointing to the road side. ``K`` (3, 3),
    ``R`` (3, 3) label frame to camera. Angles in degrees relative to the lane at the
    camera (``yaw_deg`` > 0: looking right of the lane; ``pitch_deg`` > 0: down;
    ``roll_deg`` see :mod:`model.synth.camera`). ``lateral_m``: camera position to the
    right of the ego lane's left boundary; ``lane_width_m`` of the ego lane.
    ``lane_map``: the dense lane map (H, W) uint8 of the frame when it was asked for
    (values :data:`LANE_OFF`, :data:`LANE_MARK`, ``100 + k``), else None.
    """

    left: int
    right: int
    lane_count: int
    vp_px: tuple[float, float]
    horizon: tuple[float, float, float]
    K: np.ndarray
    R: np.ndarray
    camera_height_m: float
    hfov_deg: float
    yaw_deg: float
    pitch_deg: float
    roll_deg: float
    mount: str = "roof"
    orientation: str = "landscape"
    lateral_m: float = float("nan")
    lane_width_m: float = float("nan")
    geo_valid: bool = True
    width_px: int = 0
    height_px: int = 0
    lane_map: np.ndarray | None = None

    def transformed(self, H: np.ndarray, width_px: int, height_px: int) -> FrameLabels:
        """Labels after the image homography ``H`` (crop, resize, warp, mirror).

        ``K`` becomes ``H K`` so that ``vp ~ K R (0,1,0)`` still holds; a mirror (det < 0)
        swaps ``left`` and ``right``. The horizon keeps its road-side orientation.
        """
        H = np.asarray(H, dtype=np.float64)
        vp = transform_point(H, np.asarray(self.vp_px))
        hz = transform_line(H, np.asarray(self.horizon))
        mirrored = np.linalg.det(H[:2, :2]) < 0
        left, right = (self.right, self.left) if mirrored else (self.left, self.right)
        lane_map = None
        if self.lane_map is not None:
            lane_map = cv2.warpPerspective(
                self.lane_map,
                H,
                (width_px, height_px),
                flags=cv2.INTER_NEAREST,
                borderMode=cv2.BORDER_CONSTANT,
                borderValue=LANE_OFF,
            )
            if mirrored:  # the pixels moved already; the lane offsets change sign
                road = lane_map <= LANE_EGO + LANE_MAX_OFFSET
                lane_map[road] = 2 * LANE_EGO - lane_map[road]
        return FrameLabels(
            left=left,
            right=right,
            lane_count=self.lane_count,
            vp_px=(float(vp[0]), float(vp[1])),
            horizon=tuple(float(v) for v in hz),
            K=H @ self.K,
            R=self.R,
            camera_height_m=self.camera_height_m,
            hfov_deg=self.hfov_deg,
            yaw_deg=-self.yaw_deg if mirrored else self.yaw_deg,
            pitch_deg=self.pitch_deg,
            roll_deg=-self.roll_deg if mirrored else self.roll_deg,
            mount=self.mount,
            orientation=self.orientation,
            lateral_m=self.lateral_m,
            lane_width_m=self.lane_width_m,
            geo_valid=self.geo_valid,
            width_px=width_px,
            height_px=height_px,
            lane_map=lane_map,
        )

    def to_dict(self) -> dict:
        """JSON-ready dict (plain floats and lists), as written to ``labels.jsonl``."""
        return {
            "left": int(self.left),
            "right": int(self.right),
            "lane_count": int(self.lane_count),
            "vp": [float(self.vp_px[0]), float(self.vp_px[1])],
            "horizon": [float(v) for v in self.horizon],
            "K": np.asarray(self.K, dtype=float).tolist(),
            "R": np.asarray(self.R, dtype=float).tolist(),
            "camera_height_m": float(self.camera_height_m),
            "hfov_deg": float(self.hfov_deg),
            "yaw_deg": float(self.yaw_deg),
            "pitch_deg": float(self.pitch_deg),
            "roll_deg": float(self.roll_deg),
            "mount": self.mount,
            "orientation": self.orientation,
            "lateral_m": float(self.lateral_m),
            "lane_width_m": float(self.lane_width_m),
            "geo_valid": bool(self.geo_valid),
            "width": int(self.width_px),
            "height": int(self.height_px),
        }


# --------------------------------------------------------------------------------------
# labels


def _crossings(points: np.ndarray, c: np.ndarray, d: np.ndarray):
    """Where a polyline (N, 3) crosses, running forward along ``d``, the line through
    ``c`` square to ``d`` (2-D): a list of (lateral_m, point (3,), tangent (3,)) with
    ``lateral_m`` > 0 to the right (the label frame's ``x``)."""
    left, seg, t = section_crossings(points, c, d)
    out = []
    for lat, i, ti in zip(left.tolist(), seg.tolist(), t, strict=True):
        p = points[i] + ti * (points[i + 1] - points[i])
        tan = points[i + 1] - points[i]
        out.append((-lat, p, tan / np.linalg.norm(tan)))
    return out


def lane_labels(scene: Scene, camera: Camera, max_lateral_m: float = 40.0) -> dict:
    """Ego-lane counts and the lane frame at the camera, from geometry only.

    The ego lane is the lane containing the camera centre's ground point (a frame
    straddling a line takes the side the camera centre is on). The cross-section is the
    line through that point perpendicular to the nearest boundary; ``left`` counts the
    carriageway boundaries crossing it left of the camera, minus one, ``right`` likewise.
    Without a boundary on each side (intersection, off the road) the lane is unknown.
    Returns ``left, right, lane_count, dir (3,), normal (3,), ground_z, lateral_m,
    lane_width_m, geo_valid``.
    """
    c = camera.position_m[:2]
    best = None
    for b in scene.carriageway:
        p = b.points_m
        a, bb = p[:-1, :2], p[1:, :2]
        ab = bb - a
        t = np.clip(np.einsum("ij,ij->i", c - a, ab) / np.maximum((ab * ab).sum(1), 1e-12), 0, 1)
        q = a + ab * t[:, None]
        dist = np.linalg.norm(q - c, axis=1)
        i = int(np.argmin(dist))
        if best is None or dist[i] < best[0]:
            tan = p[i + 1] - p[i]
            best = (
                float(dist[i]),
                tan / np.linalg.norm(tan),
                float(p[i, 2] + t[i] * (p[i + 1, 2] - p[i, 2])),
            )
    if best is None:
        raise ValueError("scene has no carriageway boundaries")
    d2 = best[1][:2] / np.linalg.norm(best[1][:2])
    hits = []
    for b in scene.carriageway:
        cr = [h for h in _crossings(b.points_m, c, d2) if abs(h[0]) <= max_lateral_m]
        if cr:
            hits.append(min(cr, key=lambda h: abs(h[0])))
    hits.sort(key=lambda h: h[0])
    lats = np.array([h[0] for h in hits])
    n_left = int((lats < 0).sum())
    n_right = len(hits) - n_left
    known = scene.labels_known and n_left >= 1 and n_right >= 1
    if n_left >= 1 and n_right >= 1:
        hl, hr = hits[n_left - 1], hits[n_left]
        tan = hl[2] + hr[2]
        ground_z = 0.5 * (hl[1][2] + hr[1][2])
        lateral = -hl[0]
        width = hr[0] - hl[0]
    else:
        tan = best[1]
        ground_z = best[2]
        lateral = width = float("nan")
    d3 = tan / np.linalg.norm(tan)
    right3 = np.array([d3[1], -d3[0], 0.0])
    right3 /= np.linalg.norm(right3)
    n3 = np.cross(right3, d3)
    n3 /= np.linalg.norm(n3)
    return {
        "left": n_left - 1 if known else -1,
        "right": n_right - 1 if known else -1,
        "lane_count": len(hits) - 1 if known else -1,
        "dir": d3,
        "normal": n3,
        "ground_z": float(ground_z),
        "lateral_m": float(lateral),
        "lane_width_m": float(width),
        "geo_valid": True,
    }


def frame_labels(
    scene: Scene, camera: Camera, *, mount: str = "roof", orientation: str = "landscape"
) -> FrameLabels:
    """Exact labels of ``camera`` in ``scene`` (pixels of the rendered frame)."""
    g = lane_labels(scene, camera)
    d3, n3 = g["dir"], g["normal"]
    x3 = np.cross(d3, n3)
    B = np.stack([x3, d3, n3], axis=1)  # label frame -> scene frame (columns)
    R = camera.R @ B
    vp_h = camera.K @ R[:, 1]
    vp = vp_h[:2] / vp_h[2] if abs(vp_h[2]) > 1e-12 else np.array([np.nan, np.nan])
    hz = normalize_horizon(-np.linalg.inv(camera.K).T @ R[:, 2])
    yaw, pitch, roll = angles_from_rotation(R)
    return FrameLabels(
        left=g["left"],
        right=g["right"],
        lane_count=g["lane_count"],
        vp_px=(float(vp[0]), float(vp[1])),
        horizon=(float(hz[0]), float(hz[1]), float(hz[2])),
        K=camera.K.copy(),
        R=R,
        camera_height_m=float(camera.position_m[2] - g["ground_z"]),
        hfov_deg=camera.hfov_deg,
        yaw_deg=yaw,
        pitch_deg=pitch,
        roll_deg=roll,
        mount=mount,
        orientation=orientation,
        lateral_m=g["lateral_m"],
        lane_width_m=g["lane_width_m"],
        geo_valid=bool(vp_h[2] > 1e-9),
        width_px=camera.width_px,
        height_px=camera.height_px,
    )


def project_boundaries(
    scene: Scene,
    camera: Camera,
    H: np.ndarray | None = None,
    *,
    step_m: float = 1.0,
    max_dist_m: float = 150.0,
) -> list[np.ndarray]:
    """Carriageway boundaries as pixel polylines (n_i, 2) of the written image.

    Each boundary is resampled every ``step_m``, points behind the near plane or beyond
    ``max_dist_m`` are dropped, and ``H`` (crop/resize) is applied when given.
    """
    out = []
    for b in scene.carriageway:
        s = arc_length(b.points_m)
        at = np.arange(0.0, s[-1], step_m)
        p = np.stack([np.interp(at, s, b.points_m[:, i]) for i in range(3)], axis=1)
        pc = camera.to_camera(p)
        keep = (pc[:, 2] > 1.0) & (
            np.linalg.norm(p[:, :2] - camera.position_m[:2], axis=1) < max_dist_m
        )
        if keep.sum() < 2:
            out.append(np.zeros((0, 2)))
            continue
        uv = pc[keep] @ camera.K.T
        px = uv[:, :2] / uv[:, 2:3]
        out.append(transform_point(H, px) if H is not None else px)
    return out
