"""Frames of the synthetic splits: the camera rig of a frame (:class:`FrameSetup`, drawn
for a split on a generated road or a map stretch) and rendering it to an image and labels.
Training arrays (fixed sets, the streaming dataset) are :mod:`model.synth.stream`;
lane-change sequences :mod:`model.synth.sequences`.

Frames rendered for the model go through ``model.geometry.crop_resize`` exactly as at
inference: the camera frame is rendered at a native size whose 3:2 centre crop is about
the input size, then cropped and resized; labels follow by the crop/resize homography.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, replace

import numpy as np

from model.geometry import crop_resize, crop_resize_homography
from model.synth.camera import Camera
from model.synth.generator import (
    GeneratedScene,
    make_map_scene,
    make_scene,
    place_lateral,
)
from model.synth.look import Look, check_look, sample_look
from model.synth.mounts import draw_cockpit
from model.synth.photometric import Photometric
from model.synth.render import Cockpit, RenderOptions, project_boundaries, render
from model.synth.road_frame import RoadFrame
from model.synth.scene import RoadStretch, Scene, SynthError
from model.synth.splits import (
    SPLITS,
    frame_rng,
    get_recipe,
    hfov_for,
    native_size,
)

log = logging.getLogger(__name__)


@dataclass(frozen=True, slots=True)
class FrameSetup:
    """Everything drawn for one frame before rendering (internal, for sequences)."""

    split: str
    scene: Scene
    road: RoadFrame
    look: Look
    offsets_m: np.ndarray
    ego_lane: int
    lateral_m: float
    height_m: float
    vehicle_yaw_deg: float
    mount_yaw_deg: float
    pitch_deg: float
    roll_deg: float
    hfov_deg: float
    size_wh: tuple[int, int]
    k1: float
    cockpit: Cockpit | None
    mount: str
    orientation: str
    stretch: RoadStretch | None = None

    @property
    def photometric(self) -> Photometric:
        return self.look.photometric


def sample_setup(
    split: str,
    rng: np.random.Generator,
    size_wh: tuple[int, int] | None = None,
    *,
    look: str | None = None,
) -> FrameSetup:
    """Draw the look, scene and camera of one frame of ``split`` (``look``: a family of
    :data:`~model.synth.look.LOOK_FAMILIES`, None mixes the training families)."""
    recipe = get_recipe(split)
    lk = sample_look(look, rng, recipe.scene)
    gen = make_scene(rng, recipe.scene, lk)
    return _with_camera(split, gen, lk, rng, size_wh)


def sample_map_setup(
    stretch: RoadStretch,
    split: str,
    rng: np.random.Generator,
    size_wh: tuple[int, int] | None = None,
    *,
    look: str | None = None,
) -> FrameSetup:
    """A frame on a real map's carriageway: ``stretch``'s geometry and ego lane, the
    camera of ``split``'s recipe, a look of ``look`` (None: mixed training families)."""
    recipe = get_recipe(split)
    lk = sample_look(look, rng, recipe.scene)
    gen = make_map_scene(rng, recipe.scene, lk, stretch)
    return _with_camera(split, gen, lk, rng, size_wh, ego=stretch.ego_lane, stretch=stretch)


def resample_view(
    setup: FrameSetup, rng: np.random.Generator, size_wh: tuple[int, int] | None = None
) -> FrameSetup:
    """Another view of the same scene and look: a new ego lane, lateral position,
    mount, extrinsics and field of view (cheap: the scene is not regenerated)."""
    gen = GeneratedScene(setup.scene, setup.road, setup.offsets_m, setup.look.sky_bgr, False)
    ego = setup.stretch.ego_lane if setup.stretch is not None else None
    return _with_camera(setup.split, gen, setup.look, rng, size_wh, ego=ego, stretch=setup.stretch)


def _with_camera(
    split: str,
    gen: GeneratedScene,
    look: Look,
    rng: np.random.Generator,
    size_wh,
    *,
    ego: int | None = None,
    stretch: RoadStretch | None = None,
) -> FrameSetup:
    recipe = get_recipe(split)
    cr = recipe.camera
    offsets_m = gen.offsets_m
    ego, x, straddle = place_lateral(rng, offsets_m, recipe.scene.lane_change_prob, ego=ego)
    aspect = cr.aspects[int(rng.integers(0, len(cr.aspects)))]
    w, h = native_size(cr, aspect, size_wh)
    hfov = hfov_for(cr, float(rng.uniform(*cr.hfov_long_range)), w, h)
    vyaw = float(
        rng.normal(0, 1.0)
        + ((1.0 if rng.random() < 0.5 else -1.0) * rng.uniform(2, 6) if straddle else 0.0)
    )
    myaw = float(rng.normal(0, cr.yaw_sigma))
    if cr.yaw_abs_range[1] > 0:
        myaw += float((1.0 if rng.random() < 0.5 else -1.0) * rng.uniform(*cr.yaw_abs_range))
    pitch = float(rng.uniform(*cr.pitch_range))
    roll = float(rng.normal(0, cr.roll_sigma) if cr.roll_sigma > 0 else 0.0)
    if cr.roll_range[1] > cr.roll_range[0]:
        roll += float(rng.uniform(*cr.roll_range))
    k1 = float(rng.uniform(*cr.k1_range)) if rng.random() < 0.5 else 0.0
    return FrameSetup(
        split=split,
        scene=gen.scene,
        road=gen.road,
        look=look,
        offsets_m=offsets_m,
        ego_lane=ego,
        lateral_m=x,
        height_m=float(rng.uniform(*cr.height_range_m)),
        vehicle_yaw_deg=vyaw,
        mount_yaw_deg=myaw,
        pitch_deg=pitch,
        roll_deg=roll,
        hfov_deg=hfov,
        size_wh=(w, h),
        k1=k1,
        cockpit=draw_cockpit(rng, cr.mount),
        mount=cr.mount,
        orientation=cr.orientation,
        stretch=stretch,
    )


def camera_of(setup: FrameSetup, lateral_m: float | None = None) -> Camera:
    """The camera of ``setup``, optionally moved to another lateral position (m)."""
    lat = setup.lateral_m if lateral_m is None else lateral_m
    pos = setup.road.point(0.0, lat)[0] + np.array([0.0, 0.0, setup.height_m])
    return Camera.from_pose(
        pos,
        setup.road.heading_deg(0.0) + setup.vehicle_yaw_deg,
        setup.pitch_deg,
        setup.roll_deg,
        setup.hfov_deg,
        setup.size_wh,
        mount_yaw_deg=setup.mount_yaw_deg,
        k1=setup.k1,
    )


def render_setup(
    setup: FrameSetup,
    rng: np.random.Generator,
    size_wh: tuple[int, int] | None = None,
    *,
    lateral_m: float | None = None,
    with_lines: bool = False,
    via_native: bool = False,
    dense: bool = False,
):
    """Render a setup: ``(image_bgr, FrameLabels)`` in pixels of the returned image,
    plus projected carriageway lines when ``with_lines``; ``dense`` fills
    ``FrameLabels.lane_map``.

    With ``size_wh`` the result is the model-input view: the native frame's 3:2 centre
    crop resized to ``size_wh`` (``model.geometry.crop_resize_homography``). By default
    that view is rendered directly, with intrinsics ``K' = H K`` and the output size,
    which is the same projection without rendering the cropped-away pixels;
    ``via_native`` renders the full native frame and applies ``crop_resize`` instead.
    """
    cam = camera_of(setup, lateral_m)
    H = None
    if size_wh is not None:
        ow, oh = int(size_wh[0]), int(size_wh[1])
        H = crop_resize_homography(cam.width_px, cam.height_px, ow, oh)
        if not via_native:
            cam = replace(cam, K=H @ cam.K, width_px=ow, height_px=oh)
    img, lab = render(
        setup.scene,
        cam,
        rng,
        setup.photometric,
        cockpit=setup.cockpit,
        mount=setup.mount,
        orientation=setup.orientation,
        options=RenderOptions.from_look(setup.look),
        dense=dense,
    )
    if size_wh is not None and via_native:
        img, H2 = crop_resize(img, ow, oh)
        lab = lab.transformed(H2, ow, oh)
    elif H is not None:
        H = None  # already rendered in output pixels
    if with_lines:
        return img, lab, project_boundaries(setup.scene, cam, H)
    return img, lab


def check_size_wh(size_wh) -> tuple[int, int] | None:
    """``size_wh`` as ``(width, height)`` ints (None stays None); a bad size is a
    ``SynthError``."""
    if size_wh is None:
        return None
    try:
        w, h = (int(v) for v in size_wh)
    except (TypeError, ValueError):
        raise SynthError(f"size must be two positive integers, got {size_wh!r}") from None
    if w < 8 or h < 8:
        raise SynthError(f"size must be at least 8x8, got {w}x{h}")
    return w, h


def sample_frame(
    split: str,
    rng: np.random.Generator,
    size_wh: tuple[int, int] | None = None,
    *,
    look: str | None = None,
):
    """One frame of ``split``: ``(image_bgr HxWx3 uint8, labels dict)``.

    Without ``size_wh`` the camera frame is returned at its native size (its own aspect,
    e.g. portrait); with it, the frame is centre-cropped to 3:2 and resized to ``size_wh``
    as the model's preprocessing does. Labels are those of ``labels.jsonl``.
    """
    size_wh = check_size_wh(size_wh)
    setup = sample_setup(split, rng, size_wh, look=check_look(look))
    img, lab = render_setup(setup, rng, size_wh)
    return img, lab.to_dict()


def render_frame(
    split: str,
    part: str,
    seed: int,
    index: int,
    size_wh=None,
    *,
    with_lines: bool = False,
    look: str | None = None,
    dense: bool = False,
):
    """Frame ``index`` of ``(split, part, seed)`` in ``look`` (None: the training mix):
    reproducible, byte-identical. Returns what :func:`render_setup` returns."""
    size_wh = check_size_wh(size_wh)
    rng = frame_rng(split if look is None else f"{split}|{check_look(look)}", part, seed, index)
    setup = sample_setup(split, rng, size_wh, look=look)
    return render_setup(setup, rng, size_wh, with_lines=with_lines, dense=dense)


def render_map_frame(
    stretch: RoadStretch,
    split: str,
    rng: np.random.Generator,
    size_wh=None,
    *,
    with_lines: bool = False,
    look: str | None = None,
    dense: bool = False,
):
    """A frame on a map stretch with ``split``'s camera in ``look``; as :func:`render_frame`."""
    size_wh = check_size_wh(size_wh)
    setup = sample_map_setup(stretch, split, rng, size_wh, look=check_look(look))
    return render_setup(setup, rng, size_wh, with_lines=with_lines, dense=dense)


__all__ = [
    "SPLITS",
    "FrameSetup",
    "render_frame",
    "render_map_frame",
    "sample_map_setup",
    "sample_frame",
    "sample_setup",
    "resample_view",
    "render_setup",
]
