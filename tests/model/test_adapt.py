"""``lanenav adapt``: batch-norm statistics re-estimated on unlabelled frames, nothing else."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
import torch

from model.adapt import AdaptError, adapt_batchnorm, batchnorm_layers
from model.checkpoint import load_checkpoint, read_checkpoint, save_checkpoint
from model.network import EgoLaneNet
from service.cli import main
from tests.model.tiny import tiny_config

BACKBONES = ("resnet18", "efficientnet_lite0")


def _net(backbone: str) -> EgoLaneNet:
    torch.manual_seed(0)
    return EgoLaneNet(tiny_config(backbone=backbone)).eval()


def _frames(n: int, seed: int = 0) -> torch.Tensor:
    """Bright, low-contrast frames: statistics far from the initial (0, 1)."""
    g = torch.Generator().manual_seed(seed)
    return 0.7 + 0.1 * torch.rand(n, 3, 64, 96, generator=g)


def _bn_buffer_names(net: EgoLaneNet) -> set[str]:
    names = set()
    for prefix, module in net.named_modules():
        if module in batchnorm_layers(net):
            names.update(f"{prefix}.{b}" for b, _ in module.named_buffers(recurse=False))
    return names


@pytest.mark.parametrize("backbone", BACKBONES)
def test_adapt_batchnorm__changes_only_batchnorm_buffers(backbone):
    net = _net(backbone)
    before = {k: v.clone() for k, v in net.state_dict().items()}
    seen = adapt_batchnorm(net, [_frames(4, 1), _frames(4, 2)])
    assert seen == 8 and not net.training
    after = net.state_dict()
    changed = {k for k in before if not torch.equal(before[k], after[k])}
    bn = _bn_buffer_names(net)
    assert changed <= bn, f"not batch-norm buffers: {sorted(changed - bn)[:5]}"
    # every running mean and variance moved
    assert {k for k in bn if k.endswith(("running_mean", "running_var"))} <= changed
    assert all(p.requires_grad for p in net.parameters())


@pytest.mark.parametrize("backbone", BACKBONES)
def test_adapt_batchnorm__statistics_are_those_of_the_frames(backbone):
    """The first layer's new running mean is the mean of its input over the frames."""
    net = _net(backbone)
    x = _frames(6, 3)
    first = batchnorm_layers(net)[0]
    seen: list[torch.Tensor] = []
    hook = first.register_forward_hook(lambda m, inp, out: seen.append(inp[0].detach()))
    adapt_batchnorm(net, [x])
    hook.remove()
    (inp,) = seen
    torch.testing.assert_close(first.running_mean, inp.mean(dim=(0, 2, 3)), atol=1e-5, rtol=1e-4)
    torch.testing.assert_close(
        first.running_var, inp.var(dim=(0, 2, 3), unbiased=True), atol=1e-5, rtol=1e-3
    )
    assert first.momentum is not None  # the layer's own momentum is back


def test_adapt_batchnorm__no_frames_is_an_error():
    with pytest.raises(AdaptError):
        adapt_batchnorm(_net("resnet18"), [])


def _write_frames(folder, n: int) -> None:
    folder.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(0)
    for i in range(n):
        img = rng.integers(150, 220, (80, 120, 3), dtype=np.uint8)
        cv2.imwrite(str(folder / f"{i:02d}.jpg"), img)


@pytest.mark.parametrize("backbone", BACKBONES)
def test_adapt_command__writes_a_checkpoint_with_the_same_meta_and_a_note(tmp_path, backbone):
    cfg = tiny_config(backbone=backbone)
    src = tmp_path / "src.pt"
    save_checkpoint(src, _net(backbone), cfg, {"name": "tiny", "threshold": 0.4}, half=True)
    frames = tmp_path / "frames"
    _write_frames(frames / "sub", 5)
    (frames / "broken.jpg").write_bytes(b"not a jpeg")
    out = tmp_path / "adapted.pt"
    argv = ["adapt", "--frames", str(frames), "--weights", str(src), "--out", str(out)]
    assert main([*argv, "--batch-size", "2"]) == 0
    net, cfg_out, meta = load_checkpoint(out)
    assert cfg_out == cfg and read_checkpoint(out)["dtype"] == "float16"
    assert meta["name"] == "tiny" and meta["threshold"] == 0.4
    note = meta["adapted_on"]
    assert note["frames"] == 5 and note["skipped"] == 1 and note["from_weights"] == str(src)
    src_sd, out_sd = load_checkpoint(src)[0].state_dict(), net.state_dict()
    changed = {k for k in src_sd if not torch.equal(src_sd[k], out_sd[k])}
    assert changed and changed <= _bn_buffer_names(net)


def test_adapt_command__bad_input_is_one_line_and_exit_2(tmp_path, capsys):
    cfg = tiny_config()
    src = tmp_path / "src.pt"
    save_checkpoint(src, _net("resnet18"), cfg, {"name": "tiny"})
    (tmp_path / "empty").mkdir()
    bad = tmp_path / "bad"
    bad.mkdir()
    (bad / "x.png").write_bytes(b"\x89PNG broken")
    cases = [
        (["--frames", str(tmp_path / "none")], "no such folder"),
        (["--frames", str(tmp_path / "empty")], "no JPEG or PNG"),
        (["--frames", str(bad)], "could be read"),
        (["--frames", str(tmp_path / "empty"), "--batch-size", "0"], "--batch-size"),
    ]
    for extra, words in cases:
        argv = ["adapt", "--weights", str(src), "--out", str(tmp_path / "o.pt"), *extra]
        assert main(argv) == 2, extra
        err = capsys.readouterr().err.strip()
        assert err.startswith("lanenav adapt: ") and words in err and "\n" not in err, err
    assert not (tmp_path / "o.pt").exists()
    assert main(["adapt", "--weights", str(src), "--out", str(src), "--frames", str(bad)]) == 2
    assert "overwrite" in capsys.readouterr().err
