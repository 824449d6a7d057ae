"""``lanenav predict`` / ``export`` / ``bench model`` through the real CLI entry point."""

from __future__ import annotations

import json

import cv2
import numpy as np
import onnx
import pytest
import torch

from model.checkpoint import save_checkpoint
from model.network import EgoLaneNet
from service.cli import main
from tests.model.tiny import tiny_config

TINY = tiny_config()


@pytest.fixture(scope="module")
def weights(tmp_path_factory):
    torch.manual_seed(0)
    path = tmp_path_factory.mktemp("w") / "tiny.pt"
    return save_checkpoint(path, EgoLaneNet(TINY), TINY, {"name": "tiny", "version": "9"})


@pytest.fixture
def jpeg(tmp_path):
    rng = np.random.default_rng(0)
    path = tmp_path / "frame.jpg"
    cv2.imwrite(str(path), rng.integers(0, 255, (240, 320, 3), dtype=np.uint8))
    return path


@pytest.mark.parametrize("backend", ["torch", "onnx"])
def test_predict_cli__prints_json(weights, jpeg, capsys, backend):
    rc = main(["predict", str(jpeg), "--weights", str(weights), "--backend", backend,
               "--threshold", "0.8"])  # fmt: skip
    out = json.loads(capsys.readouterr().out)
    assert rc == 0
    assert out["model"] == {"name": "tiny", "version": "9", "backend": backend}
    assert out["lane"]["head"] in ("left", "right") and out["threshold"] == 0.8
    assert len(out["lane"]["probabilities"]["left"]) == 3 and len(out["horizon"]) == 3
    assert out["image_size_wh"] == [320, 240] and out["decoded_size_wh"] == [160, 120]


@pytest.mark.parametrize(
    "content, needle",
    [(b"", "empty"), (b"just text\n", "not a JPEG or PNG"), (b"\xff\xd8\xff\xe0\x00", "JPEG")],
)
def test_predict_cli__bad_file_one_line_error(weights, tmp_path, capsys, content, needle):
    bad = tmp_path / "bad.jpg"
    bad.write_bytes(content)
    rc = main(["predict", str(bad), "--weights", str(weights)])
    err = capsys.readouterr().err.strip()
    assert rc == 2 and needle in err and len(err.splitlines()) == 1


def test_predict_cli__missing_image_and_default_weights(jpeg, tmp_path, capsys):
    assert main(["predict", str(tmp_path / "nope.jpg"), "--weights", "x.pt"]) == 2
    assert "cannot read" in capsys.readouterr().err
    assert main(["predict", str(jpeg), "--weights", str(tmp_path / "none.pt")]) == 2
    assert "no weights file" in capsys.readouterr().err


def test_export_cli__onnx_from_weights_and_random_init(weights, tmp_path, capsys):
    out = tmp_path / "m.onnx"
    assert main(["export", "--format", "onnx", "--out", str(out), "--weights", str(weights)]) == 0
    props = {p.key: p.value for p in onnx.load(str(out)).metadata_props}
    assert json.loads(props["lanenav.config"]) == TINY.to_dict()
    lite = tmp_path / "lite.onnx"
    assert main(["export", "--out", str(lite), "--random-init", "--config", "lite"]) == 0
    props = {p.key: p.value for p in onnx.load(str(lite)).metadata_props}
    assert json.loads(props["lanenav.config"])["input_width"] == 192
    assert main(["export", "--out", str(lite), "--weights", str(tmp_path / "no.pt")]) == 2


def test_bench_model_cli__json_report(weights, capsys):
    rc = main(["bench", "model", "--weights", str(weights), "--runs", "3", "--warmup", "1",
               "--threads", "1", "--json"])  # fmt: skip
    rep = json.loads(capsys.readouterr().out)
    assert rc == 0 and set(rep["backends"]) == {"torch", "onnx"}
    assert rep["gflop_per_frame"] > 0 and rep["reference_matmul_gflops_per_s"] > 0
    for r in rep["backends"].values():
        assert r["p90_ms"] >= r["median_ms"] > 0


def test_bench_model_cli__training_step_per_memory_format(weights, capsys):
    rc = main(["bench", "model", "--weights", str(weights), "--runs", "1", "--warmup", "0",
               "--threads", "1", "--backends", "torch", "--train", "2", "--json"])  # fmt: skip
    rep = json.loads(capsys.readouterr().out)
    assert rc == 0
    t = rep["train"]
    assert t["batch"] == 2 and set(t["formats"]) == {"contiguous", "channels_last"}
    for r in t["formats"].values():
        assert r["samples_per_s"] == pytest.approx(2 / r["median_s"])
    ratio = t["formats"]["channels_last"]["median_s"] / t["formats"]["contiguous"]["median_s"]
    assert t["channels_last_ratio"] == pytest.approx(ratio)


_TINY_RUN = """[model]
input_width = 96
input_height = 64
base_width = 8
attention_heads = 2
head_dim = 8
context_dim = 16
mlp_dim = 16

[train]
splits = { "mms-urban" = 1.0 }
batch_size = 2
threads = 1
aux_dense_weight = 0.5
"""


def test_bench_model_cli__pipeline_splits_a_step_into_data_and_model(tmp_path, capsys):
    cfg = tmp_path / "run.toml"
    cfg.write_text(_TINY_RUN)
    rc = main(["bench", "model", "--pipeline", str(cfg), "--workers", "0,1", "--steps", "2",
               "--json"])  # fmt: skip
    rep = json.loads(capsys.readouterr().out)
    assert rc == 0 and rep["dense"] and rep["input_wh"] == [96, 64]
    assert [r["workers"] for r in rep["rows"]] == [0, 1]
    for r in rep["rows"]:
        step = r["data_s_per_step"] + r["model_s_per_step"]
        assert r["data_s_per_step"] > 0 and r["model_s_per_step"] > 0
        assert r["frames_per_s"] == pytest.approx(2 / step)
        assert r["data_share"] == pytest.approx(r["data_s_per_step"] / step)


def test_bench_model_cli__pipeline_bad_input_is_one_clear_line(tmp_path, capsys):
    cfg = tmp_path / "run.toml"
    cfg.write_text(_TINY_RUN)
    assert main(["bench", "model", "--pipeline", str(cfg), "--workers", "one"]) == 2
    assert "--workers" in capsys.readouterr().err
    assert main(["bench", "model", "--pipeline", str(tmp_path / "none.toml")]) == 2
    cfg.write_text(_TINY_RUN + "map_share = 0.5\nmap_bank = ''\n")
    assert main(["bench", "model", "--pipeline", str(cfg)]) == 2


def test_bench_model_cli__onnx_spinning_one_session_each(weights, capsys):
    rc = main(["bench", "model", "--weights", str(weights), "--runs", "4", "--warmup", "1",
               "--backends", "onnx", "--onnx-spinning", "1,0", "--json"])  # fmt: skip
    assert rc == 0
    backends = json.loads(capsys.readouterr().out)["backends"]
    assert sorted(backends) == ["onnx-spin0", "onnx-spin1"]
    assert all(r["median_ms"] > 0 for r in backends.values())
    assert main(["bench", "model", "--onnx-spinning", "yes"]) == 2
    err = capsys.readouterr().err
    assert "bad --onnx-spinning" in err and len(err.strip().splitlines()) == 1
