"""Calibration of the camera lane likelihood: evidence scaling, fit, ECE, sidecar storage."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
import torch

from model import calibration, sidecar
from model.calibration import Calibration, fit, reliability, scale_evidence
from model.checkpoint import save_checkpoint
from model.fusion import fuse_heads, fuse_heads_batch
from model.network import EgoLaneNet
from tests.model.tiny import tiny_config


def test_fuse_heads_batch__equals_fuse_heads_row_by_row() -> None:
    rng = np.random.default_rng(0)
    p = rng.dirichlet(np.ones(3), size=(20, 2))
    u = rng.uniform(0, 1, size=(20, 2))
    for n in (1, 2, 3, 5):
        got = fuse_heads_batch(p, u, n)
        want = [fuse_heads(p[i, 0], p[i, 1], u[i, 0], u[i, 1], n) for i in range(20)]
        np.testing.assert_allclose(got, want, atol=1e-12)


def test_scale_evidence__known_values_and_identity() -> None:
    # evidence (4, 1, 1): alpha (5, 2, 2), S 9 -> p (5/9, 2/9, 2/9), u 1/3
    p = np.array([5 / 9, 2 / 9, 2 / 9])
    p1, u1 = scale_evidence(p, np.array(1 / 3), 1.0)
    np.testing.assert_allclose(p1, p)
    assert float(u1) == pytest.approx(1 / 3)
    # halved evidence (2, .5, .5): alpha (3, 1.5, 1.5), S 6 -> p (.5, .25, .25), u .5
    p2, u2 = scale_evidence(p, np.array(1 / 3), 0.5)
    np.testing.assert_allclose(p2, [0.5, 0.25, 0.25])
    assert float(u2) == pytest.approx(0.5)


def test_reliability__closed_form_ece() -> None:
    dists = [np.array([0.95, 0.05])] * 4 + [np.array([0.35, 0.65])] * 2
    truth = np.array([0, 0, 0, 1, 1, 0])  # bin 0.9-1: acc 3/4 at 0.95; bin 0.6-0.7: 1/2 at .65
    r = reliability(dists, truth)
    assert r["ece"] == pytest.approx(4 / 6 * 0.2 + 2 / 6 * 0.15)
    assert r["top_lane_accuracy"] == pytest.approx(4 / 6)


def _synthetic(n: int, s0: float, t0: float, seed: int):
    """Heads with random evidence and true lanes drawn from the calibrated distribution
    of ``(s0, t0)``: the fit must find those back."""
    rng = np.random.default_rng(seed)
    ev = rng.gamma(1.0, 3.0, size=(n, 2, 3))
    alpha = ev + 1
    probs = alpha / alpha.sum(-1, keepdims=True)
    unc = 3 / alpha.sum(-1)
    counts = rng.integers(2, 6, n)
    dists = Calibration(s0, t0)._apply(probs, unc, counts)
    truth = np.array([rng.choice(len(d), p=d) for d in dists])
    return probs, unc, counts, truth


@pytest.mark.parametrize(("s0", "t0"), [(0.25, 1.8), (3.0, 0.5)])
def test_fit__recovers_a_known_calibration_and_lowers_nll(s0: float, t0: float) -> None:
    probs, unc, counts, truth = _synthetic(2000, s0, t0, seed=1)
    cal = fit(probs, unc, counts, truth)
    # the two parameters trade off along a ridge: compare likelihoods and distributions
    true = Calibration(s0, t0)._apply(probs, unc, counts)
    got = cal._apply(probs, unc, counts)
    before = calibration.nll(Calibration()._apply(probs, unc, counts), truth)
    after = calibration.nll(got, truth)
    assert after <= calibration.nll(true, truth) + 1e-4  # as good as the truth (it is the MLE)
    assert after < before - 0.02
    assert np.mean([np.abs(a - b).max() for a, b in zip(got, true, strict=True)]) < 0.03
    assert cal._nll(probs, unc, counts, truth) == pytest.approx(after, rel=1e-9)


def test_lane_likelihood__identity_is_the_fusion() -> None:
    probs = {"left": (0.7, 0.2, 0.1), "right": (0.2, 0.2, 0.6)}  # alpha (7,2,1), (1,1,3)
    unc = {"left": 0.3, "right": 0.6}
    got = Calibration().lane_likelihood(probs, unc, 4)
    np.testing.assert_allclose(got, fuse_heads(probs["left"], probs["right"], 0.3, 0.6, 4))
    sharp = Calibration(1.0, 0.5).lane_likelihood(probs, unc, 4)
    assert sharp.max() > got.max() and sharp.sum() == pytest.approx(1.0)


def test_calibration__rejects_bad_values_and_reads_meta() -> None:
    with pytest.raises(ValueError):
        Calibration(0.0, 1.0)
    with pytest.raises(ValueError):
        Calibration(1.0, math.nan)
    assert Calibration.from_meta({}).is_identity
    assert Calibration.from_meta({"calibration": {"format": "other"}}).is_identity
    c = Calibration(0.5, 2.0, {"x": 1})
    assert Calibration.from_meta({"calibration": c.to_dict()}) == c


def test_sidecar__predictor_loads_it_and_ignores_one_for_other_weights(tmp_path) -> None:
    from model.predictor import EgoLanePredictor

    cfg = tiny_config(evidence="softplus")
    torch.manual_seed(0)
    w = save_checkpoint(tmp_path / "w.pt", EgoLaneNet(cfg), cfg, {"name": "t"})
    assert "calibration" not in EgoLanePredictor.from_pretrained(w).meta  # missing: identity
    cal = Calibration(0.5, 1.5, {"fit_frames": 10})
    side = calibration.save(cal, w)
    assert side.name == "w.pt.calibration.json"
    meta = EgoLanePredictor.from_pretrained(w).meta
    assert Calibration.from_meta(meta) == cal
    # other weights at the same path: the sidecar no longer fits and is ignored
    torch.manual_seed(1)
    save_checkpoint(w, EgoLaneNet(cfg), cfg, {"name": "t"})
    assert "calibration" not in EgoLanePredictor.from_pretrained(w).meta
    side.write_text("{not json")
    assert calibration.load_sidecar(w) is None
    d = cal.to_dict() | {"weights_sha256": sidecar.file_sha256(w)}
    side.write_text(json.dumps(d))
    assert calibration.load_sidecar(w) == cal


def test_shipped_sidecar__fits_the_shipped_weights() -> None:
    from model.predictor import DEFAULT_WEIGHTS

    side = calibration.sidecar_path(DEFAULT_WEIGHTS)
    if not side.is_file():
        pytest.skip("no calibration shipped")
    if calibration.load_sidecar(DEFAULT_WEIGHTS) is None:
        pytest.fail(f"{side} does not fit {DEFAULT_WEIGHTS}: run lanenav calibrate")


def test_validation_outputs__map_share_of_each_split_on_map_stretches(monkeypatch) -> None:
    """The calibration frames are drawn as the training frames were: ``map_share`` of
    each split's frames on real road geometry (the stretches given), the rest on
    generated roads; without stretches every frame is generated."""
    import model.synth.stream as stream
    from tests.model.synth_fingerprint import curved_stretch

    calls = []
    real_render_set = stream.render_set

    def spy(split, part, seed, count, size, *, look=None, stretches=None):
        calls.append((split, part, count, bool(stretches)))
        return real_render_set(split, part, seed, count, size, look=look, stretches=stretches)

    monkeypatch.setattr(stream, "render_set", spy)
    net = EgoLaneNet(tiny_config()).eval()
    size = (net.cfg.input_width, net.cfg.input_height)
    vo = calibration.validation_outputs(
        net, ["mms-urban", "phone-pan"], 6, 1, size, stretches=[curved_stretch()], map_share=0.5
    )
    assert len(vo.true_lane) == 12 and list(vo.split) == ["mms-urban"] * 6 + ["phone-pan"] * 6
    assert sorted(calls) == sorted(
        [(sp, "val", 3, m) for sp in ("mms-urban", "phone-pan") for m in (False, True)]
    )
    calls.clear()
    calibration.validation_outputs(net, ["mms-urban"], 6, 1, size, map_share=0.5)
    assert calls == [("mms-urban", "val", 6, False)]
