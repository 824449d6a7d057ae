"""Lane-change sequences (the paper's Fig. 7): one scene, the camera moving across a line."""

from __future__ import annotations

import numpy as np

from model.synth.dataset import camera_of, check_size_wh, render_setup, sample_setup
from model.synth.labels import frame_labels
from model.synth.scene import SynthError
from model.synth.splits import frame_rng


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
    size_wh = check_size_wh(size_wh)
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
