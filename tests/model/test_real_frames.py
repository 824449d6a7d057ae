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


def _result(head, index, accepted, am_left, am_right, label_left, label_right):
    from model.real_frames import RealFrameResult

    return RealFrameResult(
        file="f.jpg",
        head=head,
        index=index,
        uncertainty=0.1,
        accepted=accepted,
        min_left=None,
        min_right=None,
        consistent=None,
        argmax_left=am_left,
        argmax_right=am_right,
        label_left=label_left,
        label_right=label_right,
    )


def test_score_hand_labels__counts_sides_decisions_and_the_floor():
    from model.real_frames import score_hand_labels

    results = [
        # both sides labelled, left right, right wrong; accepted decision on the left: right
        _result("left", 1, True, 1, 0, 1, 2),
        # only the right side labelled (3: out of range for M = 3, never right)
        _result("right", 2, True, 0, 2, None, 3),
        # left labelled 0 and answered 0; the decision (right head) is on an unlabelled side
        _result("right", 0, False, 0, 0, 0, None),
        # nothing labelled: ignored
        _result("left", 0, True, 0, 0, None, None),
    ]
    s = score_hand_labels(results, num_classes=3)
    assert s["labelled_sides"] == 4 and s["labelled_frames"] == 3
    assert s["out_of_range_sides"] == 1
    assert s["head_correct"] == 2 and s["head_accuracy"] == 0.5
    assert s["always_zero"] == 0.25
    # decisions on a labelled head: frames 1 and 2, both accepted, one right
    assert s["decisions_labelled"] == 2 and s["decisions_accepted"] == 2
    assert s["decisions_accepted_correct"] == 1 and s["decision_precision"] == 0.5
    assert s["decision_coverage"] == 1.0


def test_check_frames__matches_hand_labels_by_relative_path(tmp_path):
    import cv2

    from model.real_frames import HandLabel, check_frames

    (tmp_path / "a").mkdir()
    for name in ("a/x.jpg", "a/y.jpg"):
        cv2.imwrite(str(tmp_path / name), np.full((40, 60, 3), 90, np.uint8))

    class Stub:
        def predict(self, img):
            from model.predictor import LanePrediction

            return LanePrediction(
                head="right",
                index=1,
                probs={"left": (0.7, 0.2, 0.1), "right": (0.1, 0.8, 0.1)},
                uncertainty={"left": 0.4, "right": 0.2},
                accepted=True,
                vanishing_point_px=(30.0, 10.0),
                horizon=(0.0, 1.0, -10.0),
            )

    labels = {"a/x.jpg": HandLabel(left=0, right=2)}
    report = check_frames(Stub(), tmp_path, 3, labels)
    s = report["hand_labels"]
    assert s["labelled_frames"] == 1 and s["labelled_sides"] == 2
    assert s["head_correct"] == 1  # left argmax 0 == 0; right argmax 1 != 2
    assert s["decisions_accepted"] == 1 and s["decisions_accepted_correct"] == 0
    # A sub-folder of the labelled root still finds its labels (tail match).
    sub = check_frames(Stub(), tmp_path / "a", 3, labels)
    assert sub["hand_labels"]["labelled_frames"] == 1

