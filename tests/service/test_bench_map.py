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
        (
            ["--mode", "parts", "--baseline", "."],
            "--mode parts: this tree alone, leave out --baseline",
        ),
    ):
        assert main(["bench", "map", *extra]) == 2
        assert capsys.readouterr().err == f"lanenav bench map: {msg}\n"


def test_bench_map__parts_of_the_stage_and_the_map_as_it_was(capsys, monkeypatch) -> None:
    import service.commands.bench_map as bench_map

    seen = []
    measure = bench_map._Bench.measure
    monkeypatch.setattr(
        bench_map._Bench,
        "measure",
        lambda self, mode, profile=False: (
            seen.append(sorted(vars(self.hdmap))) or measure(self, mode, profile)
        ),
    )
    argv = ["bench", "map", "--map", str(demo_map_path()), *SMALL]
    assert main([*argv, "--mode", "parts", "--mode", "stage"]) == 0
    out = capsys.readouterr().out
    parts = out.splitlines()[1].split("p50 ms of each part: ")[1].split(", ")
    names = [p.rsplit(" ", 1)[0] for p in parts]
    assert names == ["token decode", "match", "lane model step", "camera likelihood", "snap",
                     "guidance", "token encode"]  # fmt: skip
    assert all(float(p.rsplit(" ", 1)[1]) > 0 for p in parts)
    assert out.splitlines()[2].split()[3] == "stage"
    assert seen[0] == seen[1]  # the wrappers are gone from the map after the parts


@pytest.mark.slow
def test_bench_map__baseline_runs_both_trees_alternately(capsys) -> None:
    here = Path(__file__).resolve().parents[2]
    argv = ["bench", "map", "--map", str(demo_map_path()), *SMALL, "--mode", "decode"]
    assert main([*argv, "--baseline", str(here), "--rounds", "1"]) == 0
    rows = [ln.split() for ln in capsys.readouterr().out.strip().splitlines()[1:]]
    assert len(rows) == 1 and rows[0][2] == "decode" and rows[0][-1].endswith("x")
