"""``lanenav bench map``: the rows it prints and its refusals (figures are never checked
here: speed goes to docs/BENCHMARKS.md)."""

from __future__ import annotations

from pathlib import Path

import pytest

from mapmatch.demo_map import demo_map_path
from service.cli import main

SMALL = ["--fixes", "100", "--track-fixes", "120", "--stage-fixes", "10"]


def test_bench_map__prints_one_row_per_mode(capsys) -> None:
    argv = ["bench", "map", "--map", str(demo_map_path()), *SMALL]
    assert main([*argv, "--mode", "stage", "--mode", "decode", "--mode", "snap"]) == 0
    rows = [ln.split() for ln in capsys.readouterr().out.strip().splitlines()[1:]]
    assert [r[3] for r in rows] == ["stage", "decode", "snap"]
    assert rows[0][5] == "ms" and rows[1][5] == "fixes/s" and float(rows[1][4]) > 0


def test_bench_map__refuses_bad_arguments_in_one_line(capsys, tmp_path) -> None:
    for extra, msg in (
        (["--baseline", str(tmp_path)], f"--baseline {tmp_path}: not a lanenav source tree"),
        (["--track-fixes", "5"], "--track-fixes must be >= 100 and --stage-fixes >= 10"),
        (["--rounds", "0"], "--rounds must be >= 1"),
        (
            ["--profile", "--baseline", "."],
            "--profile profiles this tree alone: leave out --baseline",
        ),
        (["--map", str(tmp_path / "none.osm")], f"{tmp_path / 'none.osm'}: no such map file"),
    ):
        assert main(["bench", "map", *extra]) == 2
        assert capsys.readouterr().err == f"lanenav bench map: {msg}\n"


@pytest.mark.slow
def test_bench_map__baseline_runs_both_trees_alternately(capsys) -> None:
    here = Path(__file__).resolve().parents[2]
    argv = ["bench", "map", "--map", str(demo_map_path()), *SMALL, "--mode", "decode"]
    assert main([*argv, "--baseline", str(here), "--rounds", "1"]) == 0
    rows = [ln.split() for ln in capsys.readouterr().out.strip().splitlines()[1:]]
    assert len(rows) == 1 and rows[0][2] == "decode" and rows[0][-1].endswith("x")
