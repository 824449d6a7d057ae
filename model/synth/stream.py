"""Training samples of the synthetic engine: the arrays the network trains on, as a fixed
set (:func:`render_set`) or an endless stream (:class:`SynthStream`), with the dense
lane targets (:func:`dense_targets`)."""

from __future__ import annotations

import cv2
import numpy as np

from model.geometry import to_normalized
from model.synth.augment import AugmentConfig, augment_frame
from model.synth.dataset import (
    check_size_wh,
    render_frame,
    render_map_frame,
    render_setup,
    resample_view,
    sample_map_setup,
    sample_setup,
)
from model.synth.labels import LANE_EGO, LANE_MARK, LANE_MAX_OFFSET, FrameLabels
from model.synth.look import TRAIN_LOOKS, check_look
from model.synth.scene import RoadStretch, SynthError
from model.synth.splits import PARTS, frame_rng, frame_seed, get_recipe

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


def sample_fields(
    img_bgr: np.ndarray, lab: FrameLabels, occlusion: float, dense_stride: int | None = None
) -> dict:
    """One frame as the arrays the network trains on (see :func:`render_set` for the
    keys), with the dense targets at ``dense_stride`` if given."""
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
    size = check_size_wh(input_size)
    rows = []
    for i in range(count):
        if stretches:
            rng = frame_rng(f"map|{split}|{look}", part, seed, i)
            img, lab = render_map_frame(stretches[i % len(stretches)], split, rng, size, look=look)
        else:
            img, lab = render_frame(split, part, seed, i, size, look=look)
        rows.append(sample_fields(img, lab, 0.0))
    return {k: np.stack([r[k] for r in rows]) for k in rows[0]}


def split_stretches(stretches, k: int, n_splits: int) -> list[RoadStretch] | None:
    """The stretches of the ``k``-th of ``n_splits`` splits when several splits draw from
    one list (every ``n_splits``-th, so the splits see different roads; all of them when
    the list is shorter than that). None or empty stays None."""
    if not stretches:
        return None
    return list(stretches[k::n_splits]) or list(stretches)


def render_mixed(
    split: str,
    part: str,
    seed: int,
    count: int,
    input_size=(384, 256),
    *,
    look: str | None = None,
    stretches: list[RoadStretch] | None = None,
    map_share: float = 0.0,
) -> dict[str, np.ndarray]:
    """``count`` frames of a split as :func:`render_set` stacks them, ``map_share`` of
    them (rounded) on ``stretches`` and the rest on generated roads, in that order: the
    mix a checkpoint trained with ``train.map_share`` saw. Without stretches every frame
    is on a generated road."""
    if not 0.0 <= map_share <= 1.0:
        raise SynthError(f"map_share must be in [0, 1], got {map_share}")
    n_map = int(round(count * map_share)) if stretches else 0
    sets = []
    if count - n_map > 0:
        sets.append(render_set(split, part, seed, count - n_map, input_size, look=look))
    if n_map > 0:
        sets.append(
            render_set(split, part, seed, n_map, input_size, look=look, stretches=stretches)
        )
    return {k: np.concatenate([s[k] for s in sets]) for k in sets[0]}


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
    seeded by ``(part, seed)``, so workers never repeat each other and runs are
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
        self.input_size = check_size_wh(input_size)
        self.augment = augment
        self.augment_config = augment_config or AugmentConfig()
        self.length = length
        if views_per_scene < 1:
            raise SynthError(f"views_per_scene must be at least 1, got {views_per_scene}")
        self.views_per_scene = int(views_per_scene)
        if dense_stride is not None and dense_stride < 1:
            raise SynthError(f"dense_stride must be at least 1, got {dense_stride}")
        self.dense_stride = dense_stride
        self._last: tuple | None = None

    def sample(self, index: int) -> dict[str, np.ndarray]:
        """Sample ``index`` of the stream as numpy arrays (what ``__iter__`` converts).

        Index ``i`` is view ``i % views_per_scene`` of scene ``i // views_per_scene``;
        view 0 is the scene's own camera, later views redraw the camera only.
        """
        stream_seed = self.seed * 1_000_003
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
        return sample_fields(img, lab, occ, self.dense_stride)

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
