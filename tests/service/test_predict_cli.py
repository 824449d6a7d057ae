"""``lanenav predict`` on several images and folders: one model load, /localize's names."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest

from service.cli import main
from service.http.schemas import LaneOut


@pytest.fixture
def frames(tmp_path):
    folder = tmp_path / "frames"
    folder.mkdir()
    rng = np.random.default_rng(1)
    for name in ("b.jpg", "a.png", "c.JPEG"):
        cv2.imwrite(str(folder / name), rng.integers(0, 255, (200, 300, 3), dtype=np.uint8))
    (folder / "notes.txt").write_text("not an image")
    return folder


def _lines(capsys) -> list[dict]:
    return [json.loads(line) for line in capsys.readouterr().out.splitlines()]


def test_predict__folder_and_file_one_load_json_lines(checkpoint_path, frames, capsys, monkeypatch):
    from model import EgoLanePredictor

    loads = []
    real = EgoLanePredictor.from_pretrained.__func__

    def counting(cls, *a, **kw):
        loads.append(a)
        return real(cls, *a, **kw)

    monkeypatch.setattr(EgoLanePredictor, "from_pretrained", classmethod(counting))
    extra = frames / "b.jpg"
    rc = main(["predict", str(frames), str(extra), "--weights", str(checkpoint_path)])
    out = _lines(capsys)
    assert rc == 0 and len(loads) == 1
    assert [o["image"].rsplit("/", 1)[-1] for o in out] == ["a.png", "b.jpg", "c.JPEG", "b.jpg"]
    for o in out:
        lane = LaneOut.model_validate(o["lane"])  # the service's own schema
        side = lane.from_left if lane.head == "left" else lane.from_right
        assert side == lane.index and lane.lane_count is None
        assert set(o["lane"]) == set(LaneOut.model_fields)


def test_predict__numbers_are_rounded(checkpoint_path, frames, capsys):
    assert main(["predict", str(frames / "a.png"), "--weights", str(checkpoint_path)]) == 0
    out = json.loads(capsys.readouterr().out)
    for p in out["lane"]["probabilities"]["left"] + list(out["lane"]["uncertainty"].values()):
        assert p == round(p, 4)
    assert all(v == round(v, 2) for v in out["vanishing_point_px"])
    assert abs(sum(out["lane"]["probabilities"]["right"]) - 1.0) <= 5e-4


def test_predict__bad_image_among_good_ones_is_reported_and_others_printed(
    checkpoint_path, frames, capsys
):
    bad = frames / "zz_broken.jpg"
    bad.write_bytes(b"just text\n")
    rc = main(["predict", str(frames), "--weights", str(checkpoint_path)])
    captured = capsys.readouterr()
    assert rc == 2
    assert len(captured.out.splitlines()) == 3
    assert "zz_broken.jpg" in captured.err and "not a JPEG or PNG" in captured.err


def test_predict__empty_folder_fails_before_loading(tmp_path, capsys):
    rc = main(["predict", str(tmp_path), "--weights", str(tmp_path / "missing.pt")])
    err = capsys.readouterr().err
    assert rc == 2 and "no .jpg" in err and "weights" not in err
