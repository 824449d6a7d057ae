"""``service.inference.load_network`` / ``random_network``: the torch network for the
commands that need the module itself (eval, calibrate, export, bench model)."""

from __future__ import annotations

import pytest
import torch

from model import ModelConfig
from model.errors import WeightsNotFoundError
from service.inference import load_network, random_network


def test_load_network__a_checkpoint_rebuilds_its_network(checkpoint_path) -> None:
    net, cfg, meta = load_network(checkpoint_path)
    assert cfg == ModelConfig.lite() and meta["name"] == "egolanenet-test"
    assert not net.training
    ref, _, _ = random_network("lite", seed=0)  # the fixture's network: seed 0, lite
    for a, b in zip(net.state_dict().values(), ref.state_dict().values(), strict=True):
        assert torch.equal(a, b)


def test_load_network__missing_file_says_so(tmp_path) -> None:
    with pytest.raises(WeightsNotFoundError, match="no weights file at .*none.pt"):
        load_network(tmp_path / "none.pt")


def test_random_network__seeded_and_sized() -> None:
    a, cfg, meta = random_network("lite", seed=3)
    b, _, _ = random_network("lite", seed=3)
    c, _, _ = random_network("lite", seed=4)
    assert meta["random_init"] and meta["name"] == "random-init-lite"
    first = next(iter(a.state_dict()))
    assert torch.equal(a.state_dict()[first], b.state_dict()[first])
    assert not torch.equal(a.state_dict()[first], c.state_dict()[first])
    assert cfg == ModelConfig.lite()
    with pytest.raises(ValueError, match="unknown network size"):
        random_network("huge")


def test_load_predictor__spinning_from_the_setting_to_every_worker(monkeypatch) -> None:
    """``LANENAV_MODEL_SPINNING`` reaches ONNX Runtime in this process and in the
    ``serve --workers N`` children (their environment)."""
    import model
    from service.http.server import child_environment
    from service.inference import load_predictor
    from service.settings import Settings

    asked = []
    monkeypatch.setattr(
        model.EgoLanePredictor, "from_pretrained", lambda *a, **k: asked.append(k) or k
    )
    for env, want in (("0", False), ("1", True)):
        monkeypatch.setenv("LANENAV_MODEL_SPINNING", env)
        s = Settings(workers=2, secret="s" * 32)
        assert s.model_spinning is want
        load_predictor(s)
        assert asked[-1]["onnx_spinning"] is want
        child = child_environment(s, None)["LANENAV_MODEL_SPINNING"]
        monkeypatch.setenv("LANENAV_MODEL_SPINNING", child)
        assert Settings().model_spinning is want
