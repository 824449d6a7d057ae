"""Offline correction of one recorded drive.

Per frame, the service's own composition (:class:`service.localize.Localizer`) gives the
per-frame decision: the network's two heads (run batched through
``predictor.predict_batch`` and handed to ``Localizer.localize`` as predictions), the
carriageway match, the fused distribution over its lanes and the snapped position. The
offline stage then decodes the whole drive at once with the lane HMM of
:mod:`service.batch.hmm` — emissions from the fused two-head probabilities and a weak
GNSS lateral term, transitions that follow the map's successors and lane-change rules —
by Viterbi, with forward-backward posteriors as the confidence of each decoded lane.

Fixes without a usable frame are still matched and decoded (GNSS and map only); fixes
without a road are kept, marked, and bridged by the chain (the transition from the fix
before to the fix after uses the whole gap).
"""

from __future__ import annotations

import logging
import math
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from service.batch.frames import FrameRef, iter_frames, plan_frames
from service.batch.hmm import (
    LaneHmmParams,
    forward_backward,
    lane_center_offsets_m,
    lane_emission,
    lane_shift,
    lane_transition,
    viterbi,
)
from service.batch.outputs import CorrectedFix
from service.batch.tracks import Track, TrackFix, read_track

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

    def as_text(self) -> str:
        share = self.matched / self.fixes if self.fixes else 0.0
        lines = [
            f"track                 {self.track}",
            f"fixes                 {self.fixes} ({self.usable} usable, {self.with_frame} with a frame)",
            f"matched to a road     {self.matched} ({100 * share:.1f} %)",
            f"accepted corrections  {self.accepted}",
            f"lane changes found    {self.lane_changes}",
            f"mean |lateral corr.|  {self.mean_abs_lateral_correction_m:.2f} m",
        ]
        if self.warnings:
            lines.append(f"warnings              {len(self.warnings)} (first: {self.warnings[0]})")
        return "\n".join(lines)


@dataclass(frozen=True, slots=True)
class CorrectionResult:
    rows: tuple[CorrectedFix, ...]
    summary: CorrectionSummary


@dataclass(slots=True)
class _Step:
    """Working state of one usable fix."""

    k: int  # index into track.fixes
    fix: Any  # mapmatch.GnssFix
    match: Any = None  # RoadMatch | None
    fused: np.ndarray | None = None
    frame_lane: int | None = None
    frame_pos: Any = None  # SnappedPosition | None
    frame_accepted: bool | None = None
    notes: list[str] = field(default_factory=list)


class DriveCorrector:
    """Corrects drives with one :class:`~service.localize.Localizer` (model + map loaded
    once; reuse the object for many drives)."""

    def __init__(
        self,
        localizer: Any,
        *,
        params: LaneHmmParams | None = None,
        batch_size: int = 16,
        accept_threshold: float = 0.6,
    ) -> None:
        if batch_size < 1:
            raise ValueError(f"batch_size must be >= 1, got {batch_size}")
        self.localizer = localizer
        self.hdmap = localizer.hdmap
        self.predictor = localizer.predictor
        self.params = params or LaneHmmParams(tau_s=float(getattr(localizer, "tau_s", 8.0)))
        self.batch_size = batch_size
        self.accept_threshold = accept_threshold
        self._succ_cache: dict[str, tuple[str, ...]] = {}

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
        from model import EgoLanePredictor
        from service.localize import Localizer

        predictor = EgoLanePredictor.from_pretrained(weights, backend=backend, threshold=threshold)
        return cls(Localizer(predictor, HDMap.load(map_path)), **kwargs)

    # -------------------------------------------------------------------------------------
    def correct_file(
        self,
        track_path: str | Path,
        *,
        images_dir: str | Path | None = None,
        video: str | Path | None = None,
        video_offset_s: float = 0.0,
        progress: bool = False,
    ) -> CorrectionResult:
        """Read, plan frames, correct. Raises ``TrackError``/``FrameError`` when the track
        or the frame source cannot be used at all."""
        track = read_track(track_path)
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
        from mapmatch import GnssFix

        if len(refs) != len(track.fixes):
            raise ValueError("one frame reference per fix is needed")
        steps: list[_Step] = []
        pre_notes: dict[int, list[str]] = {}
        for k, f in enumerate(track.fixes):
            if not f.usable:
                pre_notes[k] = [f.problem or "unusable"]
                continue
            try:
                gf = GnssFix(
                    lat_deg=f.lat_deg,
                    lon_deg=f.lon_deg,
                    heading_deg=f.heading_deg,
                    accuracy_m=f.accuracy_m,
                    t_s=f.t_s,
                )
            except ValueError as e:
                pre_notes[k] = [f"row {f.row}: {e}"]
                continue
            steps.append(_Step(k=k, fix=gf))
        self._per_frame(steps, refs, video, progress, len(track.fixes))
        decoded = self._decode(steps)
        return self._rows(track, refs, steps, decoded, pre_notes)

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
                    if pred is None:
                        s.match, reason = self.hdmap.match_with_reason(s.fix)
                        if s.match is None:
                            s.notes.append(f"no road matched: {reason or 'unknown reason'}")
                        continue
                    # per-frame decision: the service's composition, no prior (no smoothing)
                    loc = self.localizer.localize(pred, s.fix, t_s=s.fix.t_s)
                    s.match = loc.match
                    s.frame_accepted = bool(loc.lane.accepted)
                    s.frame_lane = loc.lane.from_left if loc.match is not None else None
                    s.frame_pos = loc.position
                    # Image evidence alone: the HMM brings its own GNSS term and
                    # temporal model, so the Localizer's GNSS-weighted posterior would
                    # count the fix twice.
                    if loc.lane.image_probs_from_left is not None:
                        s.fused = np.asarray(loc.lane.image_probs_from_left, dtype=np.float64)
                    if loc.match is None:
                        s.notes.extend(w for w in loc.warnings if w.startswith("no road"))
                bar.update(len(chunk))
        finally:
            bar.close()
            frames.close()

    def _successors(self, lane_id: str) -> tuple[str, ...]:
        hit = self._succ_cache.get(lane_id)
        if hit is None:
            try:
                hit = tuple(self.hdmap.lane_info(lane_id).successors)
            except Exception:  # an id the map does not know links nothing
                hit = ()
            self._succ_cache[lane_id] = hit
        return hit

    def _decode(self, steps: list[_Step]) -> dict[int, tuple[int, float]]:
        """Decoded lane index and its posterior for each matched step (by ``k``)."""
        chain = [s for s in steps if s.match is not None]
        if not chain:
            return {}
        emit, trans = [], []
        for n, s in enumerate(chain):
            m = s.match
            offs = lane_center_offsets_m(
                [ln.width_m for ln in m.lanes], m.nearest_lane_index, m.lateral_offset_m
            )
            emit.append(lane_emission(s.fused, offs, s.fix.accuracy_m, self.params))
            if n:
                prev = chain[n - 1]
                dt = max(0.0, float(s.fix.t_s) - float(prev.fix.t_s))
                trans.append(
                    lane_transition(prev.match.lanes, m.lanes, dt, self.params, self._successors)
                )
        path, _ = viterbi(emit, trans)
        post, _ = forward_backward(emit, trans)
        return {s.k: (int(path[n]), float(post[n][path[n]])) for n, s in enumerate(chain)}

    def _rows(
        self,
        track: Track,
        refs: Sequence[FrameRef],
        steps: list[_Step],
        decoded: dict[int, tuple[int, float]],
        pre_notes: dict[int, list[str]],
    ) -> CorrectionResult:
        by_k = {s.k: s for s in steps}
        chain = [s for s in steps if s.k in decoded]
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
                    note="; ".join(notes) or None,
                )
            )
        lane_changes = 0
        for a, b in zip(chain, chain[1:], strict=False):
            shift = lane_shift(
                a.match.lanes,
                b.match.lanes,
                decoded[a.k][0],
                decoded[b.k][0],
                self.params,
                self._successors,
            )
            lane_changes += int(shift is not None and shift != 0)
        corr = [abs(r.lateral_correction_m) for r in rows if r.lateral_correction_m is not None]
        summary = CorrectionSummary(
            track=track.path,
            fixes=len(track.fixes),
            usable=len(steps),
            with_frame=sum(1 for s in steps if s.fused is not None or s.frame_accepted is not None),
            matched=len(chain),
            accepted=sum(1 for r in rows if r.accepted),
            lane_changes=lane_changes,
            mean_abs_lateral_correction_m=float(np.mean(corr)) if corr else math.nan,
            warnings=track.warnings,
        )
        return CorrectionResult(rows=tuple(rows), summary=summary)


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
