"""The shipped default model: loads with no arguments, answers sanely, ONNX agrees."""

import numpy as np
import pytest

from model import EgoLanePredictor
from model.predictor import DEFAULT_WEIGHTS


def test_shipped_model__loads_with_no_arguments_and_is_small():
    assert DEFAULT_WEIGHTS.stat().st_size < 25 * 1024 * 1024
    p = EgoLanePredictor.from_pretrained()
    assert p.name == "egolane-lite" and p.config.evidence == "softplus"
    assert 0.0 < p.threshold <= 1.0
    assert p.meta["training_data"]["synthetic_splits"]  # the card's data description


def test_shipped_model__predicts_rendered_test_frames_better_than_chance():
    from model.synth import render_frame

    p = EgoLanePredictor.from_pretrained()
    right = 0
    for i in range(24):
        img, lab = render_frame("mms-urban", "test", 4242, i, (576, 384))
        pred = p.predict(img)
        assert np.isfinite(pred.uncertainty["left"]) and np.isfinite(pred.vanishing_point_px).all()
        label = lab.left if pred.head == "left" else lab.right
        right += int(label == pred.index)
    # chance for a 3-class head is at most ~1/3 (labels >= 3 can never be matched)
    assert right / 24 > 0.5


def test_shipped_model__onnx_agrees_with_torch():
    t = EgoLanePredictor.from_pretrained(backend="torch")
    o = EgoLanePredictor.from_pretrained(backend="onnx", intra_op_threads=1)
    rng = np.random.default_rng(3)
    for _ in range(3):
        img = rng.integers(0, 256, (256, 384, 3), dtype=np.uint8)
        a, b = t.predict(img), o.predict(img)
        for head in ("left", "right"):
            np.testing.assert_allclose(a.probs[head], b.probs[head], atol=1e-4)
            assert a.uncertainty[head] == pytest.approx(b.uncertainty[head], abs=1e-4)
