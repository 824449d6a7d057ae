"""Values that cross the ``mapmatch`` boundary: frozen dataclasses with units in field names.

Conventions (see ``../shared/DESIGN.md``): headings are degrees clockwise from north in
``[0, 360)``; local coordinates are metres in the map's transverse-Mercator frame (x east,
y north); lanes are ordered left to right in the direction of travel; lateral quantities are
positive to the left of the travel direction.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np


def _check_finite(name: str, value: float) -> None:
    if isinstance(value, bool) or not isinstance(value, int | float | np.floating | np.integer):
        raise ValueError(f"{name} must be a number, got {type(value).__name__}")
    if not math.isfinite(float(value)):
        raise ValueError(f"{name} must be finite, got {value!r}")


#: 68 % horizontal radius of a circular Gaussian in units of its per-axis sigma: the
#: stated ``GnssFix.accuracy_m`` is this many sigmas.
RADIUS68_PER_SIGMA = math.sqrt(-2.0 * math.log(1.0 - 0.68))


@dataclass(frozen=True, slots=True)
class GnssFix:
    """A coarse GNSS fix (WGS84).

    ``accuracy_m`` is the stated horizontal accuracy in metres (> 0): the 68 % radius, as
    phone platforms report it, i.e. 1.5096 per-axis sigmas of a circular Gaussian (the lane
    model, :mod:`mapmatch.lanemodel`, converts it). ``heading_deg`` is the
    course over ground, degrees clockwise from north (any finite value, normalised to
    ``[0, 360)``), or None when unknown (e.g. standing still). ``speed_mps`` >= 0.
    Out-of-range, NaN or infinite values raise ``ValueError`` naming the field.
    """

    lat_deg: float
    lon_deg: float
    heading_deg: float | None = None
    accuracy_m: float = 5.0
    speed_mps: float | None = None
    t_s: float | None = None

    def __post_init__(self) -> None:
        _check_finite("lat_deg", self.lat_deg)
        _check_finite("lon_deg", self.lon_deg)
        if not -90.0 <= self.lat_deg <= 90.0:
            raise ValueError(f"lat_deg must be in [-90, 90], got {self.lat_deg}")
        if not -180.0 <= self.lon_deg <= 180.0:
            raise ValueError(f"lon_deg must be in [-180, 180], got {self.lon_deg}")
        _check_finite("accuracy_m", self.accuracy_m)
        if not 0.0 < self.accuracy_m <= 10_000.0:
            raise ValueError(f"accuracy_m must be in (0, 10000], got {self.accuracy_m}")
        if self.heading_deg is not None:
            _check_finite("heading_deg", self.heading_deg)
            object.__setattr__(self, "heading_deg", float(self.heading_deg) % 360.0)
        if self.speed_mps is not None:
            _check_finite("speed_mps", self.speed_mps)
            if self.speed_mps < 0:
                raise ValueError(f"speed_mps must be >= 0, got {self.speed_mps}")
        if self.t_s is not None:
            _check_finite("t_s", self.t_s)


@dataclass(frozen=True, slots=True)
class LaneInfo:
    """One lane of a carriageway at the matched station.

    ``id`` is the lanelet's relation id for Lanelet2 maps (``"<id>:inv"`` for the reverse
    direction of a ``one_way=no`` lanelet), the ``lane_id`` property for GeoJSON maps.
    ``width_m`` is the width at the station. ``can_change_left``/``can_change_right``: a
    change across that boundary is allowed by its marking (and a lane exists there).
    ``successors``/``predecessors``: lane ids that follow / precede this lane.
    ``left_ids``/``right_ids``: same-direction lanes directly beside it (all along its length;
    several where neighbours are split differently).
    """

    id: str
    width_m: float
    can_change_left: bool
    can_change_right: bool
    successors: tuple[str, ...]
    predecessors: tuple[str, ...] = ()
    left_ids: tuple[str, ...] = ()
    right_ids: tuple[str, ...] = ()
    turn_direction: str | None = None


@dataclass(frozen=True, slots=True)
class RoadMatch:
    """A fix matched onto a carriageway.

    ``lanes`` are ordered left to right in the travel direction; ``lane_count == len(lanes)``.
    ``station_m`` is the arc length from the start of the nearest lane's centerline to the
    foot point of the fix. ``nearest_lane_index`` is the lane (from the left, 0-based) the
    raw fix falls in. ``heading_deg`` is the travel direction of that lane at the fix;
    ``lateral_offset_m`` the signed distance of the raw fix from its centerline (> 0: left).
    ``fix_x_m``/``fix_y_m`` are the raw fix in the map's local frame (used by ``snap``).
    ``log_likelihood`` is the score of the chosen lane (see ``HDMap.match``).
    ``map_precision`` is ``"surveyed"`` for lane geometry drawn in the map (Lanelet2,
    OpenDRIVE, GeoJSON lanes) and ``"approximate"`` for lanes synthesised from a road centre
    line and its lane count (OpenStreetMap): the snap is then lane-centred, not surveyed.
    """

    road_id: str
    lanes: tuple[LaneInfo, ...]
    lane_count: int
    station_m: float
    nearest_lane_index: int
    heading_deg: float
    lateral_offset_m: float
    fix_x_m: float = 0.0
    fix_y_m: float = 0.0
    log_likelihood: float = 0.0
    map_precision: str = "surveyed"


@dataclass(frozen=True, slots=True)
class SnappedPosition:
    """The fix moved across onto a lane's centerline, keeping its along-track position.

    ``lateral_correction_m > 0`` means the position moved to the left of the travel
    direction. ``heading_deg`` is the lane's travel direction at the snapped point.
    ``map_precision``: as in ``RoadMatch`` (``"approximate"``: a synthesised lane centre).
    """

    lat_deg: float
    lon_deg: float
    lane_id: str
    road_id: str
    lateral_correction_m: float
    heading_deg: float
    map_precision: str = "surveyed"


@dataclass(frozen=True, slots=True)
class Guidance:
    """What to do before the next decision point.

    ``action`` is ``"keep"``, ``"change_left"`` or ``"change_right"``; ``lanes`` >= 0 lane
    changes; ``target_lanes`` the acceptable lanes (from the left, in the current
    carriageway); ``distance_m`` along the road to the point where the choice must be made
    (None when there is no decision point within the look-ahead); ``message`` for people.
    """

    action: str
    lanes: int
    target_lanes: tuple[int, ...]
    distance_m: float | None
    message: str


@dataclass(frozen=True, slots=True, eq=False)
class LaneGeometry:
    """Polylines of one lane in the map's local frame, metres, each ``(N, 2)`` float64 (x, y).

    ``left_m``/``right_m`` are the boundaries oriented in the travel direction,
    ``centerline_m`` the resampled midline; ``width_m`` ``(N,)`` the width at each centerline
    point. Markings are the boundary's ``"type"`` or ``"type:subtype"`` as in the map
    (e.g. ``"line_thin:dashed"``, ``"curbstone:high"``, ``"virtual"``).
    """

    lane_id: str
    left_m: np.ndarray
    right_m: np.ndarray
    centerline_m: np.ndarray
    width_m: np.ndarray
    left_marking: str
    right_marking: str
    successors: tuple[str, ...] = field(default=())
