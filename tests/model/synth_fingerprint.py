"""Fingerprints of a fixed set of rendered frames: the guard against silent data changes.

The shipped models were trained on this renderer, so a change of its output (a label, a
pixel, or how much of the random stream a frame consumes) is a change of the training
data and must be made on purpose. :func:`fingerprints` renders a fixed set of frames
(every split, every look family, map-stretch scenes, resampled views, the training
stream with augmentation, native and model-input sizes) and returns a SHA-256 digest per
frame of its labels, its dense lane map and its image. ``synth_fingerprints.json``
holds the digests of the renderer as of commit ``d50acce``; the test compares them.

Regenerate (only with a justified data change, and say so in the commit):
``PYTHONPATH=$PWD python tests/model/synth_fingerprint.py > tests/model/data/synth_fingerprints.json``
"""

from __future__ import annotations

import hashlib
import json
import math
import sys

import numpy as np

SIZE = (192, 128)


def curved_stretch(lanes: int = 3, ego: int = 1):
    """A left-curving three-lane carriageway heading north-east (map frame, m)."""
    from model.synth.scene import RoadStretch

    t = np.linspace(-0.05, 0.6, 120)
    radius = 300.0
    centre = np.column_stack([radius - radius * np.cos(t), radius * np.sin(t)])
    tang = np.column_stack([np.sin(t), np.cos(t)])
    right = np.column_stack([tang[:, 1], -tang[:, 0]])
    h = math.radians(45.0)
    rot = np.array([[math.cos(h), math.sin(h)], [-math.sin(h), math.cos(h)]])
    bounds = tuple(((centre + right * (3.5 * i - 1.75 * lanes)) @ rot.T) for i in range(lanes + 1))
    k = int(np.argmin(np.abs(t)))
    pos = 0.5 * (bounds[ego][k] + bounds[ego + 1][k])
    d = bounds[0][k + 1] - bounds[0][k]
    return RoadStretch(
        boundaries_m=bounds,
        markings=("solid",) + ("dashed",) * (lanes - 1) + ("solid",),
        position_m=pos,
        heading_deg=math.degrees(math.atan2(d[0], d[1])) % 360,
        ego_lane=ego,
        lane_count=lanes,
        lane_id="L1",
    )


def _digest(*parts: bytes) -> str:
    h = hashlib.sha256()
    for p in parts:
        h.update(p)
    return h.hexdigest()[:24]


def _frame_digests(img: np.ndarray, lab) -> dict[str, str]:
    out = {
        "labels": _digest(json.dumps(lab.to_dict(), sort_keys=True).encode()),
        "image": _digest(str(img.shape).encode(), np.ascontiguousarray(img).tobytes()),
    }
    if lab.lane_map is not None:
        out["lane_map"] = _digest(np.ascontiguousarray(lab.lane_map).tobytes())
    return out


def _sample_digests(s: dict) -> dict[str, str]:
    img = s.pop("image")
    parts = [f"{k}={np.asarray(v).tolist()!r}".encode() for k, v in sorted(s.items())]
    return {"labels": _digest(*parts), "image": _digest(np.ascontiguousarray(img).tobytes())}


def fingerprints() -> dict[str, dict[str, str]]:
    """``{frame name: {"labels" | "lane_map" | "image": digest}}`` of the fixed set."""
    from model.synth.dataset import (
        render_frame,
        render_map_frame,
        render_setup,
        resample_view,
        sample_frame,
    )
    from model.synth.look import LOOK_FAMILIES
    from model.synth.splits import SPLITS
    from model.synth.stream import SynthStream

    out: dict[str, dict[str, str]] = {}
    for split in SPLITS:
        for i in range(2):
            img, lab = render_frame(split, "train", 7, i, SIZE, dense=True)
            out[f"{split}/mixed/{i}"] = _frame_digests(img, lab)
        for look in LOOK_FAMILIES:
            img, lab = render_frame(split, "val", 3, 5, SIZE, look=look, dense=True)
            out[f"{split}/{look}/5"] = _frame_digests(img, lab)
    for split in ("mms-urban", "phone-vertical"):
        img, lab = sample_frame(split, np.random.default_rng(11))  # native size
        out[f"{split}/native"] = {
            "labels": _digest(json.dumps(lab, sort_keys=True).encode()),
            "image": _digest(str(img.shape).encode(), img.tobytes()),
        }
    stretch = curved_stretch()
    for i, split in enumerate(("mms-urban", "phone-horizontal", "phone-pan", "mms-rural") * 2):
        img, lab = render_map_frame(stretch, split, np.random.default_rng(i), SIZE, dense=True)
        out[f"map/{split}/{i}"] = _frame_digests(img, lab)
    rng = np.random.default_rng(5)
    from model.synth.dataset import sample_setup

    setup = sample_setup("phone-tilt", rng, SIZE)
    for v in range(3):
        view = resample_view(setup, rng, SIZE)
        img, lab = render_setup(view, rng, SIZE, dense=True)
        out[f"views/phone-tilt/{v}"] = _frame_digests(img, lab)
    stream = SynthStream(
        {"mms-urban": 2.0, "phone-horizontal": 1.0, "phone-pan": 1.0},
        seed=4,
        input_size=SIZE,
        stretches=[stretch],
        map_share=0.3,
        dense_stride=4,
        views_per_scene=2,
    )
    for i in range(12):
        out[f"stream/{i}"] = _sample_digests(stream.sample(i))
    return out


if __name__ == "__main__":
    json.dump(fingerprints(), sys.stdout, indent=1, sort_keys=True)
    sys.stdout.write("\n")
