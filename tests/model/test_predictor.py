"""EgoLanePredictor (torch and ONNX backends), ONNX export parity, geometry mapping."""

from __future__ import annotations

import numpy as np
import onnx
import pytest
import torch

from model import geometry
from model.checkpoint import save_checkpoint
from model.config import ModelConfig
from model.errors import CheckpointError, UnsupportedImageError, WeightsNotFoundError
from model.network import EgoLaneNet
from model.onnx_backend import OnnxBackend, export_onnx, export_onnx_bytes
from model.predictor import EgoLanePredictor, LanePrediction
from tests.model.tiny import tiny_config

torch.set_num_threads(1)

TINY = tiny_config(evidence="softplus")


def _net(cfg: ModelConfig = TINY, seed: int = 0, vp_bias=(0.2, -0.4), normal=(0.3, 1.0)):
    torch.manual_seed(seed)
    net = EgoLaneNet(cfg).eval()
    if cfg.use_vpl:  # a known, input-independent geometry output to check the mapping
        with torch.no_grad():
            net.geometry_head.weight.zero_()
            net.geometry_head.bias.copy_(torch.tensor([*vp_bias, *normal]))
    return net


@pytest.fixture(scope="module")
def ckpt(tmp_path_factory):
    path = tmp_path_factory.mktemp("w") / "tiny.pt"
    return save_checkpoint(path, _net(), TINY, {"name": "tiny", "version": "3"})


def test_from_pretrained__default_missing_is_weights_not_found(tmp_path, monkeypatch):
    import model.predictor

    monkeypatch.setattr(model.predictor, "DEFAULT_WEIGHTS", tmp_path / "default.pt")
    with pytest.raises(WeightsNotFoundError, match="default weights .* are missing"):
        EgoLanePredictor.from_pretrained()


def test_from_pretrained__missing_path(tmp_path):
    with pytest.raises(WeightsNotFoundError):
        EgoLanePredictor.from_pretrained(tmp_path / "none.pt")


def test_predict__torch_fields_and_invariants(ckpt):
    pred = EgoLanePredictor.from_pretrained(ckpt, threshold=0.9)
    assert (pred.name, pred.version, pred.threshold, pred.config) == ("tiny", "3", 0.9, TINY)
    rng = np.random.default_rng(0)
    img = rng.integers(0, 255, (480, 640, 3), dtype=np.uint8)
    p = pred.predict(img)
    assert isinstance(p, LanePrediction)
    assert p.head in ("left", "right") and 0 <= p.index < 3
    for head in ("left", "right"):
        assert len(p.probs[head]) == 3 and sum(p.probs[head]) == pytest.approx(1.0)
        assert 0.0 < p.uncertainty[head] <= 1.0
    u = p.uncertainty
    assert p.head == ("right" if u["right"] < u["left"] else "left")
    assert p.index == int(np.argmax(p.probs[p.head]))
    assert p.accepted == (u[p.head] <= 0.9)
    assert pred.predict_batch([]) == []


def test_predict__vp_and_horizon_in_original_pixels(ckpt):
    pred = EgoLanePredictor.from_pretrained(ckpt)
    img = np.zeros((480, 640, 3), np.uint8)  # 4:3 -> crop rows 53..479 (640 x 427)
    p = pred.predict(img)
    h = geometry.crop_resize_homography(640, 480, 96, 64)
    vp_in = geometry.from_normalized(np.array([0.2, -0.4]), 96, 64)
    # Independent check: the returned point maps to the predicted input-pixel VP under H.
    np.testing.assert_allclose(geometry.transform_point(h, p.vanishing_point_px), vp_in, atol=1e-6)
    line = np.array(p.horizon)
    assert np.hypot(line[0], line[1]) == pytest.approx(1.0)
    assert line @ [*p.vanishing_point_px, 1.0] == pytest.approx(0.0, abs=1e-6)
    # Lines map back by H^T: the normal scales by (sx, sy) = (96/640, 64/427).
    n = np.array([0.3 * 96 / 640, 1.0 * 64 / 427])
    np.testing.assert_allclose(line[:2], n / np.hypot(*n), atol=1e-9)
    # A ground point below the horizon (bottom centre) is on the positive (road) side.
    assert line @ [320.0, 479.0, 1.0] > 0


def test_predict__portrait_image_mapping(ckpt):
    pred = EgoLanePredictor.from_pretrained(ckpt)
    p = pred.predict(np.zeros((800, 450, 3), np.uint8))  # portrait: crop 450 x 300
    h = geometry.crop_resize_homography(450, 800, 96, 64)
    vp_in = geometry.from_normalized(np.array([0.2, -0.4]), 96, 64)
    np.testing.assert_allclose(geometry.transform_point(h, p.vanishing_point_px), vp_in, atol=1e-6)


def test_predict_batch__matches_single(ckpt):
    pred = EgoLanePredictor.from_pretrained(ckpt)
    rng = np.random.default_rng(3)
    imgs = [rng.integers(0, 255, s, dtype=np.uint8) for s in [(64, 96, 3), (300, 200, 3)]]
    batch = pred.predict_batch(imgs)
    for img, b in zip(imgs, batch, strict=True):
        s = pred.predict(img)
        assert s.head == b.head and s.index == b.index
        assert s.probs["left"] == pytest.approx(b.probs["left"], abs=1e-5)
        assert s.vanishing_point_px == pytest.approx(b.vanishing_point_px, abs=1e-4)


def test_predict__bad_image_raises_model_error(ckpt):
    pred = EgoLanePredictor.from_pretrained(ckpt)
    with pytest.raises(UnsupportedImageError):
        pred.predict(np.zeros((10, 10), np.uint8))


def test_onnx__parity_with_torch_on_random_images(tmp_path):
    net = _net(ModelConfig(**{**TINY.to_dict(), "evidence": "relu"}), seed=1)
    with torch.no_grad():  # bias the evidence so both ReLU regimes are exercised
        net.l2.bias.add_(0.5)
    path = export_onnx(net, tmp_path / "m.onnx", meta={"name": "p", "version": "1"})
    proto = onnx.load(str(path))
    assert proto.opset_import[0].version >= 17
    assert proto.graph.input[0].type.tensor_type.shape.dim[0].dim_param == "batch"
    backend = OnnxBackend(path, intra_op_threads=1)
    assert backend.config == net.cfg and backend.meta["version"] == "1"
    rng = np.random.default_rng(0)
    for b in (1, 3):  # dynamic batch axis
        x = rng.random((b, 3, 64, 96), dtype=np.float32)
        e, vp, hz, feats = backend.run(x)
        with torch.no_grad():
            ref = net(torch.from_numpy(x))
        _, p_ort, u_ort = (torch.from_numpy(a) for a in _dir(e))
        _, p_t, u_t = (torch.from_numpy(a) for a in _dir(ref.evidence.numpy()))
        torch.testing.assert_close(p_ort, p_t, rtol=0, atol=1e-4)
        torch.testing.assert_close(u_ort, u_t, rtol=0, atol=1e-4)
        np.testing.assert_allclose(vp, ref.vp.numpy(), atol=1e-4)
        np.testing.assert_allclose(hz, ref.horizon.numpy(), atol=1e-4)
        np.testing.assert_allclose(feats, ref.features.numpy(), rtol=1e-4, atol=1e-4)


def _dir(e):
    from model.evidential import dirichlet_np

    return dirichlet_np(e)


def test_onnx__predictor_backends_agree(ckpt, tmp_path):
    t = EgoLanePredictor.from_pretrained(ckpt, backend="torch")
    o = EgoLanePredictor.from_pretrained(ckpt, backend="onnx", intra_op_threads=1)
    assert o.backend == "onnx" and o.name == "tiny"
    rng = np.random.default_rng(5)
    for _ in range(3):
        img = rng.integers(0, 255, (200, 300, 3), dtype=np.uint8)
        a, b = t.predict(img), o.predict(img)
        assert a.head == b.head and a.index == b.index
        for head in ("left", "right"):
            assert a.probs[head] == pytest.approx(b.probs[head], abs=1e-4)
            assert a.uncertainty[head] == pytest.approx(b.uncertainty[head], abs=1e-4)
        assert a.vanishing_point_px == pytest.approx(b.vanishing_point_px, abs=1e-2)
    # An exported .onnx file loads on its own, metadata included.
    path = tmp_path / "x.onnx"
    path.write_bytes(export_onnx_bytes(t._backend.net, t.meta))
    f = EgoLanePredictor.from_pretrained(path, backend="onnx")
    assert f.config == TINY and f.version == "3"


def test_onnx__spinning_is_the_session_option_asked_for(ckpt):
    rng = np.random.default_rng(6)
    img = rng.integers(0, 255, (200, 300, 3), dtype=np.uint8)
    answers = []
    for spinning, entry in ((True, "1"), (False, "0")):
        p = EgoLanePredictor.from_pretrained(
            ckpt, backend="onnx", intra_op_threads=2, onnx_spinning=spinning
        )
        opts = p._backend.session.get_session_options()
        for pool in ("intra_op", "inter_op"):
            assert opts.get_session_config_entry(f"session.{pool}.allow_spinning") == entry
        assert p._backend.spinning is spinning
        answers.append(p.predict(img))
    # the same answer either way: spinning is only how idle threads wait
    assert answers[0].probs == answers[1].probs


def test_onnx__foreign_or_corrupt_file(tmp_path):
    bad = tmp_path / "bad.onnx"
    bad.write_bytes(b"not onnx")
    with pytest.raises(CheckpointError):
        OnnxBackend(bad)
    with pytest.raises(ValueError):
        EgoLanePredictor.from_pretrained(bad, backend="torch")


def test_predictor__no_vpl_returns_level_horizon_through_centre(tmp_path):
    cfg = ModelConfig(**{**TINY.to_dict(), "use_vpl": False})
    pred = EgoLanePredictor.from_network(_net(cfg))
    p = pred.predict(np.zeros((64, 96, 3), np.uint8))  # no crop, no scale
    # normalised (0, 0) is x = W/2, y = H/2 by the x/W*2-1 convention of model.geometry
    assert p.vanishing_point_px == pytest.approx((48.0, 32.0), abs=1e-6)
    assert p.horizon == pytest.approx((0.0, 1.0, -32.0), abs=1e-6)


def test_predict_bytes__reduced_decode_reports_full_size_pixels(ckpt):
    import cv2

    pred = EgoLanePredictor.from_pretrained(ckpt)
    rng = np.random.default_rng(7)
    big = cv2.resize(rng.integers(0, 255, (30, 40, 3), dtype=np.uint8), (1600, 1200))
    ok, buf = cv2.imencode(".jpg", big)
    assert ok
    p = pred.predict_bytes(buf.tobytes())  # decoded at 1/8 (200x150) for a 96x64 input
    full = pred.predict(big)
    # Full-resolution pixels, whatever scale the decoder used: within one reduced pixel
    # (8 px; the 3:2 crop box is rounded on the reduced grid) of the full-size result,
    # and exact through the composed homography (full -> 1/8 grid -> input).
    assert p.vanishing_point_px == pytest.approx(full.vanishing_point_px, abs=8.0)
    s = np.array([[1 / 8, 0, 0.5 / 8 - 0.5], [0, 1 / 8, 0.5 / 8 - 0.5], [0, 0, 1]])
    h = geometry.crop_resize_homography(200, 150, 96, 64) @ s
    vp_in = geometry.from_normalized(np.array([0.2, -0.4]), 96, 64)
    np.testing.assert_allclose(geometry.transform_point(h, p.vanishing_point_px), vp_in, atol=1e-6)
