"""The Ray engine on a local Ray started by the test: same files as the local engine."""

from __future__ import annotations

import csv

import pytest

from service.batch.jobs import find_drives, run_local
from tests.service.batch.conftest import make_drive, write_drive

ray = pytest.importorskip("ray")
pytest.importorskip("ray.data")


def _rows(path):
    with open(path) as f:
        return list(csv.DictReader(f))


@pytest.mark.slow
def test_ray_engine__matches_local_engine(checkpoint_path, map_path, hdmap, tmp_path) -> None:
    from service.batch.correct import DriveCorrector
    from service.batch.ray_engine import run_ray

    for k in range(3):
        write_drive(make_drive(hdmap, n=5, seed=k), tmp_path / "drives" / f"d{k}")
    (tmp_path / "drives" / "bad").mkdir()
    (tmp_path / "drives" / "bad" / "track.csv").write_text("lat,lon\n49,8.4\n")
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    try:
        res = run_ray(
            find_drives(tmp_path / "drives", tmp_path / "ray"),
            map_path=str(map_path),
            weights=str(checkpoint_path),
            num_actors=2,
        )
    finally:
        ray.shutdown()
    assert len(res) == 4
    bad = [r for r in res if "error" in r]
    assert len(bad) == 1 and "missing column" in bad[0]["error"]
    local = run_local(
        DriveCorrector.from_paths(map_path, checkpoint_path),
        [j for j in find_drives(tmp_path / "drives", tmp_path / "local") if "bad" not in j.track],
    )
    assert len(local) == 3
    for k in range(3):
        a, b = _rows(tmp_path / "ray" / f"d{k}.csv"), _rows(tmp_path / "local" / f"d{k}.csv")
        assert len(a) == 5 and a == b  # same model, same map, same answers
