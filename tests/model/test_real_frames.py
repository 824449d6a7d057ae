"""Lane-line lower bounds on real frames (TuSimple / CULane labels)."""

from pathlib import Path

import numpy as np
import pytest

from model.real_frames import bottom_x, collect_frames, line_bounds, read_culane

SHARED_FRAMES = Path(__file__).resolve().parents[2].parent / "shared" / "data" / "frames"


def test_bottom_x__extends_the_lowest_points_linearly():
    # x = 2 y + 10 through y = 100..140; bottom row of a 200 px image is y = 199.
    pts = np.array([[2 * y + 10, y] for y in range(100, 141, 10)], float)
    assert bottom_x(pts, 200) == pytest.approx(2 * 199 + 10)
    assert bottom_x(np.array([[5.0, 7.0]]), 200) is None


def test_line_bounds__counts_lines_either_side_of_the_centre():
    lines = [np.array([[x0 + 0.0, 0.0], [x0 + 0.0, 50.0]]) for x0 in (10, 40, 60, 90)]
    b = line_bounds(lines, 100, 60)
    assert (b.left_lines, b.right_lines, b.min_left, b.min_right) == (2, 2, 1, 1)


def test_read_culane__pairs_of_numbers(tmp_path):
    f = tmp_path / "a.lines.txt"
    f.write_text("1.5 590 3.0 580 \n10 590\n")
    lanes = read_culane(f)
    assert len(lanes) == 1 and lanes[0].shape == (2, 2)


@pytest.mark.skipif(not SHARED_FRAMES.is_dir(), reason="../shared/data/frames not present")
def test_collect_frames__finds_tusimple_and_culane_labels():
    frames = collect_frames(SHARED_FRAMES)
    labelled = [(p, lines) for p, lines in frames if lines]
    assert len(labelled) >= 20
    # TuSimple sample 0313-1/14900: the manifest's proxy says L=2, R=2.
    ((p, lines),) = [(p, lines) for p, lines in labelled if "0313-1/14900" in str(p)]
    b = line_bounds(lines, 512, 288)
    assert (b.left_lines, b.right_lines) == (2, 2)
