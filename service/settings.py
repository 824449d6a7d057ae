"""Service settings: environment variables with the ``LANENAV_`` prefix, then CLI flags.

``lanenav serve`` builds a :class:`Settings` from the environment and overrides the
fields its flags name; tests build one directly. Nothing here loads the model or the map:
that happens in the app's lifespan.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Annotated

from pydantic import Field, field_validator, model_validator
from pydantic_settings import BaseSettings, NoDecode, SettingsConfigDict

from mapmatch.lanemodel import RADIUS68_PER_SIGMA, LaneModelParams
from service.limits import TrackLimits, VideoLimits

#: Bundled Lanelet2 demo map (written by ``lanenav demo-map``, shipped as package data).
DEFAULT_MAP_PATH = Path(__file__).resolve().parent.parent / "mapmatch" / "data" / "demo_city.osm"


def available_cores() -> int:
    """Cores this process may use (its CPU affinity), at least 1."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # not on Linux
        return max(1, os.cpu_count() or 1)


class Settings(BaseSettings):
    """Everything the service can be told; every field can come from ``LANENAV_<NAME>``.

    ``api_keys`` is a comma-separated list in the environment (``LANENAV_API_KEYS=k1,k2``);
    empty means the service is open. ``secret`` signs track tokens; when unset, a random
    per-process secret is drawn at start-up (tokens then do not survive a restart).
    """

    model_config = SettingsConfigDict(env_prefix="LANENAV_", extra="ignore")

    host: str = "127.0.0.1"
    port: int = Field(8000, ge=0, le=65535)
    map_path: Path = DEFAULT_MAP_PATH
    #: Where a map in metres without a usable georeference has its (0, 0): ``LAT,LON``
    #: degrees (``LANENAV_MAP_ORIGIN=57.70,11.97``; ``--map-origin``); None: the map's own.
    map_origin: Annotated[tuple[float, float] | None, NoDecode] = None
    #: None: the predictor's default weights (``model/weights/default.pt``).
    weights_path: Path | None = None
    #: ONNX Runtime by default: at parity (1e-4, tested) it is the faster runtime for the
    #: shipped network on CPU (docs/BENCHMARKS.md, ``lanenav bench model``).
    backend: str = Field("onnx", pattern="^(torch|onnx)$")
    #: None: the checkpoint's own decision threshold.
    threshold: float | None = Field(None, ge=0.0, le=1.0)

    #: Server processes (``lanenav serve --workers``), each with its own model; one
    #: inference thread per process runs decode + model + map off the event loop.
    workers: int = Field(1, ge=1, le=64)
    #: The model's intra-op threads in each process; None: the cores shared out among
    #: the processes (at least 1 each).
    model_threads: int | None = Field(None, ge=1, le=256)
    #: Whether ONNX Runtime's pool threads busy-wait for the next run instead of sleeping
    #: (``session.intra_op.allow_spinning`` / ``inter_op``; the torch backend ignores it).
    #: Off, chosen by ``lanenav bench service --profile --spinning 1,0`` (docs/BENCHMARKS.md,
    #: "Session 4"): on shared cores the spinning thread takes the core that the event
    #: loop, the decode and the map stage need (HTTP p50 2-4x lower without it there).
    model_spinning: bool = False
    #: Requests allowed to wait for the inference thread; beyond that 503 at once.
    queue_size: int = Field(8, ge=0, le=10_000)
    #: Deadline of one request from admission to answer, seconds.
    request_timeout_s: float = Field(10.0, gt=0.0, le=600.0)
    #: Whole request body limit, bytes (multipart envelope included).
    max_body_bytes: int = Field(10 * 1024 * 1024, ge=1024)
    #: A request's headers and body must have arrived this many seconds after its first
    #: byte (for the first request of a connection: after the connection opened); a slow
    #: client past it gets 408 and the connection is closed.
    read_timeout_s: float = Field(10.0, gt=0.0, le=600.0)
    #: Seconds a client should wait before retrying after a 503.
    retry_after_s: int = Field(1, ge=0, le=3600)

    api_keys: Annotated[list[str], NoDecode] = Field(default_factory=list)
    secret: str | None = None
    #: Track tokens older than this are ignored (with a warning).
    track_ttl_s: float = Field(30.0, gt=0.0)

    # --- the lane model (mapmatch.lanemodel), shared by /localize and the batch path ---
    #: Mean time between lane changes, s: crossings in dt are Poisson(dt / tau).
    track_tau_s: float = Field(8.0, gt=0.0)
    #: A lane change takes at least this long (s) ...
    lane_change_min_s: float = Field(2.0, gt=0.0)
    #: ... and at least this much forward travel (m) when the speed is known.
    lane_change_min_m: float = Field(25.0, ge=0.0)
    #: Weight of a move across a boundary the map marks as not crossable.
    lane_forbidden_factor: float = Field(1e-3, ge=0.0, lt=1.0)
    #: Share of every transition row spread over all lanes (a wrong match never dead-ends).
    lane_jump: float = Field(1e-4, ge=0.0, lt=1.0)
    #: No frame makes a lane impossible: camera likelihood floor (share of a uniform).
    camera_floor: float = Field(1e-3, ge=0.0, lt=1.0)
    #: Per-axis GNSS sigma per metre of stated accuracy: accuracy is the 68 % horizontal
    #: radius (phone platforms), 1.5096 sigma of a circular Gaussian.
    gnss_radius_to_sigma: float = Field(1.0 / RADIUS68_PER_SIGMA, gt=0.0)
    #: Smallest per-axis GNSS sigma believed, m (receivers that claim centimetres).
    gnss_sigma_floor_m: float = Field(0.5, ge=0.0)
    #: Share of the GNSS lateral term that is a uniform outlier density over the road.
    gnss_outlier_share: float = Field(0.02, ge=0.0, lt=1.0)
    #: Successor steps searched to link the lanes of consecutive steps.
    lane_max_hops: int = Field(4, ge=0, le=64)
    #: Share of the GNSS error variance that is a slowly varying lateral offset (the
    #: rest is white, independent from fix to fix); 0 takes every fix as independent
    #: (with one cell, one scale and the camera locked: lane model v1, the default).
    #: Lane model v2 (the offset in the state, 0.75 / 15 cells / factors (0.5, 1, 2) /
    #: white prior 0.5) with the camera modes (locked/left/right, 0.98/0.01/0.01, 3 s)
    #: is ``service.batch.autolabel.LANE_MODELS["camera"]``: it beat v1 on drives over
    #: the training maps but lost to it on the reserved maps at sigma 2.5 and 5 m, and
    #: decodes an hour of frames several times slower (docs/BENCHMARKS.md, "Lane model
    #: v2: the camera's persistent error" and its "Session 4"), so it stays opt-in.
    gnss_offset_share: float = Field(0.0, ge=0.0, lt=1.0)
    #: Time constant of the offset's Gauss-Markov drift, s.
    gnss_offset_tau_s: float = Field(30.0, gt=0.0)
    #: Offset grid: cells (odd) over +-span stationary sigmas of the offset.
    gnss_offset_cells: int = Field(1, ge=1, le=101)
    gnss_offset_span: float = Field(3.0, gt=0.0, le=10.0)
    #: Factors the stated accuracy may be off by (the true sigma is factor x stated), and
    #: their prior weights; the offset hypotheses use the factors up to 1 only (see
    #: mapmatch.lanemodel.error_hypotheses).
    gnss_scale_factors: tuple[float, ...] = (1.0,)
    gnss_scale_prior: tuple[float, ...] = (1.0,)
    #: Prior probability that a receiver's error is white (no offset; every scale again).
    gnss_white_prior: float = Field(0.0, ge=0.0, lt=1.0)
    #: The camera's persistent error in the state (mapmatch.lanemodel.CAMERA_MODES): the
    #: modes the camera may be in (``locked``: its likelihood is of the true lane;
    #: ``left``/``right``: of the lane next to it), their stationary weights, and the time
    #: constant of a mode, s. ``("locked",)`` alone (the default) counts every frame as
    #: independent evidence; the tested setting, chosen on `lanenav bench fusion` over
    #: drives on three training merges, is ("locked", "left", "right"), (0.98, 0.01,
    #: 0.01), 3 s (docs/BENCHMARKS.md, "Lane model v2: the camera's persistent error").
    camera_modes: tuple[str, ...] = ("locked",)
    camera_mode_prior: tuple[float, ...] = (1.0,)
    camera_mode_tau_s: float = Field(3.0, gt=0.0)

    # --- recorded tracks (lanenav correct; service.limits) ---
    #: A track file larger than this is refused before it is read, bytes.
    track_max_bytes: int = Field(256 * 1024 * 1024, ge=1)
    #: Rows / points one track may hold (a day at 10 Hz is 864 000).
    track_max_fixes: int = Field(1_000_000, ge=1)
    #: Times beyond +- this (seconds on the track's clock) mark their row unusable; the
    #: default is 2100-01-01 in Unix time.
    track_max_abs_time_s: float = Field(4_102_444_800.0, gt=0.0)
    #: Matched fixes further apart in time than this start a new segment of the drive
    #: (the lane model restarts from the GNSS term), seconds; at most an hour, so that no
    #: transition is ever sized by a longer gap.
    track_split_gap_s: float = Field(300.0, gt=0.0, le=3600.0)
    #: Frames one drive may read from its --video (in order, up to the last one sampled):
    #: two hours at 30 frames/s.
    video_max_frames: int = Field(216_000, ge=1)

    @field_validator("map_origin", mode="before")
    @classmethod
    def _parse_origin(cls, value: object) -> object:
        if isinstance(value, str):
            from mapmatch import parse_origin

            return parse_origin(value) if value.strip() else None
        return value

    @field_validator("api_keys", mode="before")
    @classmethod
    def _split_keys(cls, value: object) -> object:
        if isinstance(value, str):
            return [k.strip() for k in value.split(",") if k.strip()]
        return value

    @model_validator(mode="after")
    def _lane_model_is_valid(self) -> Settings:
        # the lane model checks what needs several fields (an odd grid, one prior weight a
        # scale): a bad combination fails here, as one setting error, not at first use
        self.lane_model_params()
        return self

    def threads_per_process(self) -> int:
        """Intra-op threads of each process's model: ``model_threads`` or a fair share."""
        return self.model_threads or max(1, available_cores() // self.workers)

    def lane_model_params(self) -> LaneModelParams:
        """The lane model's parameters (their one home is here)."""
        return LaneModelParams(
            lane_change_tau_s=self.track_tau_s,
            lane_change_min_s=self.lane_change_min_s,
            lane_change_min_m=self.lane_change_min_m,
            forbidden_factor=self.lane_forbidden_factor,
            jump=self.lane_jump,
            camera_floor=self.camera_floor,
            gnss_radius_to_sigma=self.gnss_radius_to_sigma,
            gnss_sigma_floor_m=self.gnss_sigma_floor_m,
            gnss_outlier_share=self.gnss_outlier_share,
            max_hops=self.lane_max_hops,
            gnss_offset_share=self.gnss_offset_share,
            gnss_offset_tau_s=self.gnss_offset_tau_s,
            gnss_offset_cells=self.gnss_offset_cells,
            gnss_offset_span=self.gnss_offset_span,
            gnss_scale_factors=self.gnss_scale_factors,
            gnss_scale_prior=self.gnss_scale_prior,
            gnss_white_prior=self.gnss_white_prior,
            camera_modes=self.camera_modes,
            camera_mode_prior=self.camera_mode_prior,
            camera_mode_tau_s=self.camera_mode_tau_s,
        )

    def track_limits(self) -> TrackLimits:
        """The bounds on a recorded track (their one home is here)."""
        return TrackLimits(
            max_bytes=self.track_max_bytes,
            max_fixes=self.track_max_fixes,
            max_abs_time_s=self.track_max_abs_time_s,
            split_gap_s=self.track_split_gap_s,
        )

    def video_limits(self) -> VideoLimits:
        """The bounds on a drive's video (their one home is here)."""
        return VideoLimits(max_frames=self.video_max_frames)


def default_video_limits() -> VideoLimits:
    """The bounds on a drive's video from the environment and the defaults above."""
    return Settings().video_limits()


def default_track_limits() -> TrackLimits:
    """The bounds on a recorded track from the environment and the defaults above."""
    return Settings().track_limits()


def default_lane_model_params() -> LaneModelParams:
    """The lane model's parameters from the environment and the defaults above."""
    return Settings().lane_model_params()
