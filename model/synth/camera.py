"""Pinhole camera with an explicit pose in the scene's metric frame.

Frames: scene/world ``x``, ``y`` on the ground, ``z`` up (metres); camera ``x`` right,
``y`` down, ``z`` forward (optical axis). ``R`` maps world to camera directions,
``p_cam = R (X - position_m)``, and pixels are ``u ~ K p_cam`` with pixel centres at
integer coordinates (principal point ``((W-1)/2, (H-1)/2)``), the convention of
``model.geometry``.

Angles: ``heading_deg`` clockwise from the frame's ``+y`` axis seen from above (north for
a map frame with ``x`` east, ``y`` north); ``pitch_deg > 0`` looks down; ``roll_deg > 0``
turns the camera clockwise about its optical axis as seen from behind it (the picture
then appears turned counter-clockwise).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from model.synth.scene import SynthError


def intrinsics(width_px: int, height_px: int, hfov_deg: float) -> np.ndarray:
    """K (3, 3) of a square-pixel pinhole with the given horizontal field of view."""
    if not 1.0 < hfov_deg < 179.0:
        raise SynthError(f"horizontal field of view must be in (1, 179) deg, got {hfov_deg}")
    f = (width_px / 2.0) / math.tan(math.radians(hfov_deg) / 2.0)
    return np.array(
        [[f, 0.0, (width_px - 1) / 2.0], [0.0, f, (height_px - 1) / 2.0], [0.0, 0.0, 1.0]]
    )


def rotation_from_angles(heading_deg: float, pitch_deg: float, roll_deg: float) -> np.ndarray:
    """World-to-camera rotation (3, 3) for the angles of the module docstring.

    ``R = R_roll @ R_pitch @ R_heading``; with all angles 0 the camera looks along ``+y``.
    """
    h, p, r = (math.radians(a) for a in (heading_deg, pitch_deg, roll_deg))
    r0 = np.array(
        [
            [math.cos(h), -math.sin(h), 0.0],  # camera x: right of the heading
            [0.0, 0.0, -1.0],  # camera y: down
            [math.sin(h), math.cos(h), 0.0],  # camera z: along the heading
        ]
    )
    rp = np.array(
        [[1.0, 0.0, 0.0], [0.0, math.cos(p), -math.sin(p)], [0.0, math.sin(p), math.cos(p)]]
    )
    rr = np.array(
        [[math.cos(r), math.sin(r), 0.0], [-math.sin(r), math.cos(r), 0.0], [0.0, 0.0, 1.0]]
    )
    return rr @ rp @ r0


def angles_from_rotation(R: np.ndarray) -> tuple[float, float, float]:
    """Inverse of :func:`rotation_from_angles`: ``(heading_deg, pitch_deg, roll_deg)``."""
    R = np.asarray(R, dtype=np.float64)
    z = R[2]
    pitch = math.asin(max(-1.0, min(1.0, -z[2])))
    heading = math.atan2(z[0], z[1])
    rest = R @ rotation_from_angles(math.degrees(heading), math.degrees(pitch), 0.0).T
    roll = math.atan2(rest[0, 1], rest[0, 0])
    return math.degrees(heading), math.degrees(pitch), math.degrees(roll)


@dataclass(frozen=True, slots=True)
class Camera:
    """Pinhole camera: ``K`` (3, 3), ``R`` world-to-camera (3, 3), ``position_m`` (3,).

    ``k1`` is an optional mild radial distortion applied to the rendered pixels
    (``r_d = r (1 + k1 r^2)`` in normalised coordinates); labels are of the ideal pinhole.
    ``vehicle_heading_deg`` is the heading of the car carrying the camera (the hood and
    A-pillars are attached to it); the camera's own heading may differ by a mount yaw.
    """

    K: np.ndarray
    R: np.ndarray
    position_m: np.ndarray
    width_px: int
    height_px: int
    k1: float = 0.0
    vehicle_heading_deg: float = 0.0
    vehicle_position_m: np.ndarray | None = None

    @classmethod
    def from_pose(
        cls,
        position_m: np.ndarray,
        heading_deg: float,
        pitch_deg: float,
        roll_deg: float,
        hfov_deg: float,
        size_wh: tuple[int, int],
        *,
        mount_yaw_deg: float = 0.0,
        k1: float = 0.0,
    ) -> Camera:
        """Camera at ``position_m`` (3,) in the scene frame on a vehicle heading
        ``heading_deg``; the camera looks ``mount_yaw_deg`` further clockwise (pan)."""
        w, h = int(size_wh[0]), int(size_wh[1])
        if w < 2 or h < 2:
            raise SynthError(f"image size must be at least 2x2, got {w}x{h}")
        pos = np.asarray(position_m, dtype=np.float64).reshape(3)
        return cls(
            K=intrinsics(w, h, hfov_deg),
            R=rotation_from_angles(heading_deg + mount_yaw_deg, pitch_deg, roll_deg),
            position_m=pos,
            width_px=w,
            height_px=h,
            k1=k1,
            vehicle_heading_deg=heading_deg,
            vehicle_position_m=pos,
        )

    @property
    def hfov_deg(self) -> float:
        return math.degrees(2.0 * math.atan((self.width_px / 2.0) / self.K[0, 0]))

    def project(self, points_m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Pixels (N, 2) and camera depth ``z`` (N,) of world points (N, 3)."""
        pc = (np.asarray(points_m, dtype=np.float64) - self.position_m) @ self.R.T
        z = pc[:, 2]
        uv = pc @ self.K.T
        with np.errstate(divide="ignore", invalid="ignore"):
            px = uv[:, :2] / uv[:, 2:3]
        return px, z

    def to_camera(self, points_m: np.ndarray) -> np.ndarray:
        """World points (N, 3) in camera coordinates (N, 3)."""
        return (np.asarray(points_m, dtype=np.float64) - self.position_m) @ self.R.T
