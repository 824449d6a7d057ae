"""Frames of the synthetic splits: single frames, fixed sets, a streaming dataset, and
lane-change sequences.

Frames rendered for the model go through ``model.geometry.crop_resize`` exactly as at
inference: the camera frame is rendered at a native size whose 3:2 centre crop is about
the input size, then cropped and resized; labels follow by the crop/resize homography.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, replace

import cv2
import numpy as np

from model.geometry import crop_resize, crop_resize_homography, to_normalized
from model.synth.augment import AugmentConfig, augment_frame
from model.synth.camera import Camera
from model.synth.generator import (
    GeneratedScene,
    make_map_scene,
    make_scene,
    place_lateral,
)
from model.synth.labels import LANE_EGO, LANE_MARK, LANE_MAX_OFFSET, FrameLabels, frame_labels
from model.synth.look import TRAIN_LOOKS, Look, check_look, sample_look
from model.synth.mounts import draw_cockpit
from model.synth.photometric import Photometric
from model.synth.render import Cockpit, RenderOptions, project_boundaries, render
from model.synth.road_frame import RoadFrame
from model.synth.scene import RoadStretch, Scene, SynthError
from model.synth.splits import (
    PARTS,
    SPLITS,
    frame_rng,
    frame_seed,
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


def _check_size(size_wh) -> tuple[int, int] | None:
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
    size_wh = _check_size(size_wh)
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
    size_wh = _check_size(size_wh)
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
    size_wh = _check_size(size_wh)
    setup = sample_map_setup(stretch, split, rng, size_wh, look=check_look(look))
    return render_setup(setup, rng, size_wh, with_lines=with_lines, dense=dense)


DENSE_CLASSES = 2 * LANE_MAX_OFFSET + 2
"""Classes of the dense lane target: ``k + 5`` for the lane ``k`` = -5..5 right of the ego
lane, and ``DENSE_CLASSES - 1`` for off the carriageway; -1 is ignored (markings, and
every cell of a frame whose ego lane is unknown)."""


def dense_targets(lane_map: np.ndarray, stride: int, known: bool) -> dict[str, np.ndarray]:
    """Training targets of a lane map at output ``stride``: ``dense_lane`` int64
    (H/s, W/s) classes (:data:`DENSE_CLASSES`), ``dense_mark`` float32 (H/s, W/s) the
    share of marking pixels in each cell."""
    h, w = lane_map.shape
    oh, ow = max(1, h // stride), max(1, w // stride)
    mark = cv2.resize(
        (lane_map == LANE_MARK).astype(np.float32), (ow, oh), interpolation=cv2.INTER_AREA
    )
    if not known:
        lane = np.full((oh, ow), -1, np.int64)
    else:
        near = cv2.resize(lane_map, (ow, oh), interpolation=cv2.INTER_NEAREST).astype(np.int64)
        lane = np.where(
            np.abs(near - LANE_EGO) <= LANE_MAX_OFFSET,
            near - LANE_EGO + LANE_MAX_OFFSET,
            DENSE_CLASSES - 1,
        )
        lane[near == LANE_MARK] = -1
    return {"dense_lane": lane, "dense_mark": mark.astype(np.float32)}


def _sample_fields(
    img_bgr: np.ndarray, lab: FrameLabels, occlusion: float, dense_stride: int | None = None
) -> dict:
    h, w = img_bgr.shape[:2]
    known = lab.left >= 0 and lab.right >= 0
    out = {
        "image": np.ascontiguousarray(img_bgr[..., ::-1].transpose(2, 0, 1)),
        "labels": np.array([lab.left, lab.right] if known else [-1, -1], dtype=np.int64),
        "vp": to_normalized(np.asarray(lab.vp_px), w, h).astype(np.float32),
        "horizon": np.asarray(lab.horizon[:2], dtype=np.float32),
        "geo_valid": bool(lab.geo_valid and np.all(np.isfinite(lab.vp_px))),
        "lane_count": np.int64(lab.lane_count),
        "occlusion": np.float32(occlusion),
    }
    if dense_stride is not None:
        if lab.lane_map is None:
            raise SynthError("dense targets asked for but the frame has no lane map")
        out.update(dense_targets(lab.lane_map, dense_stride, known))
    return out


def render_set(
    split: str,
    part: str,
    seed: int,
    count: int,
    input_size=(384, 256),
    *,
    look: str | None = None,
    stretches: list[RoadStretch] | None = None,
) -> dict[str, np.ndarray]:
    """``count`` frames of a split at the model input size, stacked (no augmentation).

    ``look`` renders one look family (None: the training mix); ``stretches`` puts frame
    ``i`` on map stretch ``i % len(stretches)`` with the split's camera.
    Returns ``image`` uint8 (N, 3, H, W) RGB, ``labels`` int64 (N, 2), ``vp`` float32
    (N, 2) normalised, ``horizon`` float32 (N, 2) unit normal in input pixels,
    ``geo_valid`` bool (N,), ``lane_count`` int64 (N,), ``occlusion`` float32 (N,).
    """
    if count < 1:
        raise SynthError(f"count must be at least 1, got {count}")
    size = _check_size(input_size)
    rows = []
    for i in range(count):
        if stretches:
            rng = frame_rng(f"map|{split}|{look}", part, seed, i)
            img, lab = render_map_frame(stretches[i % len(stretches)], split, rng, size, look=look)
        else:
            img, lab = render_frame(split, part, seed, i, size, look=look)
        rows.append(_sample_fields(img, lab, 0.0))
    return {k: np.stack([r[k] for r in rows]) for k in rows[0]}


def _mixture(splits: str | dict[str, float], check=get_recipe) -> tuple[list[str], np.ndarray]:
    if isinstance(splits, str):
        splits = {splits: 1.0}
    names = list(splits)
    for n in names:
        check(n)
    w = np.array([float(splits[n]) for n in names])
    if not len(w) or np.any(w < 0) or w.sum() <= 0:
        raise SynthError(f"weights must be non-negative with a positive sum, got {splits!r}")
    return names, w / w.sum()


try:  # torch is a hard dependency of model/, but keep the renderer importable without it
    from torch.utils.data import IterableDataset as _IterableDataset
except ImportError:  # pragma: no cover
    _IterableDataset = object


class SynthStream(_IterableDataset):
    """Endless stream of rendered training samples (``torch.utils.data.IterableDataset``).

    ``splits``: a split name or ``{name: weight}`` (the camera and scene recipes);
    ``looks``: a look family or ``{family: weight}`` (None: the training families of
    :data:`~model.synth.look.TRAIN_LOOKS`, uniformly); ``stretches`` and ``map_share``:
    that share of samples is drawn on a random real-map stretch instead of a generated
    road (with a split's camera and a look as above); ``part``: train/val/test; each
    worker renders the indices ``worker_id, worker_id + num_workers, ...`` of the stream
    seeded by ``(part, seed, epoch)``, so workers never repeat each other and runs are
    reproducible (with ``views_per_scene`` > 1 each scene is seen from that many cameras
    in a row: cheaper, less varied). ``dense_stride``: also yield the dense targets of
    :func:`dense_targets` at that output stride. Yields dicts of tensors: ``image`` uint8
    (3, H, W) RGB, ``labels`` long (2,), ``vp`` float32 (2,) normalised, ``horizon``
    float32 (2,), ``geo_valid`` bool, ``lane_count`` long, ``occlusion`` float32 (and
    ``dense_lane`` long, ``dense_mark`` float32). ``length`` bounds the stream.
    """

    def __init__(
        self,
        splits: str | dict[str, float],
        part: str = "train",
        seed: int = 0,
        input_size: tuple[int, int] = (384, 256),
        augment: bool = True,
        *,
        augment_config: AugmentConfig | None = None,
        length: int | None = None,
        views_per_scene: int = 1,
        looks: str | dict[str, float] | None = None,
        stretches: list[RoadStretch] | None = None,
        map_share: float = 0.0,
        dense_stride: int | None = None,
    ):
        super().__init__()
        if part not in PARTS:
            raise SynthError(f"unknown part {part!r}; expected one of {', '.join(PARTS)}")
        self.names, self.weights = _mixture(splits)
        self.look_names, self.look_weights = _mixture(
            {f: 1.0 for f in TRAIN_LOOKS} if looks is None else looks, check=check_look
        )
        if not 0.0 <= map_share <= 1.0:
            raise SynthError(f"map_share must be in [0, 1], got {map_share}")
        if map_share > 0 and not stretches:
            raise SynthError("map_share > 0 needs map stretches")
        self.stretches = list(stretches or [])
        self.map_share = float(map_share)
        self.part = part
        self.seed = int(seed)
        self.input_size = _check_size(input_size)
        self.augment = augment
        self.augment_config = augment_config or AugmentConfig()
        self.length = length
        if views_per_scene < 1:
            raise SynthError(f"views_per_scene must be at least 1, got {views_per_scene}")
        self.views_per_scene = int(views_per_scene)
        if dense_stride is not None and dense_stride < 1:
            raise SynthError(f"dense_stride must be at least 1, got {dense_stride}")
        self.dense_stride = dense_stride
        self.epoch = 0
        self._last: tuple | None = None

    def set_epoch(self, epoch: int) -> None:
        """Use another stretch of the stream (call between epochs)."""
        self.epoch = int(epoch)

    def sample(self, index: int) -> dict[str, np.ndarray]:
        """Sample ``index`` of the stream as numpy arrays (what ``__iter__`` converts).

        Index ``i`` is view ``i % views_per_scene`` of scene ``i // views_per_scene``;
        view 0 is the scene's own camera, later views redraw the camera only.
        """
        stream_seed = self.seed * 1_000_003 + self.epoch
        scene_idx, view = divmod(int(index), self.views_per_scene)
        mix = np.random.default_rng(frame_seed("mixture", self.part, stream_seed, scene_idx))
        split = self.names[int(mix.choice(len(self.names), p=self.weights))]
        look = self.look_names[int(mix.choice(len(self.look_names), p=self.look_weights))]
        on_map = self.map_share > 0 and mix.random() < self.map_share
        key = (split, look, on_map, scene_idx)
        rng = frame_rng(f"{split}|{look}|{int(on_map)}", self.part, stream_seed, scene_idx)
        if self._last is not None and self._last[0] == key:
            setup = self._last[1]
        else:
            if on_map:
                stretch = self.stretches[int(mix.integers(0, len(self.stretches)))]
                setup = sample_map_setup(stretch, split, rng, self.input_size, look=look)
            else:
                setup = sample_setup(split, rng, self.input_size, look=look)
            self._last = (key, setup)
        if view > 0:
            rng = np.random.default_rng(
                frame_seed(split, self.part, stream_seed, scene_idx * 4096 + view + 1)
            )
            setup = resample_view(setup, rng, self.input_size)
        dense = self.dense_stride is not None
        img, lab = render_setup(setup, rng, self.input_size, dense=dense)
        occ = 0.0
        if self.augment:
            img, lab, occ = augment_frame(img, lab, rng, self.augment_config)
        return _sample_fields(img, lab, occ, self.dense_stride)

    def __iter__(self):
        import torch

        info = torch.utils.data.get_worker_info()
        wid, nw = (info.id, info.num_workers) if info is not None else (0, 1)
        V = self.views_per_scene
        k = 0
        while True:
            scene_idx = wid + k * nw  # workers own whole scenes, so views reuse them
            first = scene_idx * V
            if self.length is not None and first >= self.length:
                return
            for i in range(first, first + V):
                if self.length is not None and i >= self.length:
                    break
                yield self._to_torch(self.sample(i), torch)
            k += 1

    @staticmethod
    def _to_torch(s: dict, torch) -> dict:
        out = {
            "image": torch.from_numpy(s["image"]),
            "labels": torch.from_numpy(s["labels"]),
            "vp": torch.from_numpy(s["vp"]),
            "horizon": torch.from_numpy(s["horizon"]),
            "geo_valid": torch.tensor(s["geo_valid"]),
            "lane_count": torch.tensor(int(s["lane_count"]), dtype=torch.long),
            "occlusion": torch.tensor(float(s["occlusion"]), dtype=torch.float32),
        }
        if "dense_lane" in s:
            out["dense_lane"] = torch.from_numpy(s["dense_lane"])
            out["dense_mark"] = torch.from_numpy(s["dense_mark"])
        return out


def lane_change_sequence(
    split: str = "mms-urban",
    seed: int = 0,
    frames: int = 21,
    size_wh: tuple[int, int] | None = None,
    *,
    part: str = "test",
    direction: int = 1,
) -> dict:
    """A lane change (paper Fig. 7): one scene, the camera moving across one lane line.

    The camera goes from the centre of a lane to the centre of its neighbour
    (``direction`` +1: to the right, -1: to the left) over ``frames`` frames; everything
    else (scene, lighting, noise) is fixed. Returns ``images`` (K, H, W, 3) uint8 BGR,
    ``labels`` (list of label dicts), ``lateral_m`` (K,) camera position right of the
    carriageway's left edge, ``line_m`` the crossed line's lateral position.
    """
    size_wh = _check_size(size_wh)
    if frames < 2:
        raise SynthError("a lane-change sequence needs at least 2 frames")
    for attempt in range(1000):
        rng = frame_rng(split, part, seed, 10_000_000 + attempt)
        setup = sample_setup(split, rng, size_wh)
        n = len(setup.offsets_m) - 1
        if n < 2:
            continue
        ego = (
            setup.ego_lane if setup.ego_lane + direction in range(n) else setup.ego_lane - direction
        )
        start = 0.5 * (setup.offsets_m[ego] + setup.offsets_m[ego + 1])
        tgt = 0.5 * (setup.offsets_m[ego + direction] + setup.offsets_m[ego + direction + 1])
        probe = camera_of(setup, start)
        if frame_labels(setup.scene, probe).lane_count != n:
            continue  # an intersection at the camera: no sequence here
        break
    else:  # pragma: no cover
        raise SynthError("could not draw a multi-lane scene")
    seed_state = rng.bit_generator.state
    lat = np.linspace(start, tgt, frames)
    images, labels = [], []
    for x in lat:
        r = np.random.default_rng()
        r.bit_generator.state = seed_state
        img, lab = render_setup(setup, r, size_wh, lateral_m=float(x))
        images.append(img)
        labels.append(lab.to_dict())
    line = setup.offsets_m[ego + (1 if direction > 0 else 0)]
    return {
        "images": np.stack(images),
        "labels": labels,
        "lateral_m": lat,
        "line_m": float(line),
        "split": split,
    }


__all__ = [
    "SPLITS",
    "FrameSetup",
    "SynthStream",
    "lane_change_sequence",
    "render_frame",
    "render_map_frame",
    "render_set",
    "sample_map_setup",
    "sample_frame",
    "sample_setup",
    "resample_view",
    "render_setup",
]
