"""Bounds on a recorded drive, so that no file can make the batch path allocate or run
without bound: the track's size on disk, its number of fixes, the range of its times, and
the time gap at which a drive is cut into segments; the frames read from its video.

One frozen value with no defaults of its own: the settings are the numbers' one home
(``service.settings.Settings.track_limits``, ``LANENAV_TRACK_*``;
``Settings.video_limits``, ``LANENAV_VIDEO_*``).
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True, slots=True)
class TrackLimits:
    """``max_bytes``: a track file larger than this is refused before it is read.
    ``max_fixes``: rows (CSV), points (GPX, GeoJSON) or samples (barefoot) one track may
    hold. ``max_abs_time_s``: a time (seconds on the track's clock, Unix time or any
    other origin) outside ``[-max_abs_time_s, max_abs_time_s]`` marks its row unusable.
    ``split_gap_s``: consecutive matched fixes further apart in time than this start a
    new segment of the drive, whose lane model restarts from the GNSS term alone.
    """

    max_bytes: int
    max_fixes: int
    max_abs_time_s: float
    split_gap_s: float

    def __post_init__(self) -> None:
        for name in ("max_bytes", "max_fixes", "max_abs_time_s", "split_gap_s"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)}")


@dataclass(frozen=True, slots=True)
class VideoLimits:
    """``max_frames``: frames one drive may read from its ``--video``. The video is read
    in order, so a drive reads every frame up to the last one a fix samples: this bounds
    the decoding time whatever the track's times and the video's frame rate. (A frame's
    pixels are held to what one decoded image may have,
    ``model.preprocess.MAX_DECODED_PIXELS``.)
    """

    max_frames: int

    def __post_init__(self) -> None:
        if not self.max_frames > 0:
            raise ValueError(f"max_frames must be > 0, got {self.max_frames}")
