"""Offline correction of one recorded drive.

Per frame, the service's own composition (:class:`service.localize.Localizer`) gives the
per-frame observation: the network's two heads (run batched through
``predictor.predict_batch`` and handed to ``Localizer.localize`` as predictions), the
carriageway match, the camera's calibrated lane likelihood, the GNSS lateral term and
the snapped position of the frame alone. The offline stage then decodes the whole drive
at once with the same lane model (:mod:`mapmatch.lanemodel`) the service steps through
online: forward-backward over lane x GNSS offset, each fix's lane the maximum of its
smoothed posterior (which is also its confidence), and the
forward (filtered) posteriors, which equal what ``/localize`` would have answered with
the track token.

Fixes without a usable frame are still matched and decoded (GNSS and map only); fixes
without a road are kept, marked, and bridged by the chain (the transition from the fix
before to the fix after uses the whole gap).

A time gap longer than ``split_gap_s`` (``LANENAV_TRACK_SPLIT_GAP_S``) between two matched
fixes cuts the drive into segments, each decoded on its own: after minutes (or, with a
clock that jumps, decades) nothing of the lane before is left to carry over, and the
transition across such a gap would be sized by the gap. The first fix of each later
segment says so in its note, and the summary warns once.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from mapmatch.lanemodel import DecodedChain, LaneObservation
from service.batch.frames import FrameRef, iter_frames, plan_frames
from service.batch.outputs import CorrectedFix
from service.batch.tracks import Track, TrackFix, read_track
from service.settings import default_track_limits

log = logging.getLogger(__name__)


@dataclass(frozen=True, slots=True)
class CorrectionSummary:
    """One-screen summary of a corrected drive. ``mean_abs_lateral_correction_m``: mean
    of ``|lateral_correction_m|`` over corrected fixes, metres."""

    track: str
    fixes: int
    usable: int
    with_frame: int
    matched: int
    accepted: int
    lane_changes: int
    mean_abs_lateral_correction_m: float
    warnings: tuple[str, ...] = ()
    segments: int = 1


@dataclass(frozen=True, slots=True)
class CorrectionResult:
    """``rows``: one per fix of the track. ``filtered`` / ``smoothed``: the lane model's
    forward and forward-backward posteriors over the lanes (from the left) of each
    matched fix, keyed by the fix's index in ``track.fixes``."""

    rows: tuple[CorrectedFix, ...]
    summary: CorrectionSummary
    filtered: dict[int, tuple[float, ...]] = field(default_factory=dict)
    smoothed: dict[int, tuple[float, ...]] = field(default_factory=dict)


@dataclass(slots=True)
class _Step:
    """Working state of one usable fix."""

    k: int  # index into track.fixes
    fix: Any  # mapmatch.GnssFix
    match: Any = None  # RoadMatch | None
    obs: LaneObservation | None = None
    frame_lane: int | None = None
    frame_pos: Any = None  # SnappedPosition | None
    frame_accepted: bool | None = None
    frame_confidence: float | None = None
    notes: list[str] = field(default_factory=list)


class DriveCorrector:
    """Corrects drives with one :class:`~service.localize.Localizer` (model + map loaded
    once; reuse the object for many drives). ``split_gap_s``: see the module docstring
    (default: the settings')."""

    def __init__(
        self,
        localizer: Any,
        *,
        batch_size: int = 16,
        accept_threshold: float = 0.6,
        split_gap_s: float | None = None,
    ) -> None:
        if batch_size < 1:
            raise ValueError(f"batch_size must be >= 1, got {batch_size}")
        if split_gap_s is None:
            split_gap_s = default_track_limits().split_gap_s
        if not split_gap_s > 0:
            raise ValueError(f"split_gap_s must be > 0, got {split_gap_s}")
        self.split_gap_s = float(split_gap_s)
        self.localizer = localizer
        self.hdmap = localizer.hdmap
        self.predictor = localizer.predictor
        self.lane_model = localizer.lane_model
        self.batch_size = batch_size
        self.accept_threshold = accept_threshold

    @classmethod
    def from_paths(
        cls,
        map_path: str | Path,
        weights: str | Path | None = None,
        *,
        threshold: float | None = None,
        backend: str = "torch",
        **kwargs: Any,
    ) -> DriveCorrector:
        """Load the map and the weights the way the service does and compose them."""
        from mapmatch import HDMap
        from service.inference import load_predictor, settings_from_flags
        from service.localize import Localizer

        predictor = load_predictor(settings_from_flags(weights_path=weights, backend=backend, threshold=threshold))  # fmt: skip
        # lane model parameters from the settings (environment), as the service does
        return cls(Localizer(predictor, HDMap.load(map_path)), **kwargs)

    # -------------------------------------------------------------------------------------
    def correct_file(
        self,
        track_path: str | Path,
        *,
        images_dir: str | Path | None = None,
        video: str | Path | None = None,
        video_offset_s: float = 0.0,
        frames: Sequence[FrameRef] | None = None,
        progress: bool = False,
    ) -> CorrectionResult:
        """Read, plan frames (unless ``frames`` were planned already), correct. Raises
        ``TrackError``/``FrameError`` when the track or the frame source cannot be used at
        all."""
        track = read_track(track_path)
        if frames is not None:
            refs = list(frames)
        else:
            refs = plan_frames(
                track.fixes,
                track_path=track_path,
                images_dir=images_dir,
                video=video,
                video_offset_s=video_offset_s,
            )
        return self.correct(track, refs, video=video, progress=progress)

    def correct(
        self,
        track: Track,
        refs: Sequence[FrameRef],
        *,
        video: str | Path | None = None,
        progress: bool = False,
    ) -> CorrectionResult:
        """Correct ``track`` with one :class:`FrameRef` per fix (see :mod:`frames`)."""

        if len(refs) != len(track.fixes):
            raise ValueError("one frame reference per fix is needed")
        steps: list[_Step] = []
        pre_notes: dict[int, list[str]] = {}
        for k, f in enumerate(track.fixes):
            if not f.usable:
                pre_notes[k] = [f.problem or "unusable"]
                continue
            try:
                gf = f.gnss_fix()
            except ValueError as e:
                pre_notes[k] = [f"row {f.row}: {e}"]
                continue
            steps.append(_Step(k=k, fix=gf))
        self._per_frame(steps, refs, video, progress, len(track.fixes))
        chain, decoded, segments = self._decode(steps)
        return self._rows(track, refs, steps, chain, decoded, segments, pre_notes)

    # -------------------------------------------------------------------------------------
    def _frames(
        self, steps: Sequence[_Step], refs: Sequence[FrameRef], video: str | Path | None
    ) -> Iterator[tuple[np.ndarray | None, str | None]]:
        return iter_frames([refs[s.k] for s in steps], video=video)

    def _per_frame(
        self,
        steps: list[_Step],
        refs: Sequence[FrameRef],
        video: str | Path | None,
        progress: bool,
        total: int,
    ) -> None:
        from tqdm import tqdm

        frames = self._frames(steps, refs, video)
        bar = tqdm(total=len(steps), unit="fix", disable=not progress, desc="correcting")
        try:
            for start in range(0, len(steps), self.batch_size):
                chunk = steps[start : start + self.batch_size]
                images: list[np.ndarray] = []
                which: list[_Step] = []
                for s in chunk:
                    img, note = next(frames)
                    if img is None:
                        if note:
                            s.notes.append(note)
                    else:
                        images.append(img)
                        which.append(s)
                preds = self.predictor.predict_batch(images) if images else []
                have = {id(s): p for s, p in zip(which, preds, strict=True)}
                for s in chunk:
                    pred = have.get(id(s))
                    t_s = float(s.fix.t_s)
                    if pred is None:
                        s.match, reason = self.hdmap.match_with_reason(s.fix)
                        if s.match is None:
                            s.notes.append(f"no road matched: {reason or 'unknown reason'}")
                        else:  # GNSS and map only
                            s.obs = self.localizer.observe(None, s.fix, s.match, t_s)
                        continue
                    # per-frame decision: the service's composition, no prior (no smoothing)
                    loc = self.localizer.localize(pred, s.fix, t_s=t_s)
                    s.match = loc.match
                    s.obs = loc.observation
                    s.frame_accepted = bool(loc.lane.accepted)
                    s.frame_lane = loc.lane.from_left if loc.match is not None else None
                    s.frame_confidence = loc.lane.confidence
                    s.frame_pos = loc.position
                    if loc.match is None:
                        s.notes.extend(w for w in loc.warnings if w.startswith("no road"))
                bar.update(len(chunk))
        finally:
            bar.close()
            frames.close()

    def _segments(self, chain: list[_Step]) -> list[list[_Step]]:
        """``chain`` cut wherever two consecutive steps are more than ``split_gap_s``
        apart; the first step of each later segment gets a note saying so."""
        segments = [chain[:1]]
        for a, b in zip(chain, chain[1:], strict=False):
            gap = b.obs.t_s - a.obs.t_s
            if gap > self.split_gap_s:
                b.notes.append(
                    f"new segment: {gap:.6g} s after the previous matched fix (over "
                    f"{self.split_gap_s:g} s), the lane model restarts from GNSS"
                )
                segments.append([])
            segments[-1].append(b)
        return segments

    def _decode(
        self, steps: list[_Step]
    ) -> tuple[list[_Step], DecodedChain | None, list[list[_Step]]]:
        """The matched steps, the lane model's decode of their chain (each segment on its
        own, concatenated) and the segments."""
        chain = [s for s in steps if s.obs is not None]
        if not chain:
            return chain, None, []
        segments = self._segments(chain)
        parts = [self.lane_model.decode([s.obs for s in seg]) for seg in segments]
        decoded = DecodedChain(
            path=tuple(x for d in parts for x in d.path),
            smoothed=tuple(x for d in parts for x in d.smoothed),
            filtered=tuple(x for d in parts for x in d.filtered),
            log_evidence=float(sum(d.log_evidence for d in parts)),
        )
        return chain, decoded, segments

    def _rows(
        self,
        track: Track,
        refs: Sequence[FrameRef],
        steps: list[_Step],
        chain: list[_Step],
        dc: DecodedChain | None,
        segments: list[list[_Step]],
        pre_notes: dict[int, list[str]],
    ) -> CorrectionResult:
        by_k = {s.k: s for s in steps}
        decoded: dict[int, tuple[int, float]] = {}
        if dc is not None:
            decoded = {
                s.k: (dc.path[n], float(dc.smoothed[n][dc.path[n]])) for n, s in enumerate(chain)
            }
        snapped = self.hdmap.snap_batch([s.match for s in chain], [decoded[s.k][0] for s in chain])
        snap_by_k = {s.k: p for s, p in zip(chain, snapped, strict=True)}
        rows: list[CorrectedFix] = []
        for k, f in enumerate(track.fixes):
            s = by_k.get(k)
            notes = list(pre_notes.get(k, [])) + (s.notes if s else [])
            base = dict(
                row=f.row,
                t_s=f.t_s,
                lat_deg=f.lat_deg,
                lon_deg=f.lon_deg,
                image=refs[k].name or f.image,
                time_text=f.time_text,
            )
            if s is None or k not in decoded:
                rows.append(CorrectedFix(**base, note="; ".join(notes) or None))
                continue
            lane, conf = decoded[k]
            pos = snap_by_k[k]
            rows.append(
                CorrectedFix(
                    **base,
                    corrected_lat_deg=pos.lat_deg,
                    corrected_lon_deg=pos.lon_deg,
                    lane_from_left=lane,
                    lane_count=int(s.match.lane_count),
                    lane_id=pos.lane_id,
                    road_id=pos.road_id,
                    confidence=conf,
                    accepted=conf >= self.accept_threshold,
                    lateral_correction_m=pos.lateral_correction_m,
                    frame_lane_from_left=s.frame_lane,
                    frame_lat_deg=s.frame_pos.lat_deg if s.frame_pos else None,
                    frame_lon_deg=s.frame_pos.lon_deg if s.frame_pos else None,
                    frame_accepted=s.frame_accepted,
                    frame_confidence=s.frame_confidence,
                    map_precision=pos.map_precision,
                    note="; ".join(notes) or None,
                )
            )
        lane_changes = 0
        for seg in segments:
            for a, b in zip(seg, seg[1:], strict=False):
                shift = self.lane_model.shift(a.obs, b.obs, decoded[a.k][0], decoded[b.k][0])
                lane_changes += int(shift is not None and shift != 0)
        warnings = track.warnings
        if len(segments) > 1:
            warnings += (
                f"the drive is cut into {len(segments)} segments at time gaps over "
                f"{self.split_gap_s:g} s (LANENAV_TRACK_SPLIT_GAP_S); the lane model restarts "
                "from GNSS at each (see the note column)",
            )
        corr = [abs(r.lateral_correction_m) for r in rows if r.lateral_correction_m is not None]
        summary = CorrectionSummary(
            track=track.path,
            fixes=len(track.fixes),
            usable=len(steps),
            with_frame=sum(1 for s in steps if s.frame_accepted is not None),
            matched=len(chain),
            accepted=sum(1 for r in rows if r.accepted),
            lane_changes=lane_changes,
            mean_abs_lateral_correction_m=float(np.mean(corr)) if corr else math.nan,
            warnings=warnings,
            segments=max(1, len(segments)),
        )
        filtered, smoothed = {}, {}
        if dc is not None:
            for n, s in enumerate(chain):
                filtered[s.k] = tuple(float(x) for x in dc.filtered[n])
                smoothed[s.k] = tuple(float(x) for x in dc.smoothed[n])
        return CorrectionResult(
            rows=tuple(rows), summary=summary, filtered=filtered, smoothed=smoothed
        )


def lane_polylines_near(
    hdmap: Any, rows: Sequence[CorrectedFix], margin_m: float = 40.0
) -> list[np.ndarray]:
    """Boundary polylines (local metres) of the map's lanes around a drive, for the plot."""
    pts = [hdmap.to_local(r.lat_deg, r.lon_deg) for r in rows if r.lat_deg is not None]
    if not pts:
        return []
    p = np.array(pts)
    ids: set[str] = set()
    # sample the drive every ~20 fixes: lanes_near is a spatial-index query per point
    for x, y in p[:: max(1, len(p) // 200)]:
        ids.update(hdmap.lanes_near(float(x), float(y), margin_m))
    out = []
    for lane_id in sorted(ids):
        g = hdmap.lane_geometry(lane_id)
        out.extend([g.left_m, g.right_m])
    return out


__all__ = [
    "CorrectionResult",
    "CorrectionSummary",
    "DriveCorrector",
    "TrackFix",
    "lane_polylines_near",
]
