"""Frozen results of :class:`service.localize.Localizer` -> the response schema."""

from __future__ import annotations

from service.localize import Localization
from service.schemas import (
    GuidanceOut,
    HeadUncertainty,
    HeadValues,
    LaneOut,
    LocalizeResponse,
    ModelOut,
    PositionOut,
    TimingOut,
)


def localize_response(
    r: Localization, warnings: list[str] | tuple[str, ...], token: str | None, model: ModelOut
) -> LocalizeResponse:
    """The answer of ``POST /localize``; ``warnings`` come first (the form's own)."""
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
            probabilities=HeadValues(
                left=list(lane.probs["left"]), right=list(lane.probs["right"])
            ),
            uncertainty=HeadUncertainty(**lane.uncertainty),
            accepted=lane.accepted,
            lane_probabilities=list(lane.probs_from_left) if lane.probs_from_left else None,
            confidence=lane.confidence,
        ),
        position=None
        if pos is None
        else PositionOut(
            lat=pos.lat_deg,
            lon=pos.lon_deg,
            road_id=pos.road_id,
            lane_id=pos.lane_id,
            lateral_correction_m=pos.lateral_correction_m,
            heading=pos.heading_deg,
            map_precision=pos.map_precision,
        ),
        guidance=None
        if g is None
        else GuidanceOut(
            action=g.action,
            lanes=int(g.lanes),
            target_lanes=[int(x) for x in g.target_lanes],
            distance_m=g.distance_m,
            message=g.message,
        ),
        warnings=[*warnings, *r.warnings],
        track=token,
        timing_ms=TimingOut(**{k: round(v, 3) for k, v in r.timings.as_dict().items()}),
        model=model,
    )
