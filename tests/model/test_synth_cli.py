"""``lanenav synth`` and ``lanenav bench synth``: outputs and bad input."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np
import pytest

from service.cli import main


def test_synth_cli__writes_frames_labels_and_preview(tmp_path, capsys):
    out = tmp_path / "frames"
    prev = tmp_path / "sheet.png"
    rc = main(
        [
            "synth",
            "--split",
            "phone-pan",
            "--count",
            "3",
            "--seed",
            "2",
            "--out",
            str(out),
            "--size",
            "96x64",
            "--preview",
            str(prev),
        ]
    )
    assert rc == 0
    rows = [json.loads(x) for x in (out / "labels.jsonl").read_text().splitlines()]
    assert len(rows) == 3
    for r in rows:
        img = cv2.imread(str(out / r["file"]))
        assert img.shape == (64, 96, 3)
        for k in (
            "left",
            "right",
            "lane_count",
            "vp",
            "horizon",
            "K",
            "R",
            "camera_height_m",
            "hfov_deg",
            "yaw_deg",
            "pitch_deg",
            "roll_deg",
            "mount",
            "orientation",
        ):
            assert k in r
        K, R = np.array(r["K"]), np.array(r["R"])
        v = K @ R @ np.array([0.0, 1.0, 0.0])
        assert r["vp"] == pytest.approx(v[:2] / v[2], abs=1e-6)
    assert cv2.imread(str(prev)) is not None
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]  # no temp folder left


@pytest.mark.parametrize(
    ("args", "needle"),
    [
        (["--split", "nope", "--count", "2"], "unknown split"),
        (["--split", "mms-urban", "--count", "-1"], "--count"),
        (["--split", "mms-urban", "--count", "2", "--size", "96"], "--size"),
        (["--split", "mms-urban", "--count", "2", "--size", "axb"], "--size"),
        (["--split", "mms-urban", "--count", "2", "--size=-96x64"], "--size"),
    ],
)
def test_synth_cli__bad_input_one_line_error(tmp_path, capsys, args, needle):
    out = tmp_path / "o"
    rc = main(["synth", *args, "--out", str(out)])
    err = capsys.readouterr().err.strip()
    assert rc != 0 and needle in err and len(err.splitlines()) == 1
    assert not out.exists()


def test_synth_cli__unwritable_output_leaves_nothing(tmp_path, capsys):
    blocker = tmp_path / "file"
    blocker.write_text("x")
    rc = main(
        [
            "synth",
            "--split",
            "mms-urban",
            "--count",
            "1",
            "--out",
            str(blocker / "sub"),
            "--size",
            "32x24",
        ]
    )
    err = capsys.readouterr().err.strip()
    assert rc != 0 and len(err.splitlines()) == 1 and "cannot write" in err


def test_synth_cli__refuses_a_complete_folder(tmp_path, capsys):
    out = tmp_path / "o"
    assert (
        main(
            ["synth", "--split", "mms-urban", "--count", "1", "--out", str(out), "--size", "32x24"]
        )
        == 0
    )
    before = (out / "labels.jsonl").read_text()
    assert (
        main(
            ["synth", "--split", "mms-urban", "--count", "1", "--out", str(out), "--size", "32x24"]
        )
        != 0
    )
    assert (out / "labels.jsonl").read_text() == before


def test_bench_synth__reports_fps(capsys):
    rc = main(["bench", "synth", "--frames", "2", "--sizes", "48x32", "--splits", "mms-rural"])
    assert rc == 0
    row = json.loads(capsys.readouterr().out.splitlines()[0])
    assert row["size"] == "48x32" and row["fps_per_core"] > 0


def test_bench_synth__profile_lists_the_top_functions(capsys):
    argv = ["bench", "synth", "--frames", "2", "--sizes", "48x32", "--splits", "mms-rural"]
    assert main([*argv, "--dense", "--profile", "4"]) == 0
    lines = capsys.readouterr().out.splitlines()
    rows = [ln for ln in lines if ln.startswith("#  ")]
    assert lines[0].startswith("# profile mms-rural 48x32") and len(rows) == 4
    shares = [float(r.split()[1].rstrip("%")) for r in rows]
    assert shares == sorted(shares, reverse=True) and 0 < sum(shares) <= 100
    assert json.loads(lines[len(rows) + 1])["dense"] is True


def test_bench_synth__against_another_tree_interleaves_and_compares_frames(capsys):
    root = Path(__file__).resolve().parents[2]  # this tree: the same renderer twice
    argv = ["bench", "synth", "--frames", "3", "--sizes", "48x32", "--splits", "mms-rural"]
    assert main([*argv, "--dense", "--augment", "--against", str(root)]) == 0
    row = json.loads(capsys.readouterr().out.splitlines()[0])
    assert row["identical_frames"] == 3 and row["against_fps_per_core"] > 0
    assert row["speedup"] == pytest.approx(row["fps_per_core"] / row["against_fps_per_core"], 0.05)
    import model.synth.dataset as ds

    assert Path(ds.__file__).is_relative_to(root)  # this package's modules are back
    assert main([*argv, "--against", str(root / "docs")]) == 2


def test_bench_synth__against_a_tree_that_does_not_import_is_a_clear_error(tmp_path, capsys):
    synth = tmp_path / "model" / "synth"
    synth.mkdir(parents=True)
    (synth / "__init__.py").write_text("")
    (synth / "dataset.py").write_text("import no_such_module_here\n")
    argv = ["bench", "synth", "--frames", "1", "--sizes", "48x32", "--splits", "mms-rural"]
    assert main([*argv, "--against", str(tmp_path)]) == 2
    assert "does not import" in capsys.readouterr().err
    import model.synth.dataset as ds

    assert hasattr(ds, "render_setup")  # this package's modules are back


def test_synth_cli__look_choices_are_the_families():
    from model.synth.look import LOOK_FAMILIES
    from service.commands.args import LOOK_CHOICES

    assert tuple(LOOK_CHOICES) == tuple(LOOK_FAMILIES)


def test_synth_cli__look_and_dense_labels(tmp_path, capsys):
    from model.synth.labels import LANE_EGO, LANE_MARK, LANE_OFF
    from model.synth.visibility import frame_visibility

    out = tmp_path / "f"
    rc = main(
        ["synth", "--split", "mms-urban", "--count", "2", "--out", str(out), "--size", "96x64"]
        + ["--look", "plain", "--dense"]
    )
    assert rc == 0
    rows = [json.loads(x) for x in (out / "labels.jsonl").read_text().splitlines()]
    for r in rows:
        assert r["look"] == "plain"
        lm = cv2.imread(str(out / r["file"].replace(".jpg", ".lanes.png")), cv2.IMREAD_UNCHANGED)
        assert lm.shape == (64, 96) and lm.dtype == np.uint8
        values = set(np.unique(lm).tolist())
        assert values <= {LANE_OFF, LANE_MARK, *range(LANE_EGO - 5, LANE_EGO + 6)}
        if r["left"] >= 0:
            assert LANE_EGO in values
        # visibility of the frame as written (JPEG): within a few levels of the label's,
        # which was measured on the image before encoding
        v = frame_visibility(cv2.imread(str(out / r["file"])), lm)
        assert r["road_luma"] == pytest.approx(v.road_luma, abs=4.0)
        if r["paint_contrast"] is not None:
            assert r["paint_contrast"] == pytest.approx(v.paint_contrast, abs=10.0)
    assert "paint below 12 luma levels" in capsys.readouterr().out


MAP = (
    Path(__file__).resolve().parents[2].parent
    / "shared/data/maps/lanelet2/tactics2d_levelx/H_0_highD_DEU.osm"
)


@pytest.mark.skipif(not MAP.is_file(), reason="../shared/data is absent")
def test_synth_cli__map_geometry_frames_carry_map_fields(tmp_path):
    out = tmp_path / "m"
    rc = main(
        ["synth", "--split", "phone-front", "--count", "3", "--out", str(out), "--size", "96x64"]
        + ["--map", str(MAP), "--seed", "4"]
    )
    assert rc == 0
    rows = [json.loads(x) for x in (out / "labels.jsonl").read_text().splitlines()]
    for r in rows:
        assert r["map_lane_id"]
        assert -90 <= r["lat_deg"] <= 90 and -180 <= r["lon_deg"] <= 180
        assert 0 <= r["heading_deg"] < 360
        assert r["lane_count"] == r["left"] + r["right"] + 1 >= 1


def test_synth_cli__unloadable_map_is_one_line_error(tmp_path, capsys):
    bad = tmp_path / "x.osm"
    bad.write_text("<osm>")
    rc = main(
        [
            "synth",
            "--split",
            "mms-urban",
            "--count",
            "1",
            "--out",
            str(tmp_path / "o"),
            "--map",
            str(bad),
        ]
    )
    assert rc == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "lanenav synth: error:" in err[0]


def test_bench_synth__same_frame_compares_unknown_labels_as_equal():
    from model.synth.dataset import render_frame
    from service.commands.bench_synth import _same_frame

    img, lab = render_frame("mms-urban", "val", 0, 0, (48, 32), dense=True)
    unknown = replace(lab, lateral_m=float("nan"), lane_width_m=float("nan"))
    again = replace(lab, lateral_m=float("nan"), lane_width_m=float("nan"))
    assert _same_frame((img, unknown), (img.copy(), again))
    assert not _same_frame((img, lab), (img, unknown))
    other = img.copy()
    other[0, 0, 0] ^= 1
    assert not _same_frame((img, lab), (other, lab))
