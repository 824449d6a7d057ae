"""A sanity check of a model on real road frames that carry lane-line labels only.

No public dataset labels the ego-lane index, but TuSimple (``label_data.json``) and
CULane (``*.lines.txt``) label the lane lines near the ego vehicle. Extending each line
linearly from its lowest labelled points to the bottom image row and counting the lines
left and right of the image centre gives a *lower bound*: ``L`` lines on the left mean at
least ``L - 1`` lanes between the ego lane and the left road boundary (the outermost
labelled line may itself be the road edge). A decision is *consistent* when the chosen
head's index is at least that bound (capped at ``M - 1``). Frames without labels only
contribute acceptance and uncertainty.

The bound is not an accuracy: it can only catch a model that undercounts. The accuracy
comes from hand labels (``real_photo_labels.json`` beside this module; the protocol is in
MODEL.md): lanes between the ego lane and each boundary of the car's own carriageway,
labelled by two independent passes and kept on the sides where they agree. They are for
measuring only: never train, calibrate or choose a threshold on these frames.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

IMAGE_SUFFIXES = (".jpg", ".jpeg", ".png")
HEADS = ("left", "right")
#: The hand labels of the real frames in ``../shared/data/frames`` (paths relative to it).
HAND_LABELS = Path(__file__).resolve().with_name("real_photo_labels.json")


@dataclass(frozen=True, slots=True)
class HandLabel:
    """Lanes between the ego lane and the left / right boundary of the carriageway, or
    None where the two labelling passes did not both give the same number."""

    left: int | None
    right: int | None

    def side(self, head: str) -> int | None:
        return self.left if head == "left" else self.right


def read_hand_labels(path: Path = HAND_LABELS) -> dict[str, HandLabel]:
    """``{relative image path: HandLabel}`` from a labels file (``frames`` rows with
    ``file``, ``left``, ``right``: the agreed labels)."""
    data = json.loads(Path(path).read_text(encoding="utf-8"))
    out = {}
    for row in data["frames"]:
        out[row["file"]] = HandLabel(row.get("left"), row.get("right"))
    return out


def _hand_label_for(img: Path, root: Path, labels: dict[str, HandLabel]) -> HandLabel | None:
    """The label whose path is the frame's path relative to ``root`` or a tail of it (so a
    sub-folder of the labelled folder finds its labels too)."""
    rel = img.relative_to(root).as_posix()
    if rel in labels:
        return labels[rel]
    full = img.resolve().as_posix()
    for key, label in labels.items():
        if full.endswith("/" + key):
            return label
    return None


@dataclass(frozen=True, slots=True)
class LineBounds:
    """Lane lines left/right of the image centre at the bottom row of one frame."""

    left_lines: int
    right_lines: int

    @property
    def min_left(self) -> int:
        return max(0, self.left_lines - 1)

    @property
    def min_right(self) -> int:
        return max(0, self.right_lines - 1)


def bottom_x(points_xy: np.ndarray, height: int, lowest: int = 5) -> float | None:
    """x where a lane line, extended linearly from its ``lowest`` lowest points, meets the
    bottom row ``y = height - 1`` (None for fewer than 2 points or a horizontal fit)."""
    p = np.asarray(points_xy, dtype=np.float64).reshape(-1, 2)
    if len(p) < 2:
        return None
    p = p[np.argsort(p[:, 1])][-lowest:]
    if np.ptp(p[:, 1]) < 1e-6:
        return None
    slope, intercept = np.polyfit(p[:, 1], p[:, 0], 1)  # x = slope * y + intercept
    return float(slope * (height - 1) + intercept)


def line_bounds(lines: list[np.ndarray], width: int, height: int) -> LineBounds:
    xs = [x for x in (bottom_x(line, height) for line in lines) if x is not None]
    centre = (width - 1) / 2
    return LineBounds(sum(x < centre for x in xs), sum(x > centre for x in xs))


def read_tusimple(label_file: Path) -> dict[Path, list[np.ndarray]]:
    """Lane lines per frame of a TuSimple ``label_data.json`` (one JSON object a line)."""
    out = {}
    for line in label_file.read_text().splitlines():
        if not line.strip():
            continue
        row = json.loads(line)
        ys = np.asarray(row["h_samples"], dtype=np.float64)
        lanes = []
        for xs in row["lanes"]:
            xs = np.asarray(xs, dtype=np.float64)
            ok = xs >= 0
            if ok.sum() >= 2:
                lanes.append(np.stack([xs[ok], ys[ok]], axis=1))
        out[label_file.parent / row["raw_file"]] = lanes
    return out


def read_culane(lines_file: Path) -> list[np.ndarray]:
    """Lane lines of one CULane ``*.lines.txt`` (one line a row: ``x y x y ...``)."""
    lanes = []
    for row in lines_file.read_text().splitlines():
        v = np.asarray(row.split(), dtype=np.float64)
        if len(v) >= 4:
            lanes.append(v.reshape(-1, 2))
    return lanes


def collect_frames(root: Path) -> list[tuple[Path, list[np.ndarray] | None]]:
    """Every image under ``root`` with its lane lines where a label file gives them."""
    labelled: dict[Path, list[np.ndarray]] = {}
    for lf in root.rglob("label_data.json"):
        labelled.update(read_tusimple(lf))
    frames = []
    for img in sorted(p for p in root.rglob("*") if p.suffix.lower() in IMAGE_SUFFIXES):
        lines = labelled.get(img)
        culane = img.with_suffix(".lines.txt")
        if lines is None and culane.is_file():
            lines = read_culane(culane)
        frames.append((img, lines))
    return frames


@dataclass(frozen=True, slots=True)
class RealFrameResult:
    file: str
    head: str
    index: int
    uncertainty: float
    accepted: bool
    min_left: int | None
    min_right: int | None
    consistent: bool | None
    # Most probable class of each head, and the hand labels (None: unlabelled side).
    argmax_left: int = -1
    argmax_right: int = -1
    label_left: int | None = None
    label_right: int | None = None


def score_hand_labels(results: list[RealFrameResult], num_classes: int) -> dict:
    """Accuracy against the hand labels.

    ``head_accuracy``: over every labelled side, is that head's most probable class the
    label (a label >= ``num_classes`` is out of range for the head, so always wrong).
    ``decision_precision`` / ``decision_coverage``: over the frames whose *chosen* head is
    labelled, the share of accepted decisions that are right, and the share accepted.
    ``always_zero``: the same sides answered 0, the floor a constant answer reaches;
    ``chance``: 1 / ``num_classes``.
    """
    sides = []  # (label, argmax)
    decisions = []  # (accepted, correct)
    for r in results:
        for head in HEADS:
            label = r.label_left if head == "left" else r.label_right
            if label is None:
                continue
            sides.append((label, r.argmax_left if head == "left" else r.argmax_right))
            if head == r.head:
                decisions.append((r.accepted, r.index == label))
    accepted = [ok for acc, ok in decisions if acc]

    def share(values):
        return float(np.mean(values)) if values else None

    return {
        "labelled_sides": len(sides),
        "labelled_frames": sum(
            1 for r in results if r.label_left is not None or r.label_right is not None
        ),
        "out_of_range_sides": sum(1 for label, _ in sides if label >= num_classes),
        "head_accuracy": share([label == am for label, am in sides]),
        "head_correct": sum(label == am for label, am in sides),
        "always_zero": share([label == 0 for label, _ in sides]),
        "chance": 1.0 / num_classes,
        "decisions_labelled": len(decisions),
        "decisions_accepted": len(accepted),
        "decisions_accepted_correct": int(sum(accepted)),
        "decision_precision": share(accepted),
        "decision_coverage": share([acc for acc, _ in decisions]),
    }


def check_frames(
    predictor,
    root: Path,
    num_classes: int = 3,
    hand_labels: dict[str, HandLabel] | None = None,
) -> dict:
    """Run ``predictor`` (an :class:`~model.predictor.EgoLanePredictor`) on the frames
    under ``root`` and summarise acceptance, uncertainty, lower-bound consistency and,
    where ``hand_labels`` cover frames, accuracy (:func:`score_hand_labels`)."""
    import cv2

    results = []
    for img_path, lines in collect_frames(root):
        img = cv2.imread(str(img_path), cv2.IMREAD_COLOR)
        if img is None:
            continue
        pred = predictor.predict(img)
        bounds = line_bounds(lines, img.shape[1], img.shape[0]) if lines else None
        consistent = None
        if bounds is not None:
            need = bounds.min_left if pred.head == "left" else bounds.min_right
            consistent = bool(pred.index >= min(need, num_classes - 1))
        hand = _hand_label_for(img_path, root, hand_labels) if hand_labels else None
        results.append(
            RealFrameResult(
                file=str(img_path.relative_to(root)),
                head=pred.head,
                index=int(pred.index),
                uncertainty=float(pred.uncertainty[pred.head]),
                accepted=bool(pred.accepted),
                min_left=bounds.min_left if bounds else None,
                min_right=bounds.min_right if bounds else None,
                consistent=consistent,
                argmax_left=int(np.argmax(pred.probs["left"])),
                argmax_right=int(np.argmax(pred.probs["right"])),
                label_left=hand.left if hand else None,
                label_right=hand.right if hand else None,
            )
        )
    labelled = [r for r in results if r.consistent is not None]
    accepted_labelled = [r for r in labelled if r.accepted]
    return {
        "frames": len(results),
        "labelled": len(labelled),
        "accepted_share": float(np.mean([r.accepted for r in results])) if results else None,
        "mean_uncertainty": float(np.mean([r.uncertainty for r in results])) if results else None,
        "consistent_share": float(np.mean([r.consistent for r in labelled])) if labelled else None,
        "consistent_share_accepted": (
            float(np.mean([r.consistent for r in accepted_labelled])) if accepted_labelled else None
        ),
        "hand_labels": score_hand_labels(results, num_classes) if hand_labels else None,
        "results": [asdict(r) for r in results],
    }
