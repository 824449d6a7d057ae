"""Model + map composition: one frame and one GNSS fix -> lane, position, guidance.

:class:`Localizer` knows nothing about HTTP (no status codes, no pydantic, no tokens): the
web app calls it from an inference thread, and offline batch trajectory correction calls
it frame by frame for the per-frame observations it then decodes as a whole.

Steps of :meth:`Localizer.localize`:

1. the network's two-head decision on the frame (``predictor.predict``), unless a
   :class:`~model.LanePrediction` is passed in;
2. carriageway match of the fix (``hdmap.match_with_reason``);
3. with a road: the camera's calibrated lane likelihood over its ``lane_count`` lanes
   (:meth:`model.calibration.Calibration.lane_likelihood`, both heads, always — a
   rejected decision is just flat-ish), the GNSS lateral term and the motion since the
   prior track, all in one forward step of the lane model (:mod:`mapmatch.lanemodel`);
   lane from the left = posterior maximum, ``confidence`` its probability, then the fix
   snapped onto that lane and guidance towards the target lanes or manoeuvre;
4. without a road: the network's decision alone, ``position``/``guidance`` None and a
   warning saying why (outside the map's bounds, or no lane near).
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Literal

import numpy as np

from mapmatch.lanemodel import (
    LaneModel,
    LaneModelParams,
    LaneObservation,
    initial_log_state,
    lane_marginal,
)
from model.calibration import Calibration
from model.preprocess import decode_image_scaled
from service.track import MAX_STATE_CELLS, LaneTrack, map_fingerprint

if TYPE_CHECKING:  # only annotations: the map's types are duck-typed at run time
    from mapmatch import GnssFix, Guidance, HDMap, RoadMatch, SnappedPosition

log = logging.getLogger(__name__)

#: A lateral correction beyond this many times the fix's stated accuracy is worth a warning.
CORRECTION_WARN_FACTOR = 2.0


Maneuver = Literal["straight", "left", "right"]


@dataclass(frozen=True, slots=True)
class LaneEstimate:
    """Ego lane of one frame.

    ``head``/``index``/``accepted``/``probs``/``uncertainty`` are the network's own
    outputs and decision (paper: head of least uncertainty, its most probable class).
    ``from_left``/``from_right``/``lane_count`` need the map: ``from_left`` is the maximum
    of the lane model's posterior ``probs_from_left`` (camera x GNSS x track) and
    ``confidence`` its probability. ``image_probs_from_left`` is the camera's calibrated
    likelihood alone (normalised). Without a road only the chosen head's side is known
    (``from_left = index`` for the left head, ``from_right = index`` for the right head),
    the other side, the posterior and ``confidence`` are None.
    """

    head: str
    index: int
    accepted: bool
    probs: dict[str, tuple[float, ...]]
    uncertainty: dict[str, float]
    lane_count: int | None
    from_left: int | None
    from_right: int | None
    probs_from_left: tuple[float, ...] | None
    image_probs_from_left: tuple[float, ...] | None = None
    confidence: float | None = None


@dataclass(frozen=True, slots=True)
class StageTimings:
    """Wall time of each stage, milliseconds; ``total_ms`` includes decode."""

    decode_ms: float
    model_ms: float
    map_ms: float
    total_ms: float

    def as_dict(self) -> dict[str, float]:
        return {
            "decode": self.decode_ms,
            "model": self.model_ms,
            "map": self.map_ms,
            "total": self.total_ms,
        }


@dataclass(frozen=True, slots=True)
class Localization:
    """Answer for one frame. ``track`` is the state to pass as the next call's ``prior``
    (None when there was never a road to track); ``observation`` what this frame told the
    lane model (None without a road), for callers that decode whole drives."""

    lane: LaneEstimate
    position: SnappedPosition | None
    guidance: Guidance | None
    match: RoadMatch | None
    track: LaneTrack | None
    warnings: tuple[str, ...]
    timings: StageTimings
    observation: LaneObservation | None = None


def successors_lookup(hdmap: Any) -> Callable[[str], tuple[str, ...]]:
    """``lane_id -> successor ids`` of ``hdmap`` (``()`` for ids the map does not know)."""

    from mapmatch.errors import MapMatchError

    def successors(lane_id: str) -> tuple[str, ...]:
        try:
            return tuple(hdmap.lane_info(lane_id).successors)
        except MapMatchError:  # an unknown id (a token of an older map) links nothing
            return ()

    return successors


def derived_speed_mps(prior: LaneTrack | None, match: RoadMatch, t_s: float) -> float | None:
    """Speed over ground from the previous fix of the track (its position in the token)
    to this one, m/s; None without a previous fix or time between them."""
    if prior is None or prior.fix_xy_m is None or not t_s > prior.t_s:
        return None
    dx = float(match.fix_x_m) - prior.fix_xy_m[0]
    dy = float(match.fix_y_m) - prior.fix_xy_m[1]
    return math.hypot(dx, dy) / (t_s - prior.t_s)


def outside_bounds(hdmap: Any, fix: GnssFix) -> bool:
    """Whether the fix lies outside the map's area (``HDMap.contains``: the lanes'
    bounding box in the local frame, widened by the largest search radius)."""
    return not bool(hdmap.contains(fix.lat_deg, fix.lon_deg))


class Localizer:
    """Composes a predictor (``EgoLanePredictor``-like: ``predict(image_bgr) ->
    LanePrediction``, ``threshold``, ``meta``) and an :class:`~mapmatch.HDMap` through the
    lane model.

    ``params``: the lane model's parameters (default: :func:`service.settings.
    default_lane_model_params`, i.e. the settings). ``calibration``: of the camera's lane
    likelihood (default: the one stored with the predictor's weights, identity if none).
    Thread-safe as far as its parts are: its only mutable state is a successor cache.
    """

    def __init__(
        self,
        predictor: Any,
        hdmap: HDMap,
        *,
        params: LaneModelParams | None = None,
        calibration: Calibration | None = None,
    ) -> None:
        if params is None:
            from service.settings import default_lane_model_params

            params = default_lane_model_params()
        self.predictor = predictor
        self.hdmap = hdmap
        self.params = params
        self.lane_model = LaneModel(params, successors_lookup(hdmap))
        self.calibration = (
            calibration
            if calibration is not None
            else Calibration.from_meta(getattr(predictor, "meta", None))
        )
        self.map_id = map_fingerprint(hdmap.name, tuple(hdmap.bounds_deg))
        cfg = getattr(predictor, "config", None)
        # decode JPEGs at reduced DCT scale, but never below what the network needs
        self._min_size_wh = (
            (int(cfg.input_width), int(cfg.input_height)) if cfg is not None else (384, 256)
        )

    def localize_encoded(self, data: bytes, fix: GnssFix, **kwargs: Any) -> Localization:
        """:meth:`localize` on JPEG/PNG bytes; the decode is timed as its own stage.

        Raises the model's ``ImageDecodeError``/``ImageTooLargeError``/
        ``UnsupportedImageError`` for bad bytes.
        """
        t0 = time.perf_counter()
        image, size_wh = decode_image_scaled(data, min_size_wh=self._min_size_wh)
        decode_ms = (time.perf_counter() - t0) * 1e3
        return self.localize(image, fix, decode_ms=decode_ms, original_size_wh=size_wh, **kwargs)

    def camera_likelihood(self, pred: Any, lane_count: int) -> np.ndarray:
        """The calibrated camera likelihood ``(lane_count,)`` of a ``LanePrediction``."""
        return self.calibration.lane_likelihood(pred.probs, pred.uncertainty, lane_count)

    def observe(
        self,
        pred: Any | None,
        fix: GnssFix,
        match: RoadMatch,
        t_s: float,
        speed_mps: float | None = None,
    ) -> LaneObservation:
        """What one step tells the lane model: the fix's lateral position on ``match``
        and, with a prediction, the camera's calibrated likelihood. ``speed_mps``: the
        fix's own speed if it has one, else this (derived) one."""
        cam = None if pred is None else self.camera_likelihood(pred, int(match.lane_count))
        speed = fix.speed_mps if fix.speed_mps is not None else speed_mps
        return LaneObservation.from_match(match, fix.accuracy_m, t_s, cam, speed)

    def localize(
        self,
        image: np.ndarray | Any,
        fix: GnssFix,
        *,
        target_lane: int | None = None,
        maneuver: Maneuver | None = None,
        prior: LaneTrack | None = None,
        t_s: float | None = None,
        decode_ms: float = 0.0,
        original_size_wh: tuple[int, int] | None = None,
        clock: Callable[[], float] = time.time,
    ) -> Localization:
        """Lane, position and guidance for one frame.

        Args:
            image: upright ``HxWx3 uint8`` BGR frame, or an already computed
                ``LanePrediction`` (batch correction re-using stored predictions).
            fix: the coarse GNSS fix of the frame (``accuracy_m``: 68 % radius).
            target_lane: wanted lane counted from the left (exclusive with ``maneuver``).
            maneuver: next manoeuvre, ``straight``/``left``/``right``.
            prior: the previous frame's :attr:`Localization.track`, if any.
            t_s: time of the frame, seconds (default ``fix.t_s``, else ``clock()``); the
                lane model's step uses ``t_s - prior.t_s``.
            decode_ms: time already spent decoding, reported in the timings.
            original_size_wh: full-resolution size of a frame decoded at reduced scale, so
                the vanishing point and horizon are reported in its pixels.
        """
        if target_lane is not None and maneuver is not None:
            raise ValueError("give target_lane or maneuver, not both")
        t_start = time.perf_counter()
        if t_s is None:
            t_s = fix.t_s if fix.t_s is not None else clock()
        warnings: list[str] = []

        if isinstance(image, np.ndarray):
            pred = self.predictor.predict(image, original_size_wh=original_size_wh)
        else:
            pred = image
        t_model = time.perf_counter()
        if not pred.accepted:
            u = pred.uncertainty[pred.head]
            warnings.append(
                f"lane decision rejected: uncertainty {u:.2f} of the {pred.head} head is "
                f"over the threshold {float(self.predictor.threshold):.2f}"
            )

        match, reason = self.hdmap.match_with_reason(fix)
        position: SnappedPosition | None = None
        guidance: Guidance | None = None
        track: LaneTrack | None = None
        obs: LaneObservation | None = None
        head_probs = {k: tuple(float(x) for x in v) for k, v in pred.probs.items()}
        head_unc = {k: float(v) for k, v in pred.uncertainty.items()}
        if match is None:
            if outside_bounds(self.hdmap, fix):
                b = self.hdmap.bounds_deg
                reason = (
                    f"the fix lies outside the map's bounds (lat {b[1]:.5f}..{b[3]:.5f}, "
                    f"lon {b[0]:.5f}..{b[2]:.5f}): is this the right map?"
                )
            warnings.append(f"no road matched: {reason or 'unknown reason'}")
            lane = LaneEstimate(
                head=pred.head,
                index=int(pred.index),
                accepted=bool(pred.accepted),
                probs=head_probs,
                uncertainty=head_unc,
                lane_count=None,
                from_left=int(pred.index) if pred.head == "left" else None,
                from_right=int(pred.index) if pred.head == "right" else None,
                probs_from_left=None,
            )
            # Keep the previous track (it expires by its own time): a short GNSS excursion
            # off the map should not throw the smoothing away. The offline decode bridges
            # such gaps the same way.
            track = prior
        else:
            n = int(match.lane_count)
            obs = self.observe(
                pred, fix, match, float(t_s), derived_speed_mps(prior, match, float(t_s))
            )
            prior = self._usable_prior(prior, obs, warnings)
            joint = self.lane_model.step(
                None if prior is None else self._prior_state(prior, warnings),
                None if prior is None else prior.lane_ids,
                None if prior is None else prior.t_s,
                obs,
                prior_heading_deg=None if prior is None else prior.heading_deg,
            )
            post = lane_marginal(joint)
            from_left = int(np.argmax(post))
            cam = np.asarray(obs.camera_likelihood, dtype=np.float64)
            lane = LaneEstimate(
                head=pred.head,
                index=int(pred.index),
                accepted=bool(pred.accepted),
                probs=head_probs,
                uncertainty=head_unc,
                lane_count=n,
                from_left=from_left,
                from_right=n - 1 - from_left,
                probs_from_left=tuple(float(p) for p in post),
                image_probs_from_left=tuple(float(p) for p in cam / cam.sum()),
                confidence=float(post[from_left]),
            )
            track = LaneTrack(
                match.road_id,
                obs.lane_ids,
                lane.probs_from_left,
                float(t_s),
                self.map_id,
                state=joint if joint.size <= MAX_STATE_CELLS else None,
                heading_deg=obs.heading_deg,
                fix_xy_m=(float(match.fix_x_m), float(match.fix_y_m)),
            )
            position = self.hdmap.snap(match, from_left)
            limit = CORRECTION_WARN_FACTOR * float(fix.accuracy_m)
            if abs(position.lateral_correction_m) > limit:
                warnings.append(
                    f"lateral correction {abs(position.lateral_correction_m):.1f} m is more "
                    f"than twice the fix's stated accuracy ({fix.accuracy_m:.1f} m): the fix "
                    "or its accuracy is off, or the lane is wrong"
                )
            targets: tuple[int, ...] | None = None
            if target_lane is not None:
                if 0 <= target_lane < n:
                    targets = (int(target_lane),)
                else:
                    warnings.append(
                        f"target_lane {target_lane} ignored: the road has {n} lanes (0..{n - 1})"
                    )
            guidance = self.hdmap.guidance(
                match, from_left, target_lanes=targets, maneuver=maneuver
            )
        t_end = time.perf_counter()
        timings = StageTimings(
            decode_ms=decode_ms,
            model_ms=(t_model - t_start) * 1e3,
            map_ms=(t_end - t_model) * 1e3,
            total_ms=decode_ms + (t_end - t_start) * 1e3,
        )
        return Localization(
            lane=lane,
            position=position,
            guidance=guidance,
            match=match,
            track=track,
            warnings=tuple(warnings),
            timings=timings,
            observation=obs,
        )

    def _prior_state(self, prior: LaneTrack, warnings: list[str]) -> np.ndarray:
        """The prior's joint state; a track without one, or with another grid (the
        settings changed), keeps its lane posterior and restarts the offset and scale
        from their priors."""
        want = (*self.lane_model.cells, prior.lane_count)
        if prior.state is not None and prior.state.shape == want:
            return prior.state
        if prior.state is not None:
            warnings.append("track's GNSS offset state ignored: the lane model's grid changed")
        cells = np.exp(initial_log_state(self.params, 1))  # (S, B, 1), sums to 1
        return cells * np.asarray(prior.probs_from_left, dtype=np.float64)[None, None, :]

    def _usable_prior(
        self, prior: LaneTrack | None, obs: LaneObservation, warnings: list[str]
    ) -> LaneTrack | None:
        """The prior if the lane model can step from it, else None (with a warning).

        A prior on another carriageway is carried over through the lane graph (the lane
        model links lanes by successors, so lane counts may change at merges and
        splits); one on lanes the graph does not link to these restarts the track.
        """
        if prior is None:
            return None
        if prior.map_id != self.map_id:
            warnings.append("track ignored: it belongs to another map")
            return None
        if not self.lane_model.linked(prior.lane_ids, obs):
            warnings.append(
                "track restarted: its lanes are not linked to this road in the lane graph"
            )
            return None
        return prior
