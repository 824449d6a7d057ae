"""EgoLaneNet: shapes (paper T = 512 x 16 x 24), config validation, backbone names."""

from __future__ import annotations

import dataclasses

import pytest
import torch

from model.backbone import ResNet18
from model.config import ModelConfig
from model.network import EgoLaneNet
from tests.model.tiny import tiny_config

torch.set_num_threads(1)


def tiny(**kw) -> ModelConfig:
    """A config small enough for millisecond forward passes."""
    return tiny_config(**kw)


def test_backbone__paper_feature_map_is_512x16x24():
    net = EgoLaneNet(ModelConfig.paper()).eval()
    feats = {}
    net.backbone.register_forward_hook(lambda m, i, o: feats.setdefault("t", o))
    with torch.no_grad():
        out = net(torch.rand(1, 3, 256, 384), return_attention=True)
    assert feats["t"].shape == (1, 512, 16, 24)
    assert out.evidence.shape == (1, 2, 3)
    assert out.attention.shape == (1, 8, 16 * 24)


def test_backbone__torchvision_names_and_shapes():
    # The torchvision resnet18 state dict (without fc) has exactly these 120 keys; check a
    # handful by name and shape, plus the totals, without torchvision installed.
    sd = ResNet18(64).state_dict()
    assert sd["conv1.weight"].shape == (64, 3, 7, 7)
    assert sd["layer1.0.conv1.weight"].shape == (64, 64, 3, 3)
    assert sd["layer2.0.downsample.0.weight"].shape == (128, 64, 1, 1)
    assert sd["layer2.0.downsample.1.running_var"].shape == (128,)
    assert sd["layer4.1.bn2.num_batches_tracked"].shape == ()
    assert sd["layer4.0.downsample.0.weight"].shape == (512, 256, 1, 1)
    assert len(sd) == 120
    assert sum(v.numel() for k, v in sd.items() if "running" not in k and "num_b" not in k) == (
        11_689_512 - 513_000  # torchvision resnet18 params minus fc (512*1000 + 1000)
    )


def test_backbone__loads_torchvision_format_state_dict_strict():
    src = ResNet18(64)
    sd = {k: torch.randn_like(v.float()).to(v.dtype) for k, v in src.state_dict().items()}
    sd["fc.weight"], sd["fc.bias"] = torch.zeros(1000, 512), torch.zeros(1000)
    dst = ResNet18(64)
    dst.load_torchvision_state_dict(sd)
    assert torch.equal(dst.layer3[1].conv2.weight, sd["layer3.1.conv2.weight"])
    with pytest.raises(RuntimeError):
        ResNet18(32).load_torchvision_state_dict(sd)


def test_backbone__layer4_is_dilated_not_strided():
    b = ResNet18(8)
    assert b.layer4[0].conv1.stride == (1, 1) and b.layer4[0].conv1.dilation == (1, 1)
    assert b.layer4[1].conv1.dilation == (2, 2) and b.layer4[1].conv1.padding == (2, 2)
    assert b.layer4[0].downsample[0].stride == (1, 1)
    assert b(torch.rand(1, 3, 64, 96)).shape == (1, 64, 4, 6)


def test_network__lite_shapes_and_invariants():
    cfg = ModelConfig.lite()
    net = EgoLaneNet(cfg).eval()
    with torch.no_grad():
        out = net(torch.rand(2, 3, 128, 192), return_attention=True)
    assert out.evidence.shape == (2, 2, 3) and bool((out.evidence >= 0).all())
    assert out.vp.shape == (2, 2)
    assert torch.allclose(out.horizon.norm(dim=1), torch.ones(2), atol=1e-5)
    assert out.attention.shape == (2, 8, 8 * 12)
    assert torch.allclose(out.attention.sum(-1), torch.ones(2, 8), atol=1e-5)


def test_network__attention_none_unless_asked():
    net = EgoLaneNet(tiny()).eval()
    with torch.no_grad():
        assert net(torch.rand(1, 3, 64, 96)).attention is None


@pytest.mark.parametrize("use_attention", [True, False])
@pytest.mark.parametrize("use_vpl", [True, False])
def test_network__ablation_variants_keep_shapes(use_attention, use_vpl):
    cfg = tiny(use_attention=use_attention, use_vpl=use_vpl, evidence="softplus")
    net = EgoLaneNet(cfg).eval()
    with torch.no_grad():
        out = net(torch.rand(3, 3, 64, 96), return_attention=True)
    assert out.evidence.shape == (3, 2, 3) and bool((out.evidence > 0).all())  # softplus
    assert out.vp.shape == (3, 2) and out.horizon.shape == (3, 2)
    assert (out.attention is not None) == use_attention
    names = dict(net.named_parameters())
    assert ("q_proj.weight" in names) == use_attention
    assert ("geometry_head.weight" in names) == use_vpl
    if not use_vpl:
        assert torch.equal(out.vp, torch.zeros(3, 2))
        assert torch.equal(out.horizon, torch.tensor([[0.0, 1.0]] * 3))


def test_network__no_attention_equals_uniform_attention():
    # use_attention=False must be the paper's pooled path: Lv(mean T) == mean(Lv T).
    torch.manual_seed(0)
    net = EgoLaneNet(tiny(use_attention=False)).eval()
    x = torch.rand(1, 3, 64, 96)
    with torch.no_grad():
        t = net.backbone((x - net.pixel_mean) / net.pixel_std).flatten(2).transpose(1, 2)
        assert torch.allclose(net.v_proj(t).mean(1), net.v_proj(t.mean(1)), atol=1e-5)


def test_network__normalisation_buffers_not_in_state_dict():
    net = EgoLaneNet(tiny())
    sd = net.state_dict()
    assert "pixel_mean" not in sd and "pixel_std" not in sd
    assert torch.allclose(net.pixel_mean.flatten(), torch.tensor([0.485, 0.456, 0.406]))


def test_network__gradients_reach_backbone():
    net = EgoLaneNet(tiny(evidence="softplus")).train()
    out = net(torch.rand(2, 3, 64, 96))
    (out.evidence.sum() + out.vp.sum() + out.horizon.sum()).backward()
    assert net.backbone.conv1.weight.grad is not None
    assert float(net.backbone.conv1.weight.grad.abs().sum()) > 0


@pytest.mark.parametrize(
    "kw",
    [
        dict(input_width=100, input_height=64),  # not a multiple of 16
        dict(input_width=128, input_height=128),  # not 3:2
        dict(base_width=0),
        dict(num_classes=1),
        dict(evidence="exp"),
        dict(dropout=1.0),
        dict(use_vpl="yes"),
        dict(head_dim=True),
    ],
)
def test_config__invalid_raises_value_error(kw):
    with pytest.raises(ValueError):
        tiny(**kw)


def test_config__paper_and_lite_values():
    p = ModelConfig.paper()
    assert (p.input_width, p.input_height, p.base_width) == (384, 256, 64)
    assert (p.attention_heads, p.head_dim, p.num_classes) == (8, 64, 3)
    assert p.feature_channels == 512 and p.feature_size_hw == (16, 24)
    lite = ModelConfig.lite()
    assert (lite.input_width, lite.input_height, lite.feature_channels) == (192, 128, 256)
    assert ModelConfig.lite(use_vpl=False).use_vpl is False


def test_config__dict_round_trip_and_unknown_keys():
    cfg = ModelConfig.lite(evidence="softplus", use_attention=False)
    assert ModelConfig.from_dict(cfg.to_dict()) == cfg
    d = cfg.to_dict() | {"bogus": 1}
    with pytest.raises(ValueError, match="unknown ModelConfig keys: bogus"):
        ModelConfig.from_dict(d)
    with pytest.raises(dataclasses.FrozenInstanceError):
        cfg.base_width = 3  # type: ignore[misc]


def test_network__rejects_non_config():
    with pytest.raises(ValueError):
        EgoLaneNet({"input_width": 384})  # type: ignore[arg-type]
