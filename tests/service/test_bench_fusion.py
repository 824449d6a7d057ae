"""``lanenav bench fusion`` end to end on the demo map (random-init network, short drive)."""

from __future__ import annotations

import json
from pathlib import Path

from service.cli import main


def test_bench_fusion__exact_fix_makes_gnss_and_fusion_right(checkpoint_path, tmp_path: Path):
    from mapmatch.demo_map import demo_map_path

    out = tmp_path / "fusion.json"
    rc = main(
        [
            "bench",
            "fusion",
            "--weights",
            str(checkpoint_path),
            "--map",
            str(demo_map_path()),
            "--seconds",
            "3",
            "--drives",
            "1",
            "--sigmas",
            "0.05,8",
            "--size",
            "192x128",
            "--lane-models",
            "settings,independent",
            "--json",
            str(out),
            "--reliability-plot",
            str(tmp_path / "rel.png"),
        ]
    )
    assert rc == 0
    rep = json.loads(out.read_text())
    exact, noisy = rep["total"]["frame:0.05"], rep["total"]["drive:8.0"]
    assert exact["frames"] >= 10 and exact["matched"] == exact["frames"]
    # a 5 cm fix names the lane; the lane model must not let a random network overrule it
    assert exact["accuracy"]["gnss"] >= 0.95
    assert exact["accuracy"]["fused"] >= 0.95 and exact["accuracy"]["track"] >= 0.95
    for acc in noisy["accuracy"].values():
        assert 0.0 <= acc <= 1.0
    # the second lane model is scored on the same drives and draws, under its own keys
    assert rep["lane_models"] == ["settings", "independent"]
    assert exact["accuracy"]["track@independent"] >= 0.95
    assert {"fused@independent", "smoothed@independent"} <= set(noisy["accuracy"])
    # the reliability of lane.confidence: every answer of every noise counted once
    rel = rep["confidence_reliability"]
    answers = sum(v["matched"] for v in rep["total"].values())
    assert sum(rel["fused"]["count"]) == sum(rel["track"]["count"]) == answers
    assert 0.0 <= rel["track"]["ece"] <= 1.0
    assert (tmp_path / "rel.png").stat().st_size > 1000


def test_bench_fusion__unknown_lane_model_is_one_line_exit_2(capsys):
    rc = main(["bench", "fusion", "--lane-models", "settings,bogus"])
    assert rc == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "bogus" in err[0] and "independent" in err[0]
