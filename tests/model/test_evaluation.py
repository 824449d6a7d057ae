"""`lanenav eval`: report numbers on hand-made outputs, the command end to end, bad weights."""

import json
from pathlib import Path

import numpy as np
import pytest

from model.checkpoint import save_checkpoint
from model.evaluate import Outputs, split_report, table_one
from model.network import EgoLaneNet
from service.cli import main
from tests.model.tiny import tiny_config

TINY = tiny_config(context_dim=32, mlp_dim=32)


def _onehot_outputs(classes_left, classes_right, u_left, u_right):
    n = len(classes_left)
    probs = np.full((n, 2, 3), 0.1)
    probs[np.arange(n), 0, classes_left] = 0.8
    probs[np.arange(n), 1, classes_right] = 0.8
    u = np.stack([u_left, u_right], axis=1)
    return Outputs(probs=probs, uncertainty=u, vp=np.zeros((n, 2)), horizon=np.zeros((n, 2)))


def test_split_report__paper_and_fused_absolute_lane():
    # 4 lanes; truth: lane from left 0,1,2,3 => labels (0,3), (1,2), (2,1), (3,0).
    labels = np.array([[0, 3], [1, 2], [2, 1], [3, 0]])
    out = _onehot_outputs(
        [0, 1, 2, 2], [2, 2, 1, 0], np.array([0.1, 0.1, 0.9, 0.9]), np.array([0.9, 0.9, 0.1, 0.1])
    )
    frames = {"labels": labels, "lane_count": np.array([4, 4, 4, 4])}
    r = split_report(out, frames, threshold=0.5)
    # Paper decision: left head for 0,1 (correct), right head for 2 (index 1: correct), 3 (0: correct)
    assert r["f1"] == pytest.approx(1.0) and r["abs_lane_accuracy_paper"] == pytest.approx(1.0)
    assert r["head_choice_left_share"] == pytest.approx(0.5)
    assert r["abs_lane_accuracy_fused"] == pytest.approx(1.0)
    assert np.asarray(r["confusion"]["left"]).sum() == 4
    assert "F1 @thr" in table_one({"splits": {"s": r}})


def test_split_report__rejection_lowers_recall_not_precision():
    labels = np.array([[0, 1], [1, 0]])
    out = _onehot_outputs([0, 0], [1, 1], np.array([0.2, 0.8]), np.array([0.9, 0.9]))
    r = split_report(out, {"labels": labels, "lane_count": np.array([2, 2])}, threshold=0.5)
    assert r["precision"] == 1.0 and r["recall"] == 0.5
    assert r["f1_no_rejection"] == pytest.approx(0.5)


def test_eval_command__writes_report_and_plots(tmp_path, capsys):
    w = tmp_path / "w.pt"
    save_checkpoint(w, EgoLaneNet(TINY), TINY, {"name": "tiny", "threshold": 0.5})
    rc = main(
        [
            "eval",
            "--weights",
            str(w),
            "--splits",
            "mms-urban,phone-tilt",
            "--count",
            "4",
            "--seed",
            "7",
            "--out",
            str(tmp_path / "r.json"),
            "--plots",
            str(tmp_path / "p"),
        ]
    )
    assert rc == 0
    report = json.loads((tmp_path / "r.json").read_text())
    assert set(report["splits"]) == {"mms-urban", "phone-tilt"}
    assert 0.0 <= report["splits"]["phone-tilt"]["f1_no_rejection"] <= 1.0
    assert len(report["lane_change"]["lateral_m"]) == 21
    assert {p.name for p in (tmp_path / "p").iterdir()} >= {
        "uncertainty_precision.png",
        "occlusion.png",
        "lane_change.png",
        "confusion.png",
    }
    assert "phone-tilt" in capsys.readouterr().out


@pytest.mark.parametrize("content", [None, b"not a checkpoint"])
def test_eval_command__missing_or_broken_weights_fail_clearly(tmp_path, capsys, content):
    w = tmp_path / "w.pt"
    if content is not None:
        w.write_bytes(content)
    assert main(["eval", "--weights", str(w), "--count", "2", "--no-figures"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and str(w) in err[0]


def test_eval_command__unknown_split_is_one_line_error(capsys):
    assert main(["eval", "--splits", "mms-moon", "--count", "2"]) == 2
    assert "mms-moon" in capsys.readouterr().err


def test_choose_threshold__argmax_of_mean_f1():
    from service.commands.evaluate import choose_threshold

    rep = {
        "splits": {
            "a": {"uncertainty_precision": {"threshold": [0.3, 0.6, 1.0], "f1": [0.5, 0.8, 0.7]}},
            "b": {"uncertainty_precision": {"threshold": [0.3, 0.6, 1.0], "f1": [0.6, 0.6, 0.9]}},
        }
    }
    c = choose_threshold(rep)
    assert c["mean_f1"] == pytest.approx([0.55, 0.7, 0.8]) and c["best"] == 1.0


SHARED_MAPS = Path(__file__).resolve().parents[2].parent / "shared" / "data" / "maps" / "lanelet2"


def test_eval_command__held_out_look_and_map_columns(tmp_path):
    w = tmp_path / "w.pt"
    save_checkpoint(w, EgoLaneNet(TINY), TINY, {"name": "tiny", "threshold": 0.5})
    args = ["eval", "--weights", str(w), "--splits", "mms-urban,phone-pan", "--count", "4"]
    args += ["--seed", "3", "--no-figures", "--look", "plain", "--out", str(tmp_path / "r.json")]
    if SHARED_MAPS.is_dir():
        args += ["--map", str(SHARED_MAPS / "fzi_lanelet2" / "mapping_example.osm")]
    assert main(args) == 0
    report = json.loads((tmp_path / "r.json").read_text())
    assert "look:plain" in report["splits"]
    assert report["splits"]["look:plain"]["count"] == 4
    if SHARED_MAPS.is_dir():
        assert report["splits"]["maps"]["count"] == 4
        assert report["maps"] == ["mapping_example.osm"]
