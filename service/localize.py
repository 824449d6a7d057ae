"""Model + map composition: one frame and one GNSS fix -> lane, position, guidance.

:class:`Localizer` knows nothing about HTTP (no status codes, no pydantic, no tokens): the
web app calls it from an inference thread, and offline batch trajectory correction can
call it frame by frame, chaining :attr:`Localization.track` into the next call's
``prior``.

Steps of :meth:`Localizer.localize`:

1. the network's two-head decision on the frame (``predictor.predict``), unless a
   :class:`~model.LanePrediction` is passed in;
2. carriageway match of the fix (``hdmap.match_with_reason``);
3. with a road: both heads fused into a distribution over its ``lane_count`` lanes
   (:func:`model.fusion.fuse_heads`), times a weak GNSS lateral likelihood
   (:func:`gnss_lane_likelihood`) when the decision is rejected, one HMM step against
   the prior track
   (:func:`service.track.hmm_step`), lane from the left = posterior argmax, then the fix
   snapped onto that lane and guidance towards the target lanes or manoeuvre;
4. without a road: the network's decision alone, ``position``/``guidance`` None and a
   warning saying why.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Literal

import numpy as np

from model.fusion import fuse_heads
from model.preprocess import decode_image_scaled
from service.track import LaneTrack, hmm_step, map_fingerprint

if TYPE_CHECKING:  # only annotations: the map's types are duck-typed at run time
    from mapmatch import GnssFix, Guidance, HDMap, RoadMatch, SnappedPosition

log = logging.getLogger(__name__)

# Phone GNSS is often biased by metres (multipath in cities), so its lateral term is kept
# weak (a sigma of at least this many metres, mixed with a uniform share) and only used
# when the network's decision is rejected: an accepted image decision is never overruled
# by the fix, a rejected (uninformative) one falls back towards the lane the fix lies in.
GNSS_SIGMA_FLOOR_M = 3.0
GNSS_UNIFORM_SHARE = 0.2


def gnss_lane_likelihood(
    lane_widths_m: np.ndarray, nearest_lane_index: int, lateral_offset_m: float, accuracy_m: float
) -> np.ndarray:
    """Likelihood of each lane (from the left) given the raw fix's lateral position.

    Lane centres are placed across the carriageway from the widths; the fix lies
    ``lateral_offset_m`` left of its nearest lane's centre (> 0 = left). A Gaussian of
    ``sigma = max(accuracy_m, GNSS_SIGMA_FLOOR_M)`` in the lateral distance, mixed with a
    uniform share of ``GNSS_UNIFORM_SHARE``; normalised to sum to 1.
    """
    widths = np.asarray(lane_widths_m, dtype=np.float64)
    centres = np.cumsum(widths) - widths / 2  # metres right of the left edge
    x_fix = centres[nearest_lane_index] - lateral_offset_m
    sigma = max(float(accuracy_m), GNSS_SIGMA_FLOOR_M)
    gauss = np.exp(-0.5 * ((centres - x_fix) / sigma) ** 2)
    lik = (1 - GNSS_UNIFORM_SHARE) * gauss / gauss.sum() + GNSS_UNIFORM_SHARE / len(widths)
    return lik / lik.sum()


Maneuver = Literal["straight", "left", "right"]


@dataclass(frozen=True, slots=True)
class LaneEstimate:
    """Ego lane of one frame.

    ``head``/``index``/``accepted`` are the network's decision (paper: head of least
    uncertainty, its most probable class). ``from_left``/``from_right``/``lane_count``
    need the map: the argmax of ``probs_from_left`` (fused heads, times the weak GNSS
    term when the decision is rejected, smoothed by the track). ``image_probs_from_left`` is the image evidence alone
    (both heads fused over the map's lane count), for callers that bring their own GNSS
    and temporal model (offline correction). Without a road only the chosen head's side is known (``from_left = index`` for the
    left head, ``from_right = index`` for the right head), the other side is None.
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
    (None when there was never a road to track)."""

    lane: LaneEstimate
    position: SnappedPosition | None
    guidance: Guidance | None
    match: RoadMatch | None
    track: LaneTrack | None
    warnings: tuple[str, ...]
    timings: StageTimings


class Localizer:
    """Composes a predictor (``EgoLanePredictor``-like: ``predict(image_bgr) ->
    LanePrediction``, ``threshold``) and an :class:`~mapmatch.HDMap`.

    Thread-safe as far as its parts are: it keeps no mutable state of its own.
    ``tau_s`` is the HMM lane-change time constant (see :mod:`service.track`).
    """

    def __init__(self, predictor: Any, hdmap: HDMap, *, tau_s: float = 8.0) -> None:
        if tau_s <= 0:
            raise ValueError(f"tau_s must be > 0, got {tau_s}")
        self.predictor = predictor
        self.hdmap = hdmap
        self.tau_s = tau_s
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
            fix: the coarse GNSS fix of the frame.
            target_lane: wanted lane counted from the left (exclusive with ``maneuver``).
            maneuver: next manoeuvre, ``straight``/``left``/``right``.
            prior: the previous frame's :attr:`Localization.track`, if any.
            t_s: time of the frame, seconds (default ``fix.t_s``, else ``clock()``); the
                HMM step uses ``t_s - prior.t_s``.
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
        if match is None:
            warnings.append(f"no road matched: {reason or 'unknown reason'}")
            lane = LaneEstimate(
                head=pred.head,
                index=int(pred.index),
                accepted=bool(pred.accepted),
                probs={k: tuple(float(x) for x in v) for k, v in pred.probs.items()},
                uncertainty={k: float(v) for k, v in pred.uncertainty.items()},
                lane_count=None,
                from_left=int(pred.index) if pred.head == "left" else None,
                from_right=int(pred.index) if pred.head == "right" else None,
                probs_from_left=None,
            )
            # Keep the previous track (it expires by its own time): a short GNSS excursion
            # off the map should not throw the smoothing away.
            track = prior
        else:
            n = int(match.lane_count)
            image_likelihood = fuse_heads(
                pred.probs["left"],
                pred.probs["right"],
                pred.uncertainty["left"],
                pred.uncertainty["right"],
                n,
            )
            likelihood = image_likelihood
            if not pred.accepted:
                likelihood = likelihood * gnss_lane_likelihood(
                    np.array([lane.width_m for lane in match.lanes]),
                    int(match.nearest_lane_index),
                    float(match.lateral_offset_m),
                    fix.accuracy_m,
                )
                likelihood = likelihood / likelihood.sum()
            prior_probs, dt_s = self._usable_prior(prior, n, t_s, warnings)
            post = hmm_step(prior_probs, likelihood, dt_s, self.tau_s)
            from_left = int(np.argmax(post))
            lane = LaneEstimate(
                head=pred.head,
                index=int(pred.index),
                accepted=bool(pred.accepted),
                probs={k: tuple(float(x) for x in v) for k, v in pred.probs.items()},
                uncertainty={k: float(v) for k, v in pred.uncertainty.items()},
                lane_count=n,
                from_left=from_left,
                from_right=n - 1 - from_left,
                probs_from_left=tuple(float(p) for p in post),
                image_probs_from_left=tuple(float(p) for p in image_likelihood),
            )
            track = LaneTrack(match.road_id, n, lane.probs_from_left, float(t_s), self.map_id)
            position = self.hdmap.snap(match, from_left)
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
        )

    def _usable_prior(
        self, prior: LaneTrack | None, lane_count: int, t_s: float, warnings: list[str]
    ) -> tuple[np.ndarray | None, float]:
        """The prior's probabilities and the elapsed time, or ``(None, 0)`` to start afresh.

        A prior on another road with the same lane count is carried over (lanes from the
        left continue across segment boundaries); a different lane count cannot be mapped
        lane for lane, so the track restarts.
        """
        if prior is None:
            return None, 0.0
        if prior.map_id != self.map_id:
            warnings.append("track ignored: it belongs to another map")
            return None, 0.0
        if prior.lane_count != lane_count or len(prior.probs_from_left) != lane_count:
            warnings.append(
                f"track restarted: the road now has {lane_count} lanes, "
                f"the track had {prior.lane_count}"
            )
            return None, 0.0
        return np.asarray(prior.probs_from_left, dtype=np.float64), max(0.0, t_s - prior.t_s)
