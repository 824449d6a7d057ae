"""Synthetic road-scene data engine: geometry, renderer, splits, datasets, augmentation.

See ``docs/INTERFACES.md`` (Synthetic scenes) and ``../shared/DESIGN.md`` (labels and the
eight splits). The geometry (:mod:`.scene`, :mod:`.camera`) is independent of the
procedural generator (:mod:`.generator`), so stretches of a real HD map can be rendered
with :func:`render` as well (:func:`scene_from_polylines`, :meth:`Camera.from_pose`).
"""

from model.synth.camera import Camera
from model.synth.dataset import render_frame, sample_frame
from model.synth.labels import FrameLabels, frame_labels, project_boundaries
from model.synth.look import HELD_OUT_LOOK, LOOK_FAMILIES, TRAIN_LOOKS, Look
from model.synth.photometric import Photometric
from model.synth.render import Cockpit, render
from model.synth.scene import (
    Billboard,
    Box,
    LaneBoundary,
    Marking,
    Scene,
    Shadow,
    Solid,
    Surface,
    SynthError,
    scene_from_polylines,
)
from model.synth.sequences import lane_change_sequence
from model.synth.splits import SPLITS
from model.synth.stream import SynthStream, render_mixed, render_set

__all__ = [
    "HELD_OUT_LOOK",
    "LOOK_FAMILIES",
    "SPLITS",
    "TRAIN_LOOKS",
    "Look",
    "Billboard",
    "Box",
    "Camera",
    "Cockpit",
    "FrameLabels",
    "LaneBoundary",
    "Marking",
    "Photometric",
    "Scene",
    "Shadow",
    "Solid",
    "Surface",
    "SynthError",
    "SynthStream",
    "frame_labels",
    "lane_change_sequence",
    "project_boundaries",
    "render",
    "render_frame",
    "render_mixed",
    "render_set",
    "sample_frame",
    "scene_from_polylines",
]
