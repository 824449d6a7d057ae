"""Checkpoints rebuild the exact network; bad files give CheckpointError."""

from __future__ import annotations

import pytest
import torch

from model.checkpoint import load_checkpoint, read_checkpoint, save_checkpoint
from model.config import ModelConfig
from model.errors import CheckpointError, WeightsNotFoundError
from model.network import EgoLaneNet
from tests.model.tiny import tiny_config

torch.set_num_threads(1)

TINY = tiny_config(evidence="softplus")
META = {"name": "tiny", "version": "1.2", "data": "unit test", "metrics": {"f1": 0.5}}


def _net(cfg: ModelConfig = TINY, seed: int = 0) -> EgoLaneNet:
    torch.manual_seed(seed)
    net = EgoLaneNet(cfg)
    with torch.no_grad():  # non-trivial BN statistics so they are checked too
        for m in net.modules():
            if isinstance(m, torch.nn.BatchNorm2d):
                m.running_mean.uniform_(-0.1, 0.1)
                m.running_var.uniform_(0.5, 1.5)
                m.weight.uniform_(0.5, 1.5)
    return net.eval()


def test_checkpoint__round_trip_exact(tmp_path):
    net = _net()
    path = save_checkpoint(tmp_path / "m.pt", net, TINY, META, extra={"step": 7})
    net2, cfg, meta = load_checkpoint(path)
    assert cfg == TINY and meta == META and not net2.training
    x = torch.rand(2, 3, 64, 96)
    with torch.no_grad():
        a, b = net(x), net2(x)
    assert torch.equal(a.evidence, b.evidence) and torch.equal(a.vp, b.vp)
    assert read_checkpoint(path)["extra"] == {"step": 7}


def test_checkpoint__half_storage_loads_as_float32(tmp_path):
    net = _net()
    full = save_checkpoint(tmp_path / "f.pt", net, TINY, META)
    half = save_checkpoint(tmp_path / "h.pt", net, TINY, META, half=True)
    assert half.stat().st_size < 0.6 * full.stat().st_size
    assert read_checkpoint(half)["state_dict"]["backbone.conv1.weight"].dtype == torch.float16
    net2, _, _ = load_checkpoint(half)
    assert net2.backbone.conv1.weight.dtype == torch.float32
    x = torch.rand(2, 3, 64, 96)
    with torch.no_grad():
        torch.testing.assert_close(net2(x).evidence, net(x).evidence, rtol=2e-2, atol=2e-2)


def test_checkpoint__missing_file(tmp_path):
    with pytest.raises(WeightsNotFoundError):
        load_checkpoint(tmp_path / "nope.pt")


def test_checkpoint__corrupt_file(tmp_path):
    p = tmp_path / "bad.pt"
    p.write_bytes(b"\x00garbage" * 100)
    with pytest.raises(CheckpointError, match="not a readable checkpoint"):
        load_checkpoint(p)
    good = save_checkpoint(tmp_path / "g.pt", _net(), TINY, META)
    cut = tmp_path / "cut.pt"
    cut.write_bytes(good.read_bytes()[: good.stat().st_size // 2])
    with pytest.raises(CheckpointError):
        load_checkpoint(cut)


def test_checkpoint__foreign_torch_file(tmp_path):
    p = tmp_path / "other.pt"
    torch.save({"weights": torch.zeros(3)}, p)
    with pytest.raises(CheckpointError, match="not a lanenav"):
        load_checkpoint(p)


def test_checkpoint__incompatible_config(tmp_path):
    path = save_checkpoint(tmp_path / "m.pt", _net(), TINY, META)
    payload = read_checkpoint(path)
    payload["config"]["bogus_option"] = 1
    torch.save(payload, tmp_path / "x.pt")
    with pytest.raises(CheckpointError, match="incompatible model config"):
        load_checkpoint(tmp_path / "x.pt")
    with pytest.raises(CheckpointError, match="differs from expected"):
        load_checkpoint(path, expected_config=ModelConfig.lite())


def test_checkpoint__state_mismatch(tmp_path):
    path = save_checkpoint(tmp_path / "m.pt", _net(), TINY, META)
    payload = read_checkpoint(path)
    payload["config"]["base_width"] = 16  # claims another width than the weights have
    torch.save(payload, tmp_path / "x.pt")
    with pytest.raises(CheckpointError, match="weights do not match"):
        load_checkpoint(tmp_path / "x.pt")


def test_checkpoint__meta_must_be_json(tmp_path):
    with pytest.raises(ValueError):
        save_checkpoint(tmp_path / "m.pt", _net(), TINY, {"t": torch.zeros(1)})
    with pytest.raises(ValueError):
        save_checkpoint(tmp_path / "m.pt", _net(), ModelConfig.lite(), META)
