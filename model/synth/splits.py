"""The eight synthetic splits of ``../shared/DESIGN.md`` as fixed recipes, and seeding.

Each frame is drawn from its own generator seeded by hashing ``(split, part, seed,
index)``, so train/val/test are disjoint streams and any frame can be re-rendered alone
(byte-identical).
"""

from __future__ import annotations

import hashlib
import math
from dataclasses import dataclass, field, replace

import numpy as np

from model.synth.generator import SceneRecipe
from model.synth.scene import SynthError

PARTS = ("train", "val", "test")


@dataclass(frozen=True, slots=True)
class CameraRecipe:
    """Camera distributions. Angles in degrees; ``yaw_abs_range`` draws a pan of either
    sign with that magnitude (added to ``yaw_sigma`` noise); ``hfov_long_range`` is the
    field of view across the frame's longer side."""

    mount: str = "roof"  # roof | dashboard | windscreen
    orientation: str = "landscape"  # landscape | portrait
    height_range_m: tuple[float, float] = (2.0, 2.4)
    hfov_long_range: tuple[float, float] = (60.0, 100.0)
    aspects: tuple[tuple[int, int], ...] = ((16, 9), (16, 10), (2, 1), (4, 3))
    pitch_range: tuple[float, float] = (-1.0, 3.0)
    yaw_sigma: float = 1.5
    yaw_abs_range: tuple[float, float] = (0.0, 0.0)
    roll_sigma: float = 0.7
    roll_range: tuple[float, float] = (0.0, 0.0)
    k1_range: tuple[float, float] = (0.0, 0.0)
    native_long_px: int = 640


@dataclass(frozen=True, slots=True)
class SplitRecipe:
    name: str
    camera: CameraRecipe
    scene: SceneRecipe = field(default_factory=SceneRecipe)


_CITY = SceneRecipe()
_DASH = CameraRecipe(
    mount="dashboard",
    height_range_m=(1.1, 1.4),
    hfov_long_range=(63.0, 82.0),
    aspects=((16, 9), (4, 3)),
    pitch_range=(-3.0, 8.0),
    yaw_sigma=3.0,
    roll_sigma=2.0,
    k1_range=(-0.04, 0.0),
)

SPLIT_RECIPES: dict[str, SplitRecipe] = {
    "mms-urban": SplitRecipe(
        "mms-urban", CameraRecipe(), replace(_CITY, lanes_range=(2, 6), traffic_density=0.6)
    ),
    "mms-suburban": SplitRecipe(
        "mms-suburban",
        CameraRecipe(),
        replace(
            _CITY,
            env="suburban",
            lanes_range=(1, 6),
            lane_width_range_m=(3.3, 3.8),
            traffic_density=0.35,
            asphalt_palette=((100, 96, 92), (78, 80, 84), (112, 110, 104)),
            building_palette=((150, 190, 220), (170, 200, 210), (120, 150, 190), (200, 210, 215)),
            ground_palette=((60, 130, 95), (70, 140, 110), (55, 115, 85)),
            sky_palette=(((240, 230, 210), (220, 160, 90)), ((232, 232, 228), (200, 180, 150))),
            centre_line=("double_solid", "solid"),
            centre_yellow_prob=0.5,
        ),
    ),
    "mms-rural": SplitRecipe(
        "mms-rural",
        CameraRecipe(),
        replace(
            _CITY,
            env="rural",
            lanes_range=(1, 4),
            opposite_prob=0.7,
            opposite_lanes_range=(1, 2),
            wear_range=(0.3, 0.85),
            traffic_density=0.15,
            intersection_prob=0.1,
            in_intersection_prob=0.02,
            crosswalk_prob=0.05,
            arrow_prob=0.1,
            dash_gap_options_m=((3.0, 9.0), (6.0, 12.0), (4.0, 8.0)),
            asphalt_palette=((90, 92, 96), (105, 108, 110), (75, 78, 80)),
            ground_palette=((60, 120, 110), (70, 135, 140), (50, 105, 90), (80, 140, 150)),
            centre_line=("solid", "dashed", "double_solid"),
        ),
    ),
    "phone-horizontal": SplitRecipe("phone-horizontal", _DASH, _CITY),
    "phone-vertical": SplitRecipe(
        "phone-vertical",
        replace(
            _DASH, orientation="portrait", aspects=((16, 9), (4, 3)), hfov_long_range=(65.0, 80.0)
        ),
        _CITY,
    ),
    "phone-front": SplitRecipe(
        "phone-front",
        replace(
            _DASH,
            mount="windscreen",
            height_range_m=(1.25, 1.45),
            pitch_range=(-2.0, 4.0),
            yaw_sigma=1.5,
            roll_sigma=1.0,
        ),
        _CITY,
    ),
    "phone-pan": SplitRecipe("phone-pan", replace(_DASH, yaw_abs_range=(15.0, 35.0)), _CITY),
    "phone-tilt": SplitRecipe(
        "phone-tilt",
        replace(_DASH, pitch_range=(0.0, 25.0), roll_sigma=0.0, roll_range=(-25.0, 25.0)),
        _CITY,
    ),
}

SPLITS: tuple[str, ...] = tuple(SPLIT_RECIPES)


def get_recipe(split: str) -> SplitRecipe:
    try:
        return SPLIT_RECIPES[split]
    except KeyError:
        raise SynthError(f"unknown split {split!r}; expected one of {', '.join(SPLITS)}") from None


def frame_seed(split: str, part: str, seed: int, index: int) -> int:
    """64-bit seed of one frame: a hash of ``(split, part, seed, index)``."""
    if part not in PARTS:
        raise SynthError(f"unknown part {part!r}; expected one of {', '.join(PARTS)}")
    h = hashlib.blake2b(
        f"lanenav-synth|{split}|{part}|{int(seed)}|{int(index)}".encode(), digest_size=8
    )
    return int.from_bytes(h.digest(), "little")


def frame_rng(split: str, part: str, seed: int, index: int) -> np.random.Generator:
    return np.random.default_rng(frame_seed(split, part, seed, index))


def native_size(
    cam: CameraRecipe, aspect: tuple[int, int], size_wh: tuple[int, int] | None
) -> tuple[int, int]:
    """Render size (W, H) of the camera frame.

    Without ``size_wh`` the longer side is ``cam.native_long_px``. With an output size the
    frame is sized so that its 3:2 centre crop (``model.geometry.crop_box_3x2``) is about
    ``size_wh``, so the later ``crop_resize`` hardly resamples.
    """
    a = aspect[0] / aspect[1]
    if cam.orientation == "portrait":
        a = 1.0 / a
    if size_wh is None:
        long = cam.native_long_px
        return (long, max(2, round(long / a))) if a >= 1 else (max(2, round(long * a)), long)
    ow, oh = size_wh
    if a > 1.5:
        return max(2, round(a * oh)), oh
    return ow, max(2, round(ow / a))


def hfov_for(cam: CameraRecipe, long_deg: float, w: int, h: int) -> float:
    """Horizontal fov (deg) of a ``w x h`` frame whose longer side spans ``long_deg``."""
    if w >= h:
        return long_deg
    return math.degrees(2 * math.atan(math.tan(math.radians(long_deg) / 2) * w / h))
