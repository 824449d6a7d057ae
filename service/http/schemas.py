"""Pydantic models of the HTTP edge (responses). Nothing inside the service uses them.

Request fields of ``POST /localize`` are multipart form fields declared on the route
(``service/http/app.py``); their limits live there so that the OpenAPI document shows them.
"""

from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, Field


class HeadValues(BaseModel):
    left: list[float] = Field(description="left head: P(0, 1, 2 lanes to the left boundary)")
    right: list[float] = Field(description="right head: P(0, 1, 2 lanes to the right boundary)")


class HeadUncertainty(BaseModel):
    left: float = Field(ge=0, le=1)
    right: float = Field(ge=0, le=1)


class LaneOut(BaseModel):
    """The ego lane. ``head``/``index``/``probabilities``/``uncertainty`` are the network's
    own outputs and decision (paper; null without an image); ``from_left``/``from_right``
    are the maximum of the lane model's posterior and ``confidence`` its probability. A
    frame that is not ``accepted`` (too uncertain, out of domain, or no image) adds
    nothing to the posterior: the lane then comes from the fix, the map and the track."""

    head: Literal["left", "right"] | None = Field(
        description="head of least uncertainty (null: no image)"
    )
    index: int | None = Field(
        description="class of the chosen head: lanes between ego lane and that boundary "
        "(null: no image)"
    )
    from_left: int | None = Field(description="ego lane counted from the left, 0 = leftmost")
    from_right: int | None = Field(description="ego lane counted from the right, 0 = rightmost")
    lane_count: int | None = Field(description="lanes of the matched carriageway (null: no road)")
    probabilities: HeadValues | None = Field(description="per head (null: no image)")
    uncertainty: HeadUncertainty | None = Field(description="per head (null: no image)")
    accepted: bool = Field(
        description="the frame counted: uncertainty of the chosen head within the threshold "
        "and the frame in domain; false without an image"
    )
    in_domain: bool | None = Field(
        default=None,
        description="the domain check: false when the frame is unlike the frames the model "
        "was trained on (it is then rejected); null without an image or when the weights "
        "have no fitted domain check",
    )
    lane_probabilities: list[float] | None = Field(
        description="the lane model's posterior over lanes from the left (calibrated camera "
        "x GNSS lateral term x track), null without a road"
    )
    confidence: float | None = Field(
        default=None,
        ge=0,
        le=1,
        description="posterior probability of from_left (null without a road): the one "
        "number to threshold before showing a lane; it includes the camera only when "
        "accepted",
    )


class PositionOut(BaseModel):
    """The fix moved laterally onto the centerline of the ego lane."""

    lat: float
    lon: float
    road_id: str
    lane_id: str
    lateral_correction_m: float = Field(description="> 0: moved to the left of travel")
    heading: float = Field(description="travel direction of the lane, degrees clockwise from north")
    map_precision: str = Field(
        description="surveyed: lane geometry drawn in the map (Lanelet2, OpenDRIVE, GeoJSON "
        "lanes); approximate: lanes synthesised from an OpenStreetMap road centre line, so the "
        "position is lane-centred, not surveyed"
    )


class GuidanceOut(BaseModel):
    action: str = Field(description="keep, change_left or change_right")
    lanes: int = Field(ge=0, description="lane changes needed in the direction of action")
    target_lanes: list[int] = Field(description="acceptable lanes, counted from the left")
    distance_m: float | None = Field(description="distance to where the manoeuvre must be done")
    message: str


class TimingOut(BaseModel):
    decode: float
    model: float
    map: float
    total: float


class ModelOut(BaseModel):
    name: str
    version: str


class LocalizeResponse(BaseModel):
    lane: LaneOut
    position: PositionOut | None
    guidance: GuidanceOut | None
    warnings: list[str]
    track: str | None = Field(description="send back as `track` with the next frame")
    timing_ms: TimingOut
    model: ModelOut


class ErrorBody(BaseModel):
    code: str
    message: str


class ErrorResponse(BaseModel):
    error: ErrorBody


class HealthResponse(BaseModel):
    status: str


class ReadyResponse(BaseModel):
    ready: bool
    model: bool
    map: bool


class MapInfo(BaseModel):
    name: str
    bounds: list[float] = Field(description="min_lon, min_lat, max_lon, max_lat (degrees)")
    max_lane_count: int


class InfoResponse(BaseModel):
    model: ModelOut
    threshold: float
    map: MapInfo
    max_body_bytes: int
    workers: int
