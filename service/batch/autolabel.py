"""Label a team's own drives from the map and the fix: recorded drives -> a labelled folder.

No public data set has ego-lane labels, but a fleet that records video and GNSS on roads
an HD map covers holds what is needed to label its own frames. Over a whole drive the
offline lane model (:mod:`mapmatch.lanemodel`: GNSS lateral term, lane graph and motion,
forward-backward) knows the lane with high confidence on most stretches, **without the
camera**: that is what makes the labels independent of the network they will train.

Per fix (:func:`label_drive`):

1. decode the drive with the lane model and no camera term (:func:`decode_without_camera`,
   the one call into the lane model); by default the model with the lateral GNSS offset
   in its state (:data:`DEFAULT_LANE_MODEL`), since no frame is used;
2. keep the fix when its smoothed posterior of the decoded (Viterbi) lane is at least
   ``min_posterior`` and it lies at least ``margin_s`` seconds from every lane change of
   the decoded sequence (the moment of a change is the least certain part of a drive,
   and a frame taken mid-change shows the car on the line);
3. label it ``left = lane from the left``, ``right = lane_count - 1 - left``.

Every fix that is not kept gets one reason (:data:`REASONS`). :func:`write_labelled_folder`
writes the kept frames in the format ``lanenav train`` reads through ``train.real_data``
(:mod:`model.labelled_folder`: ``labels.jsonl`` with ``file``, ``left``, ``right``,
``lane_count``; no vanishing point or horizon, so the geometric loss is skipped) and a
``manifest.json`` mapping every labelled file to its source fix.

:func:`label_quality` scores the decisions against a simulator's truth (``truth.csv`` of
``lanenav simulate-drive``) over a grid of thresholds: the label-quality curve.
"""

from __future__ import annotations

import csv
import json
import logging
import math
import shutil
from collections import Counter
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from mapmatch.lanemodel import LaneModel, LaneModelParams, LaneObservation
from service.batch.errors import BatchError
from service.batch.frames import FrameRef, iter_frames
from service.batch.tracks import Track
from service.localize import lane_model_on
from service.settings import default_lane_model_params

log = logging.getLogger(__name__)

#: Default smoothed-posterior threshold and lane-change margin (seconds): the pair of
#: ``lanenav bench autolabel``'s grid with the most correct labels among those that keep
#: at least 40 % of the fixes, on simulated drives of the training maps at GNSS sigma
#: 2.5 m, decoded with the default lane model (MODEL.md "Fleet self-training"). The
#: simulator's lane changes take 4 s.
DEFAULT_MIN_POSTERIOR = 0.98
DEFAULT_MARGIN_S = 5.0
#: The lane model autolabel decodes with (:data:`LANE_MODELS`): the GNSS offset in the
#: state. Autolabel decodes without the camera, the case where the offset state helps
#: (a lasting GNSS error is counted once, not once per fix); it kept more correct labels
#: than the independent-fix model at every kept share of the curve (MODEL.md). The
#: service (``/localize``, ``lanenav correct``) keeps the settings' model.
DEFAULT_LANE_MODEL = "offset"

# Why a fix was not kept, in the order the checks run (one reason per fix).
UNUSABLE = "unusable fix"
NO_ROAD = "no road matched"
LOW_POSTERIOR = "posterior below the threshold"
NEAR_CHANGE = "near a decoded lane change"
NO_FRAME = "no frame"
REASONS = (UNUSABLE, NO_ROAD, LOW_POSTERIOR, NEAR_CHANGE, NO_FRAME)

MANIFEST_FORMAT = "lanenav.autolabel"
MANIFEST_VERSION = 1


def _independent(p: LaneModelParams) -> LaneModelParams:
    """Every fix and every frame an independent measurement (lane model v1, the
    service's default before issue 24): no GNSS offset in the state, one scale, the
    camera always locked."""
    return replace(
        p,
        gnss_offset_share=0.0,
        gnss_offset_cells=1,
        gnss_scale_factors=(1.0,),
        gnss_scale_prior=(1.0,),
        gnss_white_prior=0.0,
        camera_modes=("locked",),
        camera_mode_prior=(1.0,),
    )


def _offset(p: LaneModelParams) -> LaneModelParams:
    """The lateral GNSS offset in the state (lane model v2): issue 24's tested setting
    (docs/BENCHMARKS.md "Lane model v2: default"), every frame independent (the camera
    always locked), the other parameters the settings'."""
    return replace(
        p,
        gnss_offset_share=0.75,
        gnss_offset_cells=15,
        gnss_scale_factors=(0.5, 1.0, 2.0),
        gnss_scale_prior=(0.25, 0.5, 0.25),
        gnss_white_prior=0.5,
        camera_modes=("locked",),
        camera_mode_prior=(1.0,),
    )


def _camera(p: LaneModelParams) -> LaneModelParams:
    """Lane model v2 with the camera's persistent error in the state too (issue 24;
    opt-in, not the settings' default): the camera may be locked on the lane or one lane
    off on either side for a few seconds at a time (docs/BENCHMARKS.md "Lane model v2:
    the camera's persistent error")."""
    return replace(
        _offset(p),
        camera_modes=("locked", "left", "right"),
        camera_mode_prior=(0.98, 0.01, 0.01),
        camera_mode_tau_s=3.0,
    )


#: The lane models a drive can be decoded with, from the settings' parameters:
#: ``settings`` as they are (the service's model), ``independent`` (v1: every fix and
#: frame independent), ``offset`` (v2: the GNSS offset in the state, every frame
#: independent) and ``camera`` (v2 with the camera's persistent error in the state: the
#: opt-in) whatever the settings say about the GNSS error and the camera.
LANE_MODELS: dict[str, Callable[[LaneModelParams], LaneModelParams]] = {
    "settings": lambda p: p,
    "independent": _independent,
    "offset": _offset,
    "camera": _camera,
}


@dataclass(frozen=True, slots=True)
class AutolabelOptions:
    """``min_posterior`` in (0, 1]; ``margin_s`` >= 0 seconds (see the module docstring);
    ``lane_model`` one of :data:`LANE_MODELS`, what the drives are decoded with."""

    min_posterior: float = DEFAULT_MIN_POSTERIOR
    margin_s: float = DEFAULT_MARGIN_S
    lane_model: str = DEFAULT_LANE_MODEL

    def __post_init__(self) -> None:
        if self.lane_model not in LANE_MODELS:
            raise ValueError(
                f"lane_model must be one of {', '.join(LANE_MODELS)}, got {self.lane_model!r}"
            )
        if not 0.0 < self.min_posterior <= 1.0:
            raise ValueError(f"min_posterior must be in (0, 1], got {self.min_posterior}")
        if not (self.margin_s >= 0.0 and math.isfinite(self.margin_s)):
            raise ValueError(f"margin_s must be >= 0 seconds, got {self.margin_s}")


@dataclass(frozen=True, slots=True)
class DecodedFix:
    """The camera-free decode at one fix: the Viterbi lane (from the left) on the matched
    carriageway, its smoothed posterior, the map's id of that lane, and the distance in
    time to the nearest decoded lane change (``inf`` when the drive has none)."""

    lane_from_left: int
    lane_count: int
    posterior: float
    map_lane_id: str
    change_distance_s: float


@dataclass(frozen=True, slots=True)
class FixLabel:
    """The decision at fix ``k`` of a track: ``reason`` None when kept."""

    k: int
    decoded: DecodedFix | None
    reason: str | None

    @property
    def kept(self) -> bool:
        return self.reason is None

    @property
    def left(self) -> int:
        assert self.decoded is not None
        return self.decoded.lane_from_left

    @property
    def right(self) -> int:
        assert self.decoded is not None
        return self.decoded.lane_count - 1 - self.decoded.lane_from_left


@dataclass(frozen=True, slots=True)
class DriveLabels:
    """One drive's decisions, one :class:`FixLabel` per fix of ``track`` (same order)."""

    track: Track
    refs: tuple[FrameRef, ...]
    labels: tuple[FixLabel, ...]
    video: str | None = None

    @property
    def kept(self) -> int:
        return sum(1 for lab in self.labels if lab.kept)

    def reasons(self) -> Counter[str]:
        return Counter(lab.reason for lab in self.labels if lab.reason is not None)


# ------------------------------------------------------------------ the lane model


def decode_without_camera(
    hdmap: Any, lane_model: LaneModel, track: Track
) -> tuple[dict[int, DecodedFix], dict[int, str]]:
    """Decode ``track`` with the lane model from GNSS, map and motion alone.

    Returns ``(decoded, skipped)``: per fix index of ``track.fixes`` either its
    :class:`DecodedFix` or the reason it was not decoded (:data:`UNUSABLE`,
    :data:`NO_ROAD`). This is the one place that calls the lane model's offline API
    (``LaneObservation.from_match`` without a camera likelihood, ``LaneModel.decode``,
    ``LaneModel.shift``), so that a change of that API is adapted here only.
    """

    skipped: dict[int, str] = {}
    chain: list[tuple[int, Any, LaneObservation]] = []
    for k, f in enumerate(track.fixes):
        if not f.usable or f.t_s is None:
            skipped[k] = UNUSABLE
            continue
        try:
            fix = f.gnss_fix()
        except (TypeError, ValueError):
            skipped[k] = UNUSABLE
            continue
        match = hdmap.match(fix)
        if match is None:
            skipped[k] = NO_ROAD
            continue
        obs = LaneObservation.from_match(match, fix.accuracy_m, float(f.t_s), None, fix.speed_mps)
        chain.append((k, match, obs))
    if not chain:
        return {}, skipped
    dc = lane_model.decode([obs for _, _, obs in chain])
    # A change lies between two consecutive decoded fixes; carriageways the lane graph
    # does not link count as a change too (the lane is not known to continue).
    changes: list[tuple[float, float]] = []
    for n in range(len(chain) - 1):
        a, b = chain[n][2], chain[n + 1][2]
        shift = lane_model.shift(a, b, dc.path[n], dc.path[n + 1])
        if shift != 0:
            changes.append((a.t_s, b.t_s))
    starts = np.array([c[0] for c in changes])
    ends = np.array([c[1] for c in changes])
    decoded: dict[int, DecodedFix] = {}
    for n, (k, match, obs) in enumerate(chain):
        lane = int(dc.path[n])
        if changes:
            t = obs.t_s
            dist = float(np.min(np.maximum(np.maximum(starts - t, t - ends), 0.0)))
        else:
            dist = math.inf
        decoded[k] = DecodedFix(
            lane_from_left=lane,
            lane_count=int(match.lane_count),
            posterior=float(dc.smoothed[n][lane]),
            map_lane_id=str(match.lanes[lane].id),
            change_distance_s=dist,
        )
    return decoded, skipped


def lane_model_for(hdmap: Any, kind: str = DEFAULT_LANE_MODEL) -> LaneModel:
    """A lane model of :data:`LANE_MODELS` on ``hdmap``."""
    if kind not in LANE_MODELS:
        raise ValueError(f"lane model must be one of {', '.join(LANE_MODELS)}, got {kind!r}")
    return lane_model_on(hdmap, LANE_MODELS[kind](default_lane_model_params()))


# ------------------------------------------------------------------ decisions


def decide(
    decoded: dict[int, DecodedFix],
    skipped: dict[int, str],
    refs: Sequence[FrameRef],
    options: AutolabelOptions,
) -> tuple[FixLabel, ...]:
    """One :class:`FixLabel` per fix (``len(refs)`` of them), reasons in the order of
    :data:`REASONS`."""
    out = []
    for k, ref in enumerate(refs):
        d = decoded.get(k)
        if d is None:
            out.append(FixLabel(k, None, skipped.get(k, UNUSABLE)))
        elif d.posterior < options.min_posterior:
            out.append(FixLabel(k, d, LOW_POSTERIOR))
        elif d.change_distance_s < options.margin_s:
            out.append(FixLabel(k, d, NEAR_CHANGE))
        elif ref.path is None and ref.video_index is None:
            out.append(FixLabel(k, d, NO_FRAME))
        else:
            out.append(FixLabel(k, d, None))
    return tuple(out)


def label_drive(
    hdmap: Any,
    lane_model: LaneModel,
    track: Track,
    refs: Sequence[FrameRef],
    options: AutolabelOptions,
    video: str | Path | None = None,
) -> DriveLabels:
    """Decide every fix of ``track`` (one :class:`FrameRef` per fix, see
    :func:`service.batch.frames.plan_frames`)."""
    if len(refs) != len(track.fixes):
        raise ValueError("one frame reference per fix is needed")
    decoded, skipped = decode_without_camera(hdmap, lane_model, track)
    return DriveLabels(
        track=track,
        refs=tuple(refs),
        labels=decide(decoded, skipped, refs, options),
        video=None if video is None else str(video),
    )


# ------------------------------------------------------------------ the labelled folder


@dataclass(frozen=True, slots=True)
class FolderSummary:
    """What :func:`write_labelled_folder` wrote: ``kept`` frames of ``fixes``, the
    reasons of the others (a frame that could not be read counts as ``no frame``)."""

    out_dir: str
    fixes: int
    kept: int
    reasons: dict[str, int]


def check_out_dir(out_dir: str | Path) -> Path:
    """``out_dir`` if it is missing or an empty folder; refuse anything else, so that no
    earlier labelled folder is overwritten or mixed into."""
    out = Path(out_dir)
    if out.exists() and (not out.is_dir() or any(out.iterdir())):
        raise BatchError(f"{out}: exists and is not an empty folder (give a new --out)")
    return out


def _write_frame(out: Path, stem: str, ref: FrameRef, img: Any) -> str:
    """Write one kept frame under ``out`` as ``stem`` plus a suffix; returns its name."""
    import cv2

    name = f"{stem}{ref.path.suffix.lower()}" if ref.path is not None else f"{stem}.jpg"
    (out / name).parent.mkdir(parents=True, exist_ok=True)
    if ref.path is not None:
        shutil.copyfile(ref.path, out / name)
    elif not cv2.imwrite(str(out / name), img, [cv2.IMWRITE_JPEG_QUALITY, 95]):
        raise BatchError(f"{out / name}: cannot write the frame")
    return name


def _write_drive(
    out: Path, i: int, drive: DriveLabels
) -> tuple[list[dict[str, Any]], dict[str, dict[str, Any]], Counter[str]]:
    """The kept frames of drive ``i``: their ``labels.jsonl`` rows, manifest entries and
    the drive's reasons (a frame that cannot be read turns into ``no frame``)."""
    kept = [lab for lab in drive.labels if lab.kept]
    refs = [drive.refs[lab.k] for lab in kept]
    reasons = drive.reasons()
    rows: list[dict[str, Any]] = []
    files: dict[str, dict[str, Any]] = {}
    for lab, ref, (img, note) in zip(kept, refs, iter_frames(refs, video=drive.video), strict=True):
        if img is None:
            log.info("fix %d of %s: %s", lab.k, drive.track.path, note)
            reasons[NO_FRAME] += 1
            continue
        d, fix = lab.decoded, drive.track.fixes[lab.k]
        assert d is not None
        name = _write_frame(out, f"{i:03d}/{lab.k:06d}", ref, img)
        rows.append(
            {"file": name, "left": lab.left, "right": lab.right, "lane_count": d.lane_count}
        )
        files[name] = {
            "track": drive.track.path,
            "row": fix.row,
            "image": ref.name if ref.name is not None else fix.image,
            "timestamp": fix.t_s,
            "posterior": round(d.posterior, 6),
            "map_lane_id": d.map_lane_id,
            "lane_from_left": d.lane_from_left,
            "lane_count": d.lane_count,
        }
    return rows, files, reasons


def write_labelled_folder(
    out_dir: str | Path,
    drives: Sequence[DriveLabels],
    *,
    map_path: str,
    options: AutolabelOptions,
) -> FolderSummary:
    """Write the kept frames of ``drives`` into ``out_dir`` (``NNN/KKKKKK.ext`` per drive
    ``NNN`` and fix ``KKKKKK``), ``labels.jsonl`` and ``manifest.json``.

    Image files are copied byte for byte once they decode (the trainer reads them through
    the service's own crop and resize); video frames are written as JPEG (quality 95).
    """
    out = check_out_dir(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    labels: list[dict[str, Any]] = []
    files: dict[str, dict[str, Any]] = {}
    per_drive = []
    reasons: Counter[str] = Counter()
    for i, drive in enumerate(drives):
        rows, drive_files, drive_reasons = _write_drive(out, i, drive)
        labels.extend(rows)
        files.update(drive_files)
        reasons.update(drive_reasons)
        per_drive.append(
            {
                "track": drive.track.path,
                "fixes": len(drive.labels),
                "kept": len(rows),
                "not_kept": dict(sorted(drive_reasons.items())),
            }
        )
    (out / "labels.jsonl").write_text("".join(json.dumps(row) + "\n" for row in labels))
    manifest = {
        "format": MANIFEST_FORMAT,
        "format_version": MANIFEST_VERSION,
        "about": "frames labelled by lanenav autolabel: the lane of the camera-free offline "
        "lane model (GNSS + map + motion); timestamp = seconds on the track's clock, row = "
        "the fix's data row in the track file",
        "map": map_path,
        "min_posterior": options.min_posterior,
        "margin_s": options.margin_s,
        "lane_model": options.lane_model,
        "drives": per_drive,
        "files": files,
    }
    (out / "manifest.json").write_text(json.dumps(manifest, indent=2) + "\n")
    return FolderSummary(
        out_dir=str(out),
        fixes=sum(len(d.labels) for d in drives),
        kept=len(labels),
        reasons=dict(sorted(reasons.items())),
    )


# ------------------------------------------------------------------ label quality


@dataclass(frozen=True, slots=True)
class QualityPoint:
    """Label quality at one ``(min_posterior, margin_s)``: ``kept`` of ``fixes`` fixes
    (every fix of the drives), ``correct`` of the kept equal to the truth (left and
    right; a kept fix whose truth is unknown counts as wrong). ``kept_multi`` and
    ``correct_multi``: the same on carriageways of two lanes or more (a one-lane road
    labels itself)."""

    min_posterior: float
    margin_s: float
    fixes: int
    kept: int
    correct: int
    kept_multi: int = 0
    correct_multi: int = 0

    @property
    def kept_share(self) -> float:
        return self.kept / self.fixes if self.fixes else math.nan

    @property
    def correct_share(self) -> float:
        return self.correct / self.kept if self.kept else math.nan

    @property
    def correct_share_multi(self) -> float:
        return self.correct_multi / self.kept_multi if self.kept_multi else math.nan


def read_truth(path: str | Path) -> dict[int, tuple[int, int] | None]:
    """``{timestamp in ms: (lane_from_left, lane_count) or None}`` of a ``truth.csv``
    (``lanenav simulate-drive``); None where the simulator does not know the lane."""
    try:
        with open(path, newline="", encoding="utf-8") as f:
            rows = list(csv.DictReader(f))
    except OSError as e:
        raise BatchError(f"{path}: cannot read ({e})") from e
    need = ("timestamp", "lane_from_left", "lane_count")
    if not rows or any(c not in rows[0] for c in need):
        raise BatchError(f"{path}: needs rows with columns {', '.join(need)}")
    out: dict[int, tuple[int, int] | None] = {}
    for r in rows:
        try:
            key = round(float(r["timestamp"]) * 1000)
        except ValueError:
            continue
        try:
            out[key] = (int(r["lane_from_left"]), int(r["lane_count"]))
        except ValueError:
            out[key] = None
    return out


def label_quality(
    drives: Sequence[tuple[DriveLabels, dict[int, tuple[int, int] | None]]],
    thresholds: Sequence[float],
    margins_s: Sequence[float],
) -> list[QualityPoint]:
    """The label-quality curve of decided drives (each with its :func:`read_truth`) over
    every ``(threshold, margin)`` pair. Frames play no part: a fix counts as kept when
    the decode alone keeps it (a frame source that fails is not a label error)."""
    points = []
    for thr in thresholds:
        for margin in margins_s:
            fixes = kept = correct = kept_multi = correct_multi = 0
            for drive, truth in drives:
                for lab, fix in zip(drive.labels, drive.track.fixes, strict=True):
                    fixes += 1
                    d = lab.decoded
                    if d is None or d.posterior < thr or d.change_distance_s < margin:
                        continue
                    true = None if fix.t_s is None else truth.get(round(fix.t_s * 1000))
                    ok = int(true == (d.lane_from_left, d.lane_count))
                    kept += 1
                    correct += ok
                    if d.lane_count > 1:
                        kept_multi += 1
                        correct_multi += ok
            points.append(
                QualityPoint(thr, margin, fixes, kept, correct, kept_multi, correct_multi)
            )
    return points


__all__ = [
    "DEFAULT_LANE_MODEL",
    "DEFAULT_MARGIN_S",
    "DEFAULT_MIN_POSTERIOR",
    "LANE_MODELS",
    "REASONS",
    "AutolabelOptions",
    "DecodedFix",
    "DriveLabels",
    "FixLabel",
    "FolderSummary",
    "QualityPoint",
    "check_out_dir",
    "decide",
    "decode_without_camera",
    "label_drive",
    "label_quality",
    "lane_model_for",
    "read_truth",
    "write_labelled_folder",
]
