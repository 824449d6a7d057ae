"""``lanenav bench lanes``: the simulated phone error, the truth lanes, bad flags, and a
small run on one INTERACTION recording (skipped without ``../shared``)."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from service.cli import main
from service.commands import bench_lanes as bl

SHARED = Path(__file__).resolve().parents[2].parent / "shared" / "data"
TRACK = SHARED / "gnss" / "interaction_tracks" / "DR_DEU_Merging_MT_train.csv"
MAPS = SHARED / "maps" / "lanelet2" / "interaction" / "maps"


def test_gnss_error__kinds_have_their_sigma_and_correlation() -> None:
    t = np.arange(20_000, dtype=float)
    rng = np.random.default_rng(0)
    white = bl.gnss_error(t, "white", 1.7, 0.75, 30.0, rng)
    drift = bl.gnss_error(t, "drift", 1.7, 0.75, 30.0, rng)
    assert white.shape == (20_000, 2)
    assert np.std(white) == pytest.approx(1.7, rel=0.03)
    assert np.std(drift) == pytest.approx(1.7, rel=0.1)
    # one second apart: white errors are independent, the drift is 75 % offset
    corr = np.corrcoef(drift[1:, 0], drift[:-1, 0])[0, 1]
    assert abs(np.corrcoef(white[1:, 0], white[:-1, 0])[0, 1]) < 0.03
    assert corr == pytest.approx(0.75 * math.exp(-1 / 30), abs=0.05)
    const = bl.gnss_error(t[:50], "constant", 1.7, 0.75, 30.0, rng)
    assert np.std(np.diff(const[:, 0])) == pytest.approx(math.sqrt(2 * 0.25) * 1.7, rel=0.3)


def test_map_for__train_and_reserved_recordings() -> None:
    maps = Path("/m")
    assert bl.map_for(Path("DR_DEU_Merging_MT_train.csv"), maps) == maps / "DR_DEU_Merging_MT.osm"
    reserved = Path(bl.RESERVED_TRACK)
    assert bl.map_for(reserved, maps) == maps / "DR_USA_Intersection_EP0.osm"


@pytest.mark.parametrize(
    "flags",
    [["--kinds", "pink"], ["--sigmas", "1,x"], ["--stated", "0"], ["--seeds", "0"]],
)
def test_bench_lanes__bad_flags_exit_2_with_one_line(flags, tmp_path, capsys) -> None:
    assert main(["bench", "lanes", "--tracks", str(tmp_path), *flags]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("lanenav bench lanes:")


def test_bench_lanes__no_recordings_is_one_line(tmp_path, capsys) -> None:
    assert main(["bench", "lanes", "--tracks", str(tmp_path), "--maps", str(tmp_path)]) == 2
    assert "no INTERACTION tracks" in capsys.readouterr().err


def test_bench_lanes__one_recording_all_rows(tmp_path, capsys, monkeypatch) -> None:
    if not (TRACK.is_file() and MAPS.is_dir()):
        pytest.skip("../shared/data absent")
    one = tmp_path / "tracks"
    one.mkdir()
    (one / TRACK.name).write_text(TRACK.read_text())
    out = tmp_path / "r.json"
    rc = main(
        [
            "bench", "lanes", "--tracks", str(one), "--maps", str(MAPS), "--seeds", "1",
            "--sigmas", "1.7", "--stated", "1", "--kinds", "drift", "--timing-hours", "0.01",
            "--json", str(out),
        ]
    )  # fmt: skip
    text = capsys.readouterr().out
    assert rc == 0, text
    assert "| drift | 1.7 | 1x |" in text
    import json

    report = json.loads(out.read_text())
    row = report["total"]["drift:1.7:1"]
    assert row["fixes"] > 20
    assert set(row["correct"]) == {"nearest", *bl.VARIANTS}
    # the true lane is known for most fixes, and the models beat chance by far
    assert all(v >= 0.6 * row["fixes"] for v in row["correct"].values())


@pytest.mark.parametrize("content", [None, "raise RuntimeError('no')\n", "X = 1\n"])
def test_bench_lanes__bad_timing_against_is_one_line(content, tmp_path, capsys) -> None:
    path = tmp_path / "other.py"
    if content is not None:
        path.write_text(content)
    assert main(["bench", "lanes", "--tracks", str(tmp_path), "--timing-against", str(path)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("lanenav bench lanes: --timing-against")


def test_bench_lanes__timing_only_against_the_e96da97_code(tmp_path, capsys) -> None:
    if not (TRACK.is_file() and MAPS.is_dir()):
        pytest.skip("../shared/data absent")
    one = tmp_path / "tracks"
    one.mkdir()
    (one / TRACK.name).write_text(TRACK.read_text())
    before = Path(__file__).resolve().parents[1] / "mapmatch" / "reference_lanemodel_e96da97.py"
    out = tmp_path / "r.json"
    rc = main(
        [
            "bench", "lanes", "--tracks", str(one), "--maps", str(MAPS), "--timing-only",
            "--timing-hours", "0.01", "--timing-against", str(before), "--json", str(out),
        ]
    )  # fmt: skip
    text = capsys.readouterr().out
    assert rc == 0, text
    assert "share of fixes" not in text and "offset@against" in text
    import json

    drive = json.loads(out.read_text())["long_drive"]
    for name in bl.VARIANTS:
        for key in (name, f"{name}@against"):
            assert drive[f"{key}_s"] > 0 and drive[f"{key}_frames_cpu_s"] > 0
