"""``lanenav autolabel``: drives labelled from the camera-free lane model, in the folder
format ``lanenav train`` reads; and a tiny fine-tune from that folder (configs/finetune.toml)."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest

from model.labelled_folder import read_labels
from service.batch.autolabel import (
    LOW_POSTERIOR,
    NEAR_CHANGE,
    NO_FRAME,
    NO_ROAD,
    AutolabelOptions,
    DecodedFix,
    decide,
    read_truth,
)
from service.batch.frames import FrameRef
from service.cli import main
from service.datagen.drive import GnssErrorModel, simulate_drive

ROOT = Path(__file__).resolve().parents[3]
# A phone with a good sky view: the test checks the mechanism (decode, selection,
# labels, files); `lanenav bench autolabel` measures the usual error (MODEL.md).
CALM_GNSS = GnssErrorModel(lateral_bias_sigma_m=0.3, walk_sigma_m=0.6, white_sigma_m=1.5)


@pytest.fixture(scope="module")
def drive_dir(map_path, hdmap, tmp_path_factory) -> Path:
    """A 30 s drive with lane changes on the 3-lane test road, in the held-out look,
    with its video."""
    out = tmp_path_factory.mktemp("drive")
    s = simulate_drive(
        hdmap, out, seconds=30, seed=3, size_wh=(96, 64), gnss=CALM_GNSS, look="plain"
    )
    assert s["lane_changes"] >= 1  # the margin has something to do
    return out


@pytest.fixture(scope="module")
def labelled(drive_dir, map_path, tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("labelled") / "autolabel"
    assert main(["autolabel", str(drive_dir), "--map", str(map_path), "--out", str(out)]) == 0
    return out


def test_autolabel__kept_frames_carry_the_simulators_true_lane(labelled, drive_dir):
    labels = [json.loads(line) for line in (labelled / "labels.jsonl").read_text().splitlines()]
    manifest = json.loads((labelled / "manifest.json").read_text())
    truth = read_truth(drive_dir / "truth.csv")
    fixes = manifest["drives"][0]["fixes"]
    assert len(labels) >= 0.4 * fixes, "most of a calm drive is certain"
    assert manifest["drives"][0]["not_kept"], "the fixes around the lane changes are dropped"
    for row in labels:
        src = manifest["files"][row["file"]]
        true_left, true_count = truth[round(src["timestamp"] * 1000)]
        assert (row["left"], row["right"]) == (true_left, true_count - 1 - true_left), row
        assert row["lane_count"] == true_count == src["lane_count"]
        assert src["posterior"] >= manifest["min_posterior"]
        # the file is the frame the track names, byte for byte
        assert (labelled / row["file"]).read_bytes() == (drive_dir / src["image"]).read_bytes()
        assert src["track"] == str(drive_dir / "track.csv") and src["map_lane_id"]
    assert manifest["lane_model"] == "offset"  # autolabel's own default, not the service's


def test_autolabel__folder_reads_as_training_data(labelled):
    frames = read_labels(labelled)
    assert frames and all(f.vp_px is None and f.horizon is None for f in frames)
    assert all(f.lane_count == f.left + f.right + 1 for f in frames)


def test_autolabel__video_frames_are_written_as_jpeg(drive_dir, map_path, tmp_path, capsys):
    out = tmp_path / "from_video"
    argv = ["autolabel", str(drive_dir / "track.csv"), "--map", str(map_path), "--out", str(out)]
    assert main([*argv, "--video", str(drive_dir / "drive.mp4")]) == 0
    assert "kept" in capsys.readouterr().out
    manifest = json.loads((out / "manifest.json").read_text())
    name, src = next(iter(manifest["files"].items()))
    assert name.endswith(".jpg") and src["image"].startswith("drive.mp4@")
    assert read_labels(out)


def test_autolabel__bad_input_is_one_line_and_exit_2(
    labelled, drive_dir, map_path, tmp_path, capsys
):
    track = str(drive_dir / "track.csv")
    cases = [
        ([track, "--out", str(tmp_path / "a"), "--min-posterior", "1.5"], "--min-posterior"),
        ([track, "--out", str(tmp_path / "b"), "--margin", "-1"], "--margin"),
        ([track, "--out", str(labelled)], "not an empty folder"),
        ([str(tmp_path / "nope.csv"), "--out", str(tmp_path / "c")], "not found"),
        ([track, track, "--images", str(drive_dir), "--out", str(tmp_path / "d")], "single"),
        ([track, "--out", str(tmp_path / "e"), "--lane-model", "v3"], "--lane-model"),
    ]
    before = sorted(p.name for p in labelled.iterdir())
    for argv, words in cases:
        assert main(["autolabel", *argv, "--map", str(map_path)]) == 2, argv
        err = capsys.readouterr().err.strip()
        assert err.startswith("lanenav autolabel: ") and words in err and "\n" not in err, err
    assert sorted(p.name for p in labelled.iterdir()) == before  # nothing lost


def _fix(posterior: float, change_s: float = math.inf) -> DecodedFix:
    return DecodedFix(1, 3, posterior, "L1", change_s)


def test_decide__one_reason_per_fix_in_order():
    frame = FrameRef(path=Path("f.jpg"))
    decoded = {
        0: _fix(0.999),
        1: _fix(0.5),
        2: _fix(0.999, 1.0),
        3: _fix(0.999),
        4: _fix(0.5, 0.0),
    }
    refs = [frame, frame, frame, FrameRef(note="frame missing"), frame, frame]
    labels = decide(decoded, {5: NO_ROAD}, refs, AutolabelOptions(0.99, 2.0))
    reasons = [None, LOW_POSTERIOR, NEAR_CHANGE, NO_FRAME, LOW_POSTERIOR, NO_ROAD]
    assert [lab.reason for lab in labels] == reasons
    assert (labels[0].left, labels[0].right) == (1, 1)


def test_autolabel_options__refuse_out_of_range():
    bad = ({"min_posterior": 0.0}, {"min_posterior": 1.01}, {"margin_s": -0.5}, {"lane_model": "x"})
    for kw in bad:
        with pytest.raises(ValueError):
            AutolabelOptions(**kw)


def test_finetune_config__trains_from_an_autolabelled_folder(labelled, tmp_path):
    """configs/finetune.toml end to end at tiny scale: warm start from a checkpoint, the
    autolabelled folder mixed with rendered frames, a checkpoint that names the folder."""
    import torch

    from model.checkpoint import load_checkpoint, save_checkpoint
    from model.network import EgoLaneNet
    from model.train import train
    from model.train_config import load_run_config
    from tests.model.tiny import tiny_config

    tiny = tiny_config(evidence="softplus", dropout=0.0)
    start = tmp_path / "start.pt"
    torch.manual_seed(0)
    save_checkpoint(start, EgoLaneNet(tiny), tiny, {"name": "tiny"})
    model_set = [f"model.{k}={json.dumps(v)}" for k, v in tiny.to_dict().items()]
    run = load_run_config(
        ROOT / "configs" / "finetune.toml",
        [
            *model_set,
            f'train.init_weights="{start}"',
            f'train.real_data=["{labelled}"]',
            "train.splits={ mms-urban = 1.0 }",
            "train.steps=3",
            "train.batch_size=4",
            "train.warmup_steps=1",
            "train.val_every=3",
            "train.val_count=2",
            "train.workers=0",
            "train.threads=1",
            "train.max_seconds=0",
        ],
    )
    assert run.train.real_ratio == 0.5 and run.train.init_weights == str(start)
    summary = train(run, tmp_path / "run", progress=False)
    assert summary["step"] == 3
    net, cfg, meta = load_checkpoint(tmp_path / "run" / "last.pt")
    assert cfg == tiny and meta["training_data"]["real_data"] == [str(labelled)]
    moved = load_checkpoint(start)[0].state_dict()
    assert any(not torch.equal(v, moved[k]) for k, v in net.state_dict().items())


def test_label_quality__counts_unknown_truth_as_wrong_and_splits_multi_lane(tmp_path):
    from service.batch.autolabel import DriveLabels, FixLabel, label_quality
    from service.batch.tracks import Track, TrackFix

    fixes = tuple(TrackFix(row=i + 1, t_s=float(i), lat_deg=49.0, lon_deg=8.4) for i in range(4))
    decoded = [
        DecodedFix(1, 3, 0.999, "a", math.inf),  # right
        DecodedFix(0, 3, 0.999, "a", math.inf),  # wrong lane
        DecodedFix(0, 1, 0.999, "b", math.inf),  # one lane, right
        DecodedFix(1, 3, 0.999, "a", math.inf),  # truth unknown
    ]
    labels = tuple(FixLabel(i, d, None) for i, d in enumerate(decoded))
    drive = DriveLabels(Track("t.csv", fixes), tuple(FrameRef() for _ in fixes), labels)
    truth = {0: (1, 3), 1000: (1, 3), 2000: (0, 1), 3000: None}
    (p,) = label_quality([(drive, truth)], [0.99], [0.0])
    assert (p.fixes, p.kept, p.correct, p.kept_multi, p.correct_multi) == (4, 4, 2, 3, 1)
    (q,) = label_quality([(drive, truth)], [0.9999], [0.0])
    assert q.kept == 0 and math.isnan(q.correct_share)


def test_bench_autolabel__refuses_a_reserved_map(capsys):
    from service.datagen.maps import MAPS_ROOT, RESERVED_FOR_EVAL

    reserved = MAPS_ROOT / RESERVED_FOR_EVAL[0]
    assert main(["bench", "autolabel", "--map", str(reserved), "--drives", "1"]) == 2
    assert "reserved for evaluation" in capsys.readouterr().err


def test_lane_model_for__variants_whatever_the_settings(hdmap, monkeypatch):
    from service.batch.autolabel import lane_model_for

    monkeypatch.setenv("LANENAV_GNSS_OFFSET_SHARE", "0.5")
    monkeypatch.setenv("LANENAV_GNSS_OFFSET_CELLS", "5")
    assert lane_model_for(hdmap, "settings").params.gnss_offset_share == 0.5
    v1 = lane_model_for(hdmap, "independent").params
    assert (v1.gnss_offset_share, v1.gnss_offset_cells, v1.gnss_scale_factors) == (0.0, 1, (1.0,))
    v2 = lane_model_for(hdmap, "offset").params
    assert (v2.gnss_offset_share, v2.gnss_offset_cells, v2.gnss_white_prior) == (0.75, 15, 0.5)
    assert v2.lane_change_tau_s == v1.lane_change_tau_s  # the rest from the settings
    with pytest.raises(ValueError, match="lane model must be one of"):
        lane_model_for(hdmap, "v3")


def test_bench_autolabel__one_curve_per_lane_model_on_the_same_drives(map_path, tmp_path, capsys):
    out = tmp_path / "curve.json"
    argv = ["bench", "autolabel", "--map", str(map_path), "--drives", "1", "--seconds", "8"]
    argv += ["--thresholds", "0.5,0.99", "--margins", "0", "--json", str(out)]
    assert main([*argv, "--lane-model", "independent,offset"]) == 0
    text = capsys.readouterr().out
    assert "lane model: independent" in text and "lane model: offset" in text
    doc = json.loads(out.read_text())
    curves = doc["lane_models"]
    assert list(curves) == ["independent", "offset"]
    fixes = {c["points"][0]["fixes"] for c in curves.values()}
    assert len(fixes) == 1 and fixes.pop() > 0  # the same drives, every fix counted
    for c in curves.values():
        loose, strict = c["points"]
        assert strict["kept"] <= loose["kept"] <= loose["fixes"]
    assert main([*argv, "--lane-model", "v3"]) == 2
    assert "--lane-model: expected some of settings, independent, offset" in capsys.readouterr().err
