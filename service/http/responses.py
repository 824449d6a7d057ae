"""Frozen results of :class:`service.localize.Localizer` -> the response schema."""

from __future__ import annotations

from service import rounding
from service.http.schemas import (
    GuidanceOut,
    HeadUncertainty,
    HeadValues,
    LaneOut,
    LocalizeResponse,
    ModelOut,
    PositionOut,
    TimingOut,
)
from service.localize import Localization


def localize_response(
    r: Localization, warnings: list[str] | tuple[str, ...], token: str | None, model: ModelOut
) -> LocalizeResponse:
    """The answer of ``POST /localize``; ``warnings`` come first (the form's own).

    Numbers are rounded to what they mean (``service.rounding``); they stay floats, so the
    OpenAPI types do not change."""
    lane = r.lane
    pos = r.position
    g = r.guidance
    return LocalizeResponse(
        lane=LaneOut(
            head=lane.head,
            index=lane.index,
            from_left=lane.from_left,
            from_right=lane.from_right,
            lane_count=lane.lane_count,
            probabilities=None
            if lane.probs is None
            else HeadValues(
                left=rounding.probabilities(lane.probs["left"]),
                right=rounding.probabilities(lane.probs["right"]),
            ),
            uncertainty=None
            if lane.uncertainty is None
            else HeadUncertainty(
                **{k: rounding.probability(v) for k, v in lane.uncertainty.items()}
            ),
            accepted=lane.accepted,
            in_domain=lane.in_domain,
            lane_probabilities=rounding.probabilities(lane.probs_from_left)
            if lane.probs_from_left
            else None,
            confidence=rounding.probability(lane.confidence),
        ),
        position=None
        if pos is None
        else PositionOut(
            lat=rounding.coordinate_deg(pos.lat_deg),
            lon=rounding.coordinate_deg(pos.lon_deg),
            road_id=pos.road_id,
            lane_id=pos.lane_id,
            lateral_correction_m=rounding.metres(pos.lateral_correction_m),
            heading=rounding.heading_deg(pos.heading_deg),
            map_precision=pos.map_precision,
        ),
        guidance=None
        if g is None
        else GuidanceOut(
            action=g.action,
            lanes=int(g.lanes),
            target_lanes=[int(x) for x in g.target_lanes],
            distance_m=rounding.metres(g.distance_m),
            message=g.message,
        ),
        warnings=[*warnings, *r.warnings],
        track=token,
        timing_ms=TimingOut(**{k: round(v, 3) for k, v in r.timings.as_dict().items()}),
        model=model,
    )
