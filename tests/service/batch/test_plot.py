"""The correction plot: tracks by colour, marks, a view that follows the drive (issue 20)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from service.batch.correct import DriveCorrector, lane_polylines_near
from service.batch.outputs import write_plot
from tests.service.batch.conftest import make_drive, write_drive


def test_plot_view__follows_a_long_drive_with_equal_aspect() -> None:
    from service.batch.outputs import MAX_VIEW_RATIO, plot_view

    east = np.stack([np.linspace(0, 5000, 50), np.linspace(0, 100, 50)], axis=1)
    v = plot_view(east)
    size = v.hi - v.lo
    assert size[0] / size[1] == pytest.approx(MAX_VIEW_RATIO)  # not a square
    assert v.figsize_in[0] > 2 * v.figsize_in[1]
    assert np.all(v.lo <= east.min(axis=0)) and np.all(v.hi >= east.max(axis=0))
    # a compact drive keeps its own shape (nothing to widen beyond the margin)
    box = np.array([[0.0, 0.0], [300.0, 200.0]])
    s2 = plot_view(box).hi - plot_view(box).lo
    assert s2[0] / s2[1] == pytest.approx(1.5)
    north = plot_view(east[:, ::-1])
    assert north.figsize_in[1] > 2 * north.figsize_in[0]


def test_write_plot__colours_marks_and_legend(oracle_localizer, hdmap, tmp_path: Path) -> None:
    import dataclasses

    track = write_drive(make_drive(hdmap, n=12), tmp_path / "drive")
    res = DriveCorrector(oracle_localizer).correct_file(track)
    rows = list(res.rows)
    rows[3] = dataclasses.replace(rows[3], accepted=False)
    labels = write_plot(tmp_path / "p.png", rows, hdmap.to_local,
                        lane_polylines_near(hdmap, rows), latlon_grid=True)  # fmt: skip
    assert labels[:2] == ["raw GNSS fix", "corrected fix"]
    assert "had a camera frame" in labels and "low confidence" in labels
    assert not any(lab.startswith("lane ") for lab in labels)  # colours are not lanes
    import cv2

    img = cv2.imread(str(tmp_path / "p.png"))
    assert img is not None and img.std() > 5
