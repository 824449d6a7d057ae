"""The domain check: PPCA score, threshold choice, sidecar, the predictor's rejection."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from model import domain
from model.checkpoint import save_checkpoint
from model.domain import DomainCheck
from model.network import EgoLaneNet
from model.predictor import DEFAULT_WEIGHTS, EgoLanePredictor
from tests.model.tiny import tiny_config

torch.set_num_threads(1)


def _gaussian_features(n: int, c: int, seed: int) -> np.ndarray:
    # squares of a Gaussian: the check models sqrt(features), so these are Gaussian there
    rng = np.random.default_rng(seed)
    scales = np.linspace(2.0, 0.2, c)
    return (5.0 + rng.normal(size=(n, c)) * scales) ** 2


def test_domain_score__about_one_in_distribution_and_large_far_from_it():
    train = _gaussian_features(4000, 24, 0)
    check = domain.fit(train, components=6)
    inside = check.score(_gaussian_features(500, 24, 1))
    assert np.median(inside) == pytest.approx(1.0, abs=0.1)
    # the same spread around a mean moved by 3 (in sqrt units) on every channel
    far = (np.sqrt(_gaussian_features(500, 24, 2)) + 3.0) ** 2
    assert np.median(check.score(far)) > 2.0
    assert np.all(np.isfinite(check.score(np.zeros((1, 24)))))


def test_domain_fit__refuses_too_few_frames_and_bad_components():
    with pytest.raises(ValueError, match="more than"):
        domain.fit(_gaussian_features(5, 8, 0), components=4)
    with pytest.raises(ValueError, match="components"):
        domain.fit(_gaussian_features(50, 8, 0), components=8)


def test_choose_threshold__passes_the_floor_and_separates():
    rng = np.random.default_rng(0)
    a = rng.normal(1.0, 0.1, 1000)
    b = rng.normal(2.0, 0.1, 1000)
    t, info = domain.choose_threshold(a, b, min_pass=0.95)
    assert 1.15 < t < 1.85
    assert info["in_domain_pass"] >= 0.95 and info["corrupted_flagged"] > 0.99
    # overlapping sets: the floor wins over the best separation
    t2, info2 = domain.choose_threshold(a, a + 0.05, min_pass=0.99)
    assert info2["in_domain_pass"] >= 0.99 and t2 >= np.quantile(a, 0.99)


def test_corrupt__every_kind_keeps_shape_and_changes_the_frame():
    rng = np.random.default_rng(0)
    img = rng.integers(0, 256, (3, 32, 48), dtype=np.uint8)
    for kind in domain.CORRUPTIONS:
        out = domain.corrupt(img, kind, np.random.default_rng(1))
        assert out.shape == img.shape and out.dtype == np.uint8
        assert np.abs(out.astype(int) - img).mean() > 1.0, kind
    with pytest.raises(ValueError, match="unknown corruption"):
        domain.corrupt(img, "sunglasses", rng)


def test_domain_check__dict_round_trip_and_format_check():
    check = domain.fit(_gaussian_features(200, 8, 0), components=3).with_threshold(1.4)
    again = DomainCheck.from_dict(json.loads(json.dumps(check.to_dict())))
    x = _gaussian_features(10, 8, 5)
    np.testing.assert_allclose(again.score(x), check.score(x))
    assert again.threshold == 1.4
    with pytest.raises(ValueError):
        DomainCheck.from_dict({"format": "something else"})


def _tiny_weights(tmp_path, seed=0):
    cfg = tiny_config(evidence="softplus")
    torch.manual_seed(seed)
    net = EgoLaneNet(cfg).eval()
    return net, save_checkpoint(tmp_path / "w.pt", net, cfg, {"name": "t", "threshold": 1.0})


def test_predictor__out_of_domain_frame_is_rejected(tmp_path):
    net, w = _tiny_weights(tmp_path)
    rng = np.random.default_rng(0)
    images = rng.integers(0, 256, (40, 3, 64, 96), dtype=np.uint8)
    check = domain.fit(domain.network_features(net, images), components=4)
    img = rng.integers(0, 256, (64, 96, 3), dtype=np.uint8)

    # threshold 1: the paper's decision accepts everything; no check, no domain answer
    plain = EgoLanePredictor.from_pretrained(w).predict(img)
    assert plain.accepted and plain.in_domain is None and plain.domain_score is None

    domain.save(check.with_threshold(1e6), w)  # everything in domain
    p = EgoLanePredictor.from_pretrained(w).predict(img)
    assert p.in_domain is True and p.accepted and p.domain_score > 0
    domain.save(check.with_threshold(1e-6), w)  # nothing in domain
    q = EgoLanePredictor.from_pretrained(w).predict(img)
    assert q.in_domain is False and not q.accepted
    assert q.domain_score == pytest.approx(p.domain_score)
    # the ONNX backend computes the same score from its own features output
    o = EgoLanePredictor.from_pretrained(w, backend="onnx", intra_op_threads=1).predict(img)
    assert o.in_domain is False and o.domain_score == pytest.approx(q.domain_score, rel=1e-3)


def test_domain_sidecar__ignored_for_other_weights(tmp_path):
    net, w = _tiny_weights(tmp_path)
    feats = domain.network_features(net, np.zeros((20, 3, 64, 96), np.uint8) + 128)
    feats = feats + np.random.default_rng(0).normal(0, 0.01, feats.shape)
    side = domain.save(domain.fit(feats, components=2), w)
    assert side.name == "w.pt.domain.json"
    assert domain.load_sidecar(w) is not None
    _tiny_weights(tmp_path, seed=1)  # other weights at the same path
    assert domain.load_sidecar(w) is None
    assert EgoLanePredictor.from_pretrained(w).domain is None
    side.write_text("{not json")
    assert domain.load_sidecar(w) is None


def test_fit_domain_cli__writes_a_sidecar_the_predictor_uses(tmp_path):
    from service.cli import main

    _, w = _tiny_weights(tmp_path)
    report = tmp_path / "r.json"
    rc = main(
        [
            "fit-domain",
            "--weights",
            str(w),
            "--splits",
            "mms-urban",
            "--count",
            "16",
            "--components",
            "4",
            "--report",
            str(report),
        ]
    )
    assert rc == 0
    r = json.loads(report.read_text())
    assert r["threshold_choice"]["in_domain_pass"] >= domain.MIN_IN_DOMAIN_PASS
    assert set(r["scores"]) == {"fit", "train_looks", "held_out_look", "corrupted"}
    assert EgoLanePredictor.from_pretrained(w).domain.threshold == pytest.approx(r["threshold"])


def test_fit_domain_cli__bad_arguments_exit_2(tmp_path, capsys):
    from service.cli import main

    assert main(["fit-domain", "--splits", "nowhere"]) == 2
    assert main(["fit-domain", "--weights", str(tmp_path / "none.pt")]) == 2
    err = capsys.readouterr().err
    assert "unknown split" in err and "lanenav fit-domain:" in err


def test_shipped_domain_sidecar__fits_the_shipped_weights():
    side = domain.sidecar_path(DEFAULT_WEIGHTS)
    if not side.is_file():
        pytest.skip("no domain check shipped")
    if domain.load_sidecar(DEFAULT_WEIGHTS) is None:
        pytest.fail(f"{side} does not fit {DEFAULT_WEIGHTS}: run lanenav fit-domain")


def test_export_cli__the_onnx_file_carries_the_domain_check(tmp_path):
    from service.cli import main

    net, w = _tiny_weights(tmp_path)
    images = np.random.default_rng(0).integers(0, 256, (40, 3, 64, 96), dtype=np.uint8)
    domain.save(domain.fit(domain.network_features(net, images), components=4), w)
    out = tmp_path / "m.onnx"
    assert main(["export", "--format", "onnx", "--out", str(out), "--weights", str(w)]) == 0
    p = EgoLanePredictor.from_pretrained(out, backend="onnx", intra_op_threads=1)
    assert p.domain is not None  # from the file's own metadata: no sidecar beside it
    img = np.random.default_rng(1).integers(0, 256, (64, 96, 3), dtype=np.uint8)
    assert p.predict(img).in_domain is not None


def test_fit_rendered__map_share_puts_that_share_of_frames_on_map_stretches(monkeypatch):
    """The fitting frames are drawn as the training frames were: ``map_share`` of them on
    real road geometry (the stretches given), the rest procedural."""
    import model.synth.stream as synth
    from tests.model.synth_fingerprint import curved_stretch

    calls = []
    real_render_set = synth.render_set

    def spy(split, part, seed, count, size, *, look=None, stretches=None):
        calls.append((look, count, bool(stretches)))
        return real_render_set(split, part, seed, count, size, look=look, stretches=stretches)

    monkeypatch.setattr(synth, "render_set", spy)
    net = EgoLaneNet(tiny_config())
    fit = domain.fit_rendered(
        net, ["mms-urban"], 8, 2, components=2, stretches=[curved_stretch()], map_share=0.5
    )
    assert fit.check.info["map_share"] == 0.5
    on_maps = sum(c for _, c, m in calls if m)
    procedural = sum(c for _, c, m in calls if not m)
    assert on_maps == procedural == 4 + 2 + 2  # fit 8, then 4 + 4 reference frames, halved
    with pytest.raises(ValueError, match="needs map stretches"):
        domain.fit_rendered(net, ["mms-urban"], 8, 2, components=2, map_share=0.5)
