"""Drives as jobs: find the drives in a folder, correct one drive into its output files.

Shared by the local engine (one process, drives one after the other) and the Ray engine
(:mod:`service.batch.ray_engine`), so both write exactly the same files.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

from service.batch.errors import TrackError
from service.batch.outputs import write_csv, write_geojson, write_gpx, write_plot

TRACK_SUFFIXES = (".csv", ".gpx", ".geojson")


@dataclass(frozen=True, slots=True)
class DriveJob:
    """One drive to correct: the track, its frame source and where the outputs go.
    ``video_offset_s``: see :mod:`service.batch.frames`; ``plot_grid``: a lat/lon grid on
    the plot; ``frames``: the frames already planned for the track's fixes
    (:func:`service.batch.frames.plan_frames`, local engine), or None to plan them when
    the drive is corrected."""

    track: str
    out_csv: str
    images_dir: str | None = None
    video: str | None = None
    video_offset_s: float = 0.0
    geojson: str | None = None
    gpx: str | None = None
    plot: str | None = None
    plot_grid: bool = False
    frames: tuple[Any, ...] | None = None


def find_drives(folder: str | Path, out_dir: str | Path) -> list[DriveJob]:
    """Drives in ``folder``: each sub-folder with a ``track.csv`` (frames named by its
    ``image`` column, a ``drive.mp4`` beside it is not used unless the track names no
    frames), and each track file directly in the folder. Outputs go to
    ``out_dir/<drive>.csv``."""
    root, out = Path(folder), Path(out_dir)
    jobs: list[DriveJob] = []
    for p in sorted(root.iterdir()):
        if p.is_dir() and (p / "track.csv").is_file():
            jobs.append(DriveJob(track=str(p / "track.csv"), out_csv=str(out / f"{p.name}.csv")))
        elif p.is_file() and p.suffix.lower() in TRACK_SUFFIXES and p.name != "truth.csv":
            jobs.append(DriveJob(track=str(p), out_csv=str(out / f"{p.stem}.csv")))
    if not jobs:
        raise TrackError(f"{root}: no drives (sub-folders with track.csv, or track files)")
    return jobs


def run_job(corrector: Any, job: DriveJob, progress: bool = False) -> dict[str, Any]:
    """Correct one drive and write its files; returns the summary as a plain dict (plus
    ``seconds`` of wall time) so that it travels through Ray unchanged."""
    from service.batch.correct import lane_polylines_near

    t0 = time.perf_counter()
    res = corrector.correct_file(
        job.track,
        images_dir=job.images_dir,
        video=job.video,
        video_offset_s=job.video_offset_s,
        frames=job.frames,
        progress=progress,
    )
    Path(job.out_csv).parent.mkdir(parents=True, exist_ok=True)
    write_csv(job.out_csv, res.rows)
    if job.geojson:
        write_geojson(job.geojson, res.rows)
    if job.gpx:
        write_gpx(job.gpx, res.rows)
    if job.plot:
        hdmap = corrector.hdmap
        write_plot(
            job.plot,
            res.rows,
            hdmap.to_local,
            lane_polylines_near(hdmap, res.rows),
            title=f"{Path(job.track).name} on {hdmap.name}",
            latlon_grid=job.plot_grid,
        )
    out = asdict(res.summary)
    out["warnings"] = list(out["warnings"])
    out["out_csv"] = job.out_csv
    out["seconds"] = time.perf_counter() - t0
    return out


def run_local(
    corrector: Any, jobs: Sequence[DriveJob], progress: bool = False
) -> list[dict[str, Any]]:
    """The local engine: drives one after the other with one model."""
    return [run_job(corrector, j, progress=progress) for j in jobs]
