"""Paint visibility of the look families (``model.synth.visibility``).

The statistic is checked on closed-form images first (a painted stripe of known
contrast on a flat road), then used to bound the share of frames whose paint cannot be
seen in every training family: the data bug the 2026.12.17 looks fixed.
"""

from __future__ import annotations

import numpy as np
import pytest

from model.synth.dataset import render_frame
from model.synth.labels import LANE_EGO, LANE_MARK, LANE_OFF
from model.synth.look import TRAIN_LOOKS
from model.synth.splits import SPLITS
from model.synth.visibility import INVISIBLE_CONTRAST, frame_visibility, luma, summarise


def look_visibility(
    look: str, count: int, seed: int, size_wh=(192, 128), split: str | None = None
) -> dict[str, float]:
    """:func:`summarise` over ``count`` frames of ``look`` (splits cycled when None)."""
    names = [split] if split else list(SPLITS)
    rows = []
    for i in range(count):
        img, lab = render_frame(
            names[i % len(names)], "val", seed, i, size_wh, look=look, dense=True
        )
        rows.append(frame_visibility(img, lab.lane_map))
    return summarise(rows)


def _stripe(road: int, paint: int) -> tuple[np.ndarray, np.ndarray]:
    img = np.full((40, 60, 3), road, np.uint8)
    lanes = np.full((40, 60), LANE_OFF, np.uint8)
    lanes[20:, :] = LANE_EGO
    lanes[20:, 28:32] = LANE_MARK
    img[20:, 28:32] = paint
    img[:20] = 250  # sky, ignored
    return img, lanes


def test_luma_of_grey_is_grey():
    img = np.full((2, 2, 3), 77, np.uint8)
    assert np.allclose(luma(img), 77.0, atol=1e-3)


def test_contrast_and_darkness_closed_form():
    v = frame_visibility(*_stripe(60, 200))
    assert v.road_luma == pytest.approx(60.0, abs=1e-3)
    assert v.paint_contrast == pytest.approx(140.0, abs=1e-3)
    assert v.road_noise == pytest.approx(0.0, abs=1e-6)
    assert v.paint_visible and not v.dark
    v = frame_visibility(*_stripe(10, 10 + int(INVISIBLE_CONTRAST) - 2))
    assert not v.paint_visible and v.dark


def test_no_road_and_no_paint_are_nan_not_errors():
    img, lanes = _stripe(60, 200)
    assert np.isnan(frame_visibility(img, np.full_like(lanes, LANE_OFF)).road_luma)
    lanes[lanes == LANE_MARK] = LANE_EGO
    v = frame_visibility(img, lanes)
    assert np.isfinite(v.road_luma) and np.isnan(v.paint_contrast)
    with pytest.raises(ValueError, match="differ"):
        frame_visibility(img, lanes[:10])


@pytest.mark.parametrize("family", TRAIN_LOOKS)
def test_training_families_show_their_paint(family):
    """At most 6 % of a family's frames with paint in view may have paint below the
    visibility contrast (the same 96 frames before the fix: photo 8.6 %, wild 8.6 %;
    after: 4.3 % and 2.2 %)."""
    s = look_visibility(family, 96, seed=7)
    assert s["invisible"] <= 0.06, s
    assert s["median_contrast"] >= 25.0, s
