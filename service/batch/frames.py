"""Frames for the fixes of a track: image files (named by the track or matched by time)
or a video sampled at the fix times.

Planning (:func:`plan_frames`) decides, for every fix, where its frame comes from and
says why when there is none; loading (:func:`iter_frames`) then decodes them in fix
order. A missing or unreadable frame never stops a drive: its fix is corrected from GNSS
and the map alone and the row says why.

Sources:

* the track's ``image`` column: paths relative to ``--images DIR`` if given, else to the
  track file's folder;
* ``--images DIR`` without an ``image`` column (e.g. a GPX track): each file's time comes
  from its name (the stem, or its last ``_``/``-`` token, read as seconds or ISO 8601,
  e.g. ``1714564800.250.jpg``), and each fix takes the nearest frame within
  ``tolerance_s``;
* ``--video FILE --video-offset S``: the fix at time ``t`` takes the frame shown at video
  time ``t - t_first + S`` (``t_first``: the first usable fix; ``S`` is how far into the
  video the first fix was taken), read through ``cv2.VideoCapture`` sequentially.

Bounds (:class:`service.limits.VideoLimits`, from the settings): a video whose frames
(as the file declares them) have more pixels than one decoded image may
(``model.preprocess.MAX_DECODED_PIXELS``) is refused, and so is a drive that would read
more than ``max_frames`` of its video (every frame up to the last one sampled), before
a frame is decoded: a :class:`FrameError` saying by how much, never a decode without end.
"""

from __future__ import annotations

import bisect
import logging
import re
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from service.batch.errors import FrameError
from service.batch.tracks import TrackFix, parse_time_s
from service.limits import VideoLimits
from service.settings import default_video_limits

log = logging.getLogger(__name__)

IMAGE_SUFFIXES = (".jpg", ".jpeg", ".png")


@dataclass(frozen=True, slots=True)
class FrameRef:
    """Where one fix's frame comes from: an image ``path``, a ``video_index`` (0-based
    frame number), or neither with a ``note`` saying why."""

    path: Path | None = None
    video_index: int | None = None
    note: str | None = None
    name: str | None = None  # how the frame is named in the output (file or video@index)


def _time_of_name(stem: str) -> float | None:
    for cand in (stem, re.split(r"[_\-]", stem)[-1], stem.split("_")[-1]):
        try:
            return parse_time_s(cand)
        except ValueError:
            continue
    return None


def plan_frames(
    fixes: Sequence[TrackFix],
    *,
    track_path: str | Path,
    images_dir: str | Path | None = None,
    video: str | Path | None = None,
    video_offset_s: float = 0.0,
    tolerance_s: float = 0.5,
    video_limits: VideoLimits | None = None,
) -> list[FrameRef]:
    """One :class:`FrameRef` per fix (same order). Raises :class:`FrameError` when the
    source cannot be used at all (folder or video missing, unreadable, no frame in time,
    a video over ``video_limits``, default: the settings')."""
    if images_dir is not None and video is not None:
        raise FrameError("give --images or --video, not both")
    if video is not None:
        return _plan_video(
            fixes, Path(video), video_offset_s, video_limits or default_video_limits()
        )
    has_column = any(f.image for f in fixes)
    if images_dir is not None:
        d = Path(images_dir)
        if not d.is_dir():
            raise FrameError(f"{d}: images folder not found")
        if not has_column:
            return _plan_by_time(fixes, d, tolerance_s)
        base = d
    elif has_column:
        base = Path(track_path).parent
    else:
        note = "no frame: the track has no image column and no --images or --video was given"
        return [FrameRef(note=note) for _ in fixes]
    refs = []
    for f in fixes:
        if not f.image:
            refs.append(FrameRef(note="no frame named in the track"))
            continue
        p = base / f.image
        if p.is_file():
            refs.append(FrameRef(path=p, name=f.image))
        else:
            refs.append(FrameRef(note=f"frame missing: {p}", name=f.image))
    return refs


def _plan_by_time(fixes: Sequence[TrackFix], d: Path, tolerance_s: float) -> list[FrameRef]:
    timed = []
    for p in sorted(d.iterdir()):
        if p.suffix.lower() in IMAGE_SUFFIXES:
            t = _time_of_name(p.stem)
            if t is not None:
                timed.append((t, p))
    if not timed:
        raise FrameError(f"{d}: no image whose file name is a time (e.g. 1714564800.250.jpg)")
    timed.sort()
    times = [t for t, _ in timed]
    refs = []
    for f in fixes:
        if f.t_s is None:
            refs.append(FrameRef(note="no frame: the fix has no time"))
            continue
        k = bisect.bisect_left(times, f.t_s)
        best = min(
            (j for j in (k - 1, k) if 0 <= j < len(times)), key=lambda j: abs(times[j] - f.t_s)
        )
        if abs(times[best] - f.t_s) <= tolerance_s:
            refs.append(FrameRef(path=timed[best][1], name=timed[best][1].name))
        else:
            refs.append(FrameRef(note=f"no frame in {d} within {tolerance_s} s of t={f.t_s:.3f}"))
    if all(r.path is None for r in refs):
        raise FrameError(
            f"{d}: no frame within {tolerance_s} s of any fix (frames span {times[0]:.3f}.."
            f"{times[-1]:.3f} s, fixes {fixes[0].t_s}..{fixes[-1].t_s})"
        )
    return refs


@dataclass(frozen=True, slots=True)
class _VideoInfo:
    fps: float
    frames: int
    width_px: int
    height_px: int


def _video_info(path: Path) -> _VideoInfo:
    import cv2

    if not path.is_file():
        raise FrameError(f"{path}: video not found")
    cap = cv2.VideoCapture(str(path))
    try:
        if not cap.isOpened():
            raise FrameError(f"{path}: cannot open video")
        fps = float(cap.get(cv2.CAP_PROP_FPS) or 0.0)
        count = int(cap.get(cv2.CAP_PROP_FRAME_COUNT) or 0)
        width = int(cap.get(cv2.CAP_PROP_FRAME_WIDTH) or 0)
        height = int(cap.get(cv2.CAP_PROP_FRAME_HEIGHT) or 0)
    finally:
        cap.release()
    if not fps > 0 or count <= 0:
        raise FrameError(f"{path}: unreadable video (fps {fps}, {count} frames)")
    return _VideoInfo(fps, count, width, height)


def _plan_video(
    fixes: Sequence[TrackFix], path: Path, offset_s: float, limits: VideoLimits
) -> list[FrameRef]:
    from model.preprocess import MAX_DECODED_PIXELS

    info = _video_info(path)
    if info.width_px * info.height_px > MAX_DECODED_PIXELS:
        raise FrameError(
            f"{path}: frames of {info.width_px}x{info.height_px} px, over the "
            f"{MAX_DECODED_PIXELS / 1e6:g} MP one decoded frame may have"
        )
    fps, count = info.fps, info.frames
    duration = count / fps
    t0 = next((f.t_s for f in fixes if f.usable and f.t_s is not None), None)
    refs = []
    late = 0
    for f in fixes:
        if f.t_s is None or t0 is None:
            refs.append(FrameRef(note="no frame: the fix has no time"))
            continue
        vt = f.t_s - t0 + offset_s
        idx = int(round(vt * fps))
        if vt < 0:
            refs.append(
                FrameRef(note=f"no frame: video time {vt:.2f} s is before the start of {path.name}")
            )
        elif idx >= count:
            late += 1
            refs.append(
                FrameRef(
                    note=f"no frame: video time {vt:.2f} s is past the end of {path.name} ({duration:.2f} s)"
                )
            )
        else:
            refs.append(FrameRef(video_index=idx, name=f"{path.name}@{idx}"))
    # read in order: the frames up to the last one sampled are all decoded
    read = 1 + max((r.video_index for r in refs if r.video_index is not None), default=-1)
    if read > limits.max_frames:
        raise FrameError(
            f"{path}: the track samples the video up to frame {read} ({read / fps:.0f} s at "
            f"{fps:g} frames/s), over the {limits.max_frames} frames one drive may read "
            "(LANENAV_VIDEO_MAX_FRAMES); split the track and the video"
        )
    if late:
        log.warning(
            "%s is shorter than the track: %d fixes past its end (%.2f s)", path, late, duration
        )
    return refs


def iter_frames(
    refs: Sequence[FrameRef], video: str | Path | None = None
) -> Iterator[tuple[np.ndarray | None, str | None]]:
    """Yield ``(image_bgr or None, note or None)`` per ref, in order. Image files go
    through the model's own decoder (EXIF orientation applied, as the service does)."""
    from model.errors import ModelError
    from model.preprocess import MAX_IMAGE_FILE_BYTES, decode_image

    cap = None
    pos = -1  # index of the frame last grabbed from the video
    last: np.ndarray | None = None
    try:
        for r in refs:
            if r.path is not None:
                try:
                    size = r.path.stat().st_size
                    if size > MAX_IMAGE_FILE_BYTES:  # refused unread: a frame costs its size
                        raise OSError(f"{size} bytes, over {MAX_IMAGE_FILE_BYTES}")
                    yield decode_image(r.path.read_bytes()), None
                except (OSError, ModelError) as e:
                    yield None, f"frame unreadable: {r.path} ({e})"
            elif r.video_index is not None:
                if cap is None:
                    import cv2

                    cap = cv2.VideoCapture(str(video))
                if r.video_index < pos:  # fixes are in time order; only a reopen goes back
                    cap.release()
                    import cv2

                    cap = cv2.VideoCapture(str(video))
                    pos, last = -1, None
                ok = True
                while pos < r.video_index and ok:
                    ok = cap.grab()
                    pos += 1
                    if ok and pos == r.video_index:
                        ok, last = cap.retrieve()
                if ok and last is not None and pos == r.video_index:
                    yield last, None
                else:
                    yield None, f"no frame: {video} ends before frame {r.video_index}"
            else:
                yield None, r.note
    finally:
        if cap is not None:
            cap.release()
