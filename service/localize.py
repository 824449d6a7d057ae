"""Model + map composition: one frame and one GNSS fix -> lane, position, guidance.

:class:`Localizer` knows nothing about HTTP (no status codes, no pydantic, no tokens): the
web app calls it from an inference thread, and offline batch trajectory correction calls
it frame by frame for the per-frame observations it then decodes as a whole.

Steps of :meth:`Localizer.localize`:

1. the network's two-head decision on the frame (``predictor.predict``), unless a
   :class:`~model.LanePrediction` is passed in or there is no frame (``image=None``: a
   covered camera; the answer is then that of a rejected frame);
2. carriageway match of the fix (``hdmap.match_with_reason``; without a heading the
   match has no heading term, and the answer says so);
3. with a road: the camera's calibrated lane likelihood over its ``lane_count`` lanes
   (:meth:`model.calibration.Calibration.lane_likelihood`, both heads) for every frame
   **in domain**, accepted or not (the calibration was fitted on rejected frames too, so an
   uncertain frame's likelihood is already nearly flat; a flat term instead cost the fused
   answer up to 2 points, MODEL.md "Rejected frames"); an out-of-domain or missing frame
   contributes a flat camera term, so the lane then comes from the fix, the map and the
   track alone. With the GNSS
   lateral term and the motion since the prior track, one forward step of the lane model
   (:mod:`mapmatch.lanemodel`); lane from the left = posterior maximum, ``confidence`` its
   probability (the one number to threshold: it already accounts for a rejected frame),
   then the fix snapped onto that lane and guidance towards the target lanes or manoeuvre;
4. without a road: the network's decision alone, ``position``/``guidance`` None and a
   warning saying why (outside the map's bounds, or no lane near).
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, replace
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
from service.track_token import MAX_STATE_CELLS, LaneTrack, map_fingerprint

if TYPE_CHECKING:  # only annotations: the map's types are duck-typed at run time
    from mapmatch import GnssFix, Guidance, HDMap, RoadMatch, SnappedPosition

log = logging.getLogger(__name__)

#: A lateral correction beyond this many times the fix's stated accuracy is worth a warning.
CORRECTION_WARN_FACTOR = 2.0
#: A fix without a heading takes the track lane's direction only within this distance of
#: that lane (or three times the fix's accuracy, if more), metres: farther, the vehicle
#: has left it.
TRACK_HEADING_REACH_M = 15.0


def _nearest_heading_deg(line_m: np.ndarray, x_m: float, y_m: float) -> tuple[float, float]:
    """Distance (m) from ``(x, y)`` to the polyline ``(N, 2)`` and its direction there,
    degrees clockwise from north."""
    a, b = line_m[:-1], line_m[1:]
    ab = b - a
    ll = np.maximum((ab**2).sum(axis=1), 1e-12)
    t = np.clip(((np.array([x_m, y_m]) - a) * ab).sum(axis=1) / ll, 0.0, 1.0)
    foot = a + t[:, None] * ab
    d = np.hypot(foot[:, 0] - x_m, foot[:, 1] - y_m)
    k = int(np.argmin(d))
    return float(d[k]), float(np.degrees(np.arctan2(ab[k, 0], ab[k, 1])) % 360.0)


Maneuver = Literal["straight", "left", "right"]


@dataclass(frozen=True, slots=True)
class LaneEstimate:
    """Ego lane of one frame.

    ``head``/``index``/``accepted``/``probs``/``uncertainty`` are the network's own
    outputs and decision (paper: head of least uncertainty, its most probable class);
    ``accepted`` is False for an out-of-domain frame (``in_domain`` False) too, and all
    five are None/False without a frame. ``from_left``/``from_right``/``lane_count`` need
    the map: ``from_left`` is the maximum of the lane model's posterior ``probs_from_left``
    (camera x GNSS x track, the camera flat when out of domain) and ``confidence`` its
    probability. ``image_probs_from_left`` is the camera's calibrated likelihood alone
    (normalised; None without a frame), reported even when it was not used. Without a road
    only the chosen head's side is known (``from_left = index`` for the left head,
    ``from_right = index`` for the right head), the other side, the posterior and
    ``confidence`` are None. ``in_domain``: the domain check's verdict on the frame (None
    without a frame or without a fitted check).
    """

    head: str | None
    index: int | None
    accepted: bool
    probs: dict[str, tuple[float, ...]] | None
    uncertainty: dict[str, float] | None
    lane_count: int | None
    from_left: int | None
    from_right: int | None
    probs_from_left: tuple[float, ...] | None
    image_probs_from_left: tuple[float, ...] | None = None
    confidence: float | None = None
    in_domain: bool | None = None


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
    return _lane_info_lookup(hdmap, "successors")


def predecessors_lookup(hdmap: Any) -> Callable[[str], tuple[str, ...]]:
    """``lane_id -> predecessor ids`` of ``hdmap`` (``()`` for ids the map does not know)."""
    return _lane_info_lookup(hdmap, "predecessors")


def _lane_info_lookup(hdmap: Any, field: str) -> Callable[[str], tuple[str, ...]]:
    from mapmatch.errors import MapMatchError

    def lookup(lane_id: str) -> tuple[str, ...]:
        try:
            return tuple(getattr(hdmap.lane_info(lane_id), field))
        except MapMatchError:  # an unknown id (a token of an older map) links nothing
            return ()

    return lookup


def lane_model_on(hdmap: Any, params: LaneModelParams) -> LaneModel:
    """The lane model on ``hdmap``'s lane graph (successors and predecessors): the one
    way the service, the batch path and the benches build it."""
    return LaneModel(params, successors_lookup(hdmap), predecessors_lookup(hdmap))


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
        self.lane_model = lane_model_on(hdmap, params)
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

    def localize_encoded(self, data: bytes | None, fix: GnssFix, **kwargs: Any) -> Localization:
        """:meth:`localize` on JPEG/PNG bytes (None: no frame); the decode is timed as its
        own stage.

        Raises the model's ``ImageDecodeError``/``ImageTooLargeError``/
        ``UnsupportedImageError`` for bad bytes.
        """
        if data is None:
            return self.localize(None, fix, **kwargs)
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
        and, with a prediction in domain, the camera's calibrated likelihood (a rejected
        frame's is nearly flat by itself: the calibration weighs it by its uncertainty).
        An out-of-domain frame tells nothing the calibration can vouch for: its camera
        term is flat, as without a frame. ``speed_mps``: the fix's own speed if it has
        one, else this (derived) one."""
        cam = None
        if pred is not None and getattr(pred, "in_domain", None) is not False:
            cam = self.camera_likelihood(pred, int(match.lane_count))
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
            image: upright ``HxWx3 uint8`` BGR frame, an already computed
                ``LanePrediction`` (batch correction re-using stored predictions), or None
                (no frame: GNSS, map and track only, answered as a rejected frame).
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
        warnings.extend(self._frame_warnings(pred))
        if fix.heading_deg is None:
            fix = self._heading_from_track(fix, prior, warnings)

        match, reason = self.hdmap.match_with_reason(fix)
        position: SnappedPosition | None = None
        guidance: Guidance | None = None
        track: LaneTrack | None = None
        obs: LaneObservation | None = None
        head_probs = head_unc = None
        if pred is not None:
            head_probs = {k: tuple(float(x) for x in v) for k, v in pred.probs.items()}
            head_unc = {k: float(v) for k, v in pred.uncertainty.items()}
        head = None if pred is None else pred.head
        index = None if pred is None else int(pred.index)
        accepted = pred is not None and bool(pred.accepted)
        in_domain = None if pred is None else getattr(pred, "in_domain", None)
        if match is None:
            if outside_bounds(self.hdmap, fix):
                b = self.hdmap.bounds_deg
                reason = (
                    f"the fix lies outside the map's bounds (lat {b[1]:.5f}..{b[3]:.5f}, "
                    f"lon {b[0]:.5f}..{b[2]:.5f}): is this the right map?"
                )
            warnings.append(f"no road matched: {reason or 'unknown reason'}")
            lane = LaneEstimate(
                head=head,
                index=index,
                accepted=accepted,
                probs=head_probs,
                uncertainty=head_unc,
                lane_count=None,
                from_left=index if head == "left" else None,
                from_right=index if head == "right" else None,
                probs_from_left=None,
                in_domain=in_domain,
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
            image_probs = None
            if pred is not None:
                # the observation holds it already when the frame is in domain
                cam = (
                    np.array(obs.camera_likelihood)
                    if obs.camera_likelihood is not None
                    else self.camera_likelihood(pred, n)
                )
                image_probs = tuple(float(p) for p in cam / cam.sum())
            lane = LaneEstimate(
                head=head,
                index=index,
                accepted=accepted,
                probs=head_probs,
                uncertainty=head_unc,
                lane_count=n,
                from_left=from_left,
                from_right=n - 1 - from_left,
                probs_from_left=tuple(float(p) for p in post),
                image_probs_from_left=image_probs,
                confidence=float(post[from_left]),
                in_domain=in_domain,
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

    def _heading_from_track(
        self, fix: GnssFix, prior: LaneTrack | None, warnings: list[str]
    ) -> GnssFix:
        """A fix without a heading takes the travel direction of the track's most probable
        lane where it passes the fix (the track's motion), if the track is on this map and
        that lane (or a successor) is within reach; else it is matched without a heading
        term. Either way a warning says which: a heading is never assumed."""
        from mapmatch.errors import MapMatchError

        heading = None
        if prior is not None and prior.map_id == self.map_id and prior.lane_ids:
            lane_id = prior.lane_ids[int(np.argmax(prior.probs_from_left))]
            x, y = self.hdmap.to_local(fix.lat_deg, fix.lon_deg)
            reach_m = max(TRACK_HEADING_REACH_M, 3.0 * float(fix.accuracy_m))
            best = reach_m
            try:
                lanes = [lane_id, *self.hdmap.lane_info(lane_id).successors]
                for lid in lanes:
                    c = self.hdmap.lane_geometry(lid).centerline_m
                    d, h = _nearest_heading_deg(c, float(x), float(y))
                    if d <= best:
                        best, heading = d, h
            except MapMatchError:  # a lane id the map does not know: no heading
                heading = None
        if heading is None:
            warnings.append(
                "no heading: matched without a heading term (the lane's direction comes "
                "from the position alone; on a two-way road send heading)"
            )
            return fix
        warnings.append(
            f"no heading: took {heading:.0f} deg, the direction of the previous answer's lane at the fix"
        )
        return replace(fix, heading_deg=heading)

    def _frame_warnings(self, pred: Any | None) -> list[str]:
        """Why the camera did not count, if it did not."""
        if pred is None:
            return ["no image: the lane comes from the fix, the map and earlier frames only"]
        if pred.accepted:
            return []
        if getattr(pred, "in_domain", None) is False:
            return [
                f"frame out of domain: score {pred.domain_score:.2f} over the threshold "
                f"{self._domain_threshold():.2f} (unlike the frames the model was trained "
                "on); the camera is ignored: the lane comes from the fix, the map and "
                "earlier frames"
            ]
        u = pred.uncertainty[pred.head]
        return [
            f"lane decision rejected: uncertainty {u:.2f} of the {pred.head} head is "
            f"over the threshold {float(self.predictor.threshold):.2f}; the frame counts "
            "only as much as its calibrated likelihood says (little)"
        ]

    def _domain_threshold(self) -> float:
        check = getattr(self.predictor, "domain", None)
        return float("nan") if check is None else float(check.threshold)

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
        splits). One on lanes the graph does not link to these is stepped from all the
        same, as the offline decode steps over such a pair of fixes: the lane starts
        afresh (a uniform lane transition), the GNSS offset, the receiver hypothesis and
        the camera mode carry over, so that the online step stays exactly the forward
        step of the offline filter.
        """
        if prior is None:
            return None
        if prior.map_id != self.map_id:
            warnings.append("track ignored: it belongs to another map")
            return None
        if not self.lane_model.linked(prior.lane_ids, obs):
            warnings.append(
                "track's lane restarted: its lanes are not linked to this road in the lane "
                "graph (the GNSS offset carries over)"
            )
        return prior
