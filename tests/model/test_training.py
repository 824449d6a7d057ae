"""A tiny training run: the loss falls, checkpoints round-trip, resume continues."""

import json

import cv2
import numpy as np
import pytest
import torch

from model.checkpoint import load_checkpoint
from model.labelled_folder import LabelsError, read_labels
from model.train import lr_lambda, train
from model.train_config import ConfigError, load_run_config

TINY_MODEL = [
    "model.input_width=96",
    "model.input_height=64",
    "model.base_width=8",
    "model.attention_heads=2",
    "model.head_dim=8",
    "model.context_dim=32",
    "model.mlp_dim=32",
    "model.dropout=0.0",
    'model.evidence="softplus"',
]


@pytest.fixture(scope="module")
def frames_dir(tmp_path_factory):
    """Eight rendered frames written as a labels.jsonl folder (the `lanenav synth` format)."""
    from model.synth import render_frame

    d = tmp_path_factory.mktemp("frames")
    rows = []
    for i in range(8):
        img, lab = render_frame("mms-urban", "train", 5, i, (144, 96))
        cv2.imwrite(str(d / f"{i:03d}.jpg"), img)
        rows.append(json.dumps({"file": f"{i:03d}.jpg", **lab.to_dict()}))
    (d / "labels.jsonl").write_text("\n".join(rows) + "\n")
    return d


def _run_cfg(frames_dir, *extra):
    return load_run_config(
        None,
        [
            *TINY_MODEL,
            "train.splits={ mms-urban = 1.0 }",
            f'train.real_data=["{frames_dir}"]',
            "train.real_ratio=1.0",
            "train.augment=false",
            "train.batch_size=8",
            "train.lr=3e-3",
            "train.warmup_steps=2",
            "train.val_count=4",
            "train.workers=0",
            "train.threads=1",
            "train.log_every=5",
            *extra,
        ],
    )


def test_train__loss_falls_on_a_handful_of_frames(frames_dir, tmp_path):
    torch.manual_seed(0)
    run = _run_cfg(frames_dir, "train.steps=40", "train.val_every=40")
    summary = train(run, tmp_path, progress=False)
    rows = [json.loads(x) for x in (tmp_path / "metrics.jsonl").read_text().splitlines()]
    losses = [r["ml"] for r in rows if r["kind"] == "train"]
    assert summary["step"] == 40
    assert losses[-1] < 0.7 * losses[0], losses
    assert (tmp_path / "curves.png").stat().st_size > 1000
    # The best checkpoint rebuilds the exact network and reproduces its outputs.
    net, cfg, meta = load_checkpoint(tmp_path / "best.pt")
    assert cfg == run.model and meta["step"] > 0
    x = torch.rand(2, 3, 64, 96)
    net2, _, _ = load_checkpoint(tmp_path / "best.pt")
    assert torch.allclose(net(x).evidence, net2(x).evidence)


def test_train__resume_continues_from_saved_step(frames_dir, tmp_path):
    run = _run_cfg(frames_dir, "train.steps=4", "train.val_every=2")
    train(run, tmp_path, progress=False)
    longer = _run_cfg(frames_dir, "train.steps=6", "train.val_every=2")
    summary = train(longer, tmp_path, resume=tmp_path / "last.pt", progress=False)
    assert summary["step"] == 6
    steps = [json.loads(x)["step"] for x in (tmp_path / "metrics.jsonl").read_text().splitlines()]
    assert steps == sorted(steps) and steps[-1] == 6


def test_train__resume_refuses_other_config(frames_dir, tmp_path):
    train(_run_cfg(frames_dir, "train.steps=2", "train.val_every=2"), tmp_path, progress=False)
    other = _run_cfg(frames_dir, "train.steps=4", "model.mlp_dim=16")
    with pytest.raises(ValueError, match="model config differs"):
        train(other, tmp_path / "b", resume=tmp_path / "last.pt", progress=False)


def test_load_run_config__unknown_keys_are_errors(tmp_path):
    p = tmp_path / "c.toml"
    p.write_text('[model]\npreset = "lite"\nwidht = 3\n')
    with pytest.raises(ConfigError, match="widht"):
        load_run_config(p)
    p.write_text("[train]\nstpes = 3\n")
    with pytest.raises(ConfigError, match="stpes"):
        load_run_config(p)
    with pytest.raises(ConfigError, match="train.lr"):
        load_run_config(None, ["train.lr=-1"])


def test_load_run_config__shipped_configs_parse():
    paper = load_run_config("configs/paper.toml")
    assert paper.model.input_width == 384 and paper.train.batch_size == 512
    assert paper.train.splits == {"mms-urban": 1.0} and paper.train.lr == 5e-5
    default = load_run_config("configs/default.toml")
    assert len(default.train.splits) == 8


def test_lr_lambda__warmup_then_cosine_to_floor():
    assert lr_lambda(0, 10, 100, 0.1) == pytest.approx(0.1)
    assert lr_lambda(9, 10, 100, 0.1) == pytest.approx(1.0)
    assert lr_lambda(55, 10, 100, 0.1) == pytest.approx(0.1 + 0.9 * 0.5)
    assert lr_lambda(100, 10, 100, 0.1) == pytest.approx(0.1)
    # A wall-clock budget that runs ahead of the steps anneals the schedule with it.
    assert lr_lambda(20, 10, 100, 0.1, time_fraction=0.5) == pytest.approx(0.1 + 0.9 * 0.5)
    assert lr_lambda(20, 10, 100, 0.1, time_fraction=1.0) == pytest.approx(0.1)
    # ... but never holds it back when the steps run ahead.
    assert lr_lambda(100, 10, 100, 0.1, time_fraction=0.2) == pytest.approx(0.1)


def test_read_labels__reports_every_bad_line(tmp_path):
    (tmp_path / "a.jpg").write_bytes(
        cv2.imencode(".jpg", np.zeros((8, 12, 3), np.uint8))[1].tobytes()
    )
    (tmp_path / "labels.jsonl").write_text(
        '{"file": "a.jpg", "left": 1, "right": 0}\n{"file": "missing.jpg", "left": 0, "right": 0}\n'
        '{"file": "a.jpg"}\nnot json\n'
    )
    with pytest.raises(LabelsError) as e:
        read_labels(tmp_path)
    assert "3 bad line(s)" in str(e.value) and "line 2" in str(e.value) and "line 4" in str(e.value)


def _synth_cfg(*extra):
    return load_run_config(
        None,
        [
            *TINY_MODEL,
            "train.splits={ mms-urban = 1.0 }",
            "train.batch_size=4",
            "train.warmup_steps=1",
            "train.val_count=2",
            "train.workers=0",
            "train.threads=1",
            "train.log_every=1",
            *extra,
        ],
    )


def test_train_with_the_progress_bar_on(tmp_path, capsys):
    """The progress bar reads the logged loss parts (it once asked for a missing key)."""
    summary = train(_synth_cfg("train.steps=2", "train.val_every=2"), tmp_path, progress=True)
    assert summary["step"] == 2
    assert "zero_ev" in capsys.readouterr().err


def test_train_with_dense_heads_looks_and_map_stretches(tmp_path):
    from tests.model.synth_fingerprint import curved_stretch

    run = _synth_cfg(
        "train.steps=3",
        "train.val_every=3",
        "train.aux_dense_weight=0.5",
        "train.looks={ wild = 1.0, photo = 1.0 }",
        "train.map_share=0.5",
        'train.map_bank="unused.npz"',
    )
    summary = train(run, tmp_path, progress=False, stretches=[curved_stretch()])
    assert summary["step"] == 3
    rows = [json.loads(x) for x in (tmp_path / "metrics.jsonl").read_text().splitlines()]
    train_rows = [r for r in rows if r["kind"] == "train"]
    assert all("dense_lane" in r and "dense_mark" in r for r in train_rows)
    # the shipped network stays the two-head network: no decoder weights in best.pt
    net, _, _ = load_checkpoint(tmp_path / "best.pt")
    assert not any(k.startswith(("reduce", "fuse", "lane", "mark")) for k in net.state_dict())
    # the resumable checkpoint keeps the decoder, and a resume continues with it
    longer = _synth_cfg(
        "train.steps=4",
        "train.val_every=4",
        "train.aux_dense_weight=0.5",
        "train.looks={ wild = 1.0, photo = 1.0 }",
        "train.map_share=0.5",
        'train.map_bank="unused.npz"',
    )
    s2 = train(
        longer, tmp_path, resume=tmp_path / "last.pt", progress=False, stretches=[curved_stretch()]
    )
    assert s2["step"] == 4


def test_warm_start_loads_the_given_weights(tmp_path):
    train(_synth_cfg("train.steps=1", "train.val_every=1"), tmp_path / "a", progress=False)
    run = _synth_cfg(
        "train.steps=1",
        "train.val_every=1",
        "train.lr=1e-12",
        f'train.init_weights="{tmp_path / "a" / "best.pt"}"',
    )
    train(run, tmp_path / "b", progress=False)
    a, _, _ = load_checkpoint(tmp_path / "a" / "best.pt")
    b, _, _ = load_checkpoint(tmp_path / "b" / "best.pt")
    wa, wb = a.state_dict()["l2.weight"], b.state_dict()["l2.weight"]
    assert torch.allclose(wa.float(), wb.float(), atol=1e-3)


def test_held_out_look_and_map_share_without_bank_are_refused():
    with pytest.raises(ConfigError, match="held out"):
        _synth_cfg("train.looks={ plain = 1.0 }")
    with pytest.raises(ConfigError, match="map_bank"):
        _synth_cfg("train.map_share=0.3")


def test_warm_start_keeps_what_fits_when_the_architecture_differs(tmp_path):
    from model.network import EgoLaneNet
    from model.train import warm_start

    train(_synth_cfg("train.steps=1", "train.val_every=1"), tmp_path / "a", progress=False)
    ablated = _synth_cfg("model.use_attention=false").model
    net = EgoLaneNet(ablated)
    fresh = warm_start(net, tmp_path / "a" / "best.pt")
    assert fresh == []  # the ablation only drops modules
    a, _, _ = load_checkpoint(tmp_path / "a" / "best.pt")
    assert torch.allclose(net.state_dict()["l2.weight"], a.state_dict()["l2.weight"].float())
    assert "q_proj.weight" not in net.state_dict()
