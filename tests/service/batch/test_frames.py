"""Frames: a real mp4 sampled at fix times with an offset, images matched by file-name time."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from service.batch.errors import FrameError
from service.batch.frames import iter_frames, plan_frames
from service.batch.tracks import read_track
from service.limits import VideoLimits


def _video(path: Path, n: int, fps: float = 10.0) -> Path:
    w = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), fps, (64, 48))
    assert w.isOpened()
    for k in range(n):
        img = np.zeros((48, 64, 3), np.uint8)
        img[:] = 8 * k  # frame number encoded in the grey level (k <= 30)
        w.write(img)
    w.release()
    return path


def _track(path: Path, times: list[float]) -> Path:
    lines = ["timestamp,lat,lon"] + [f"{t},{49 + 1e-5 * i},8.4" for i, t in enumerate(times)]
    path.write_text("\n".join(lines) + "\n")
    return path


def test_video__sampled_at_fix_times_with_offset(tmp_path: Path) -> None:
    video = _video(tmp_path / "v.mp4", 30)  # 3.0 s at 10 fps
    track = read_track(_track(tmp_path / "t.csv", [100.0, 100.5, 101.0, 102.5, 103.0]))
    refs = plan_frames(track.fixes, track_path=tmp_path / "t.csv", video=video, video_offset_s=0.4)
    # video time = t - 100 + 0.4 -> frames 4, 9, 14, 29, past the end (3.4 s)
    assert [r.video_index for r in refs] == [4, 9, 14, 29, None]
    assert "past the end of v.mp4 (3.00 s)" in refs[4].note
    got = list(iter_frames(refs, video=video))
    levels = [None if img is None else float(img.mean()) / 8 for img, _ in got]
    for lv, want in zip(levels[:4], [4, 9, 14, 29], strict=True):
        assert lv == pytest.approx(want, abs=0.4)  # mp4v is lossy; the level survives
    assert got[4][0] is None


def test_video__missing_or_broken(tmp_path: Path) -> None:
    track = read_track(_track(tmp_path / "t.csv", [0.0, 1.0]))
    with pytest.raises(FrameError, match="video not found"):
        plan_frames(track.fixes, track_path=tmp_path / "t.csv", video=tmp_path / "none.mp4")
    (tmp_path / "bad.mp4").write_bytes(b"\x00" * 100)
    with pytest.raises(FrameError, match="bad.mp4"):
        plan_frames(track.fixes, track_path=tmp_path / "t.csv", video=tmp_path / "bad.mp4")


def test_video__frames_read_are_bounded(tmp_path: Path, monkeypatch) -> None:
    # A track 3 s long on a 30-frame video at 10 fps reads frames 0..29: over a bound of 20
    # it is refused before a frame is decoded, naming the setting; at 30 it is planned.
    video = _video(tmp_path / "v.mp4", 30)
    track = read_track(_track(tmp_path / "t.csv", [0.0, 1.0, 2.0, 2.9]))
    plan = dict(track_path=tmp_path / "t.csv", video=video)
    refs = plan_frames(track.fixes, **plan, video_limits=VideoLimits(max_frames=30))
    assert [r.video_index for r in refs] == [0, 10, 20, 29]
    with pytest.raises(FrameError, match=r"up to frame 30 \(3 s at 10 frames/s\), over the 20 "):
        plan_frames(track.fixes, **plan, video_limits=VideoLimits(max_frames=20))
    monkeypatch.setenv("LANENAV_VIDEO_MAX_FRAMES", "25")  # the default comes from the settings
    with pytest.raises(FrameError, match="LANENAV_VIDEO_MAX_FRAMES"):
        plan_frames(track.fixes, **plan)
    # frames past the end of the video are not read: they do not count
    long = read_track(_track(tmp_path / "long.csv", [0.0, 1.0, 1e5]))
    refs = plan_frames(long.fixes, **plan, video_limits=VideoLimits(max_frames=11))
    assert refs[2].video_index is None and "past the end" in refs[2].note


def test_video__frames_over_the_decoded_pixel_limit_refused(tmp_path: Path, monkeypatch) -> None:
    import model.preprocess

    video = _video(tmp_path / "v.mp4", 5)  # 64 x 48 = 3072 px
    track = read_track(_track(tmp_path / "t.csv", [0.0, 0.1]))
    monkeypatch.setattr(model.preprocess, "MAX_DECODED_PIXELS", 3000)
    with pytest.raises(FrameError, match="frames of 64x48 px, over the 0.003 MP"):
        plan_frames(track.fixes, track_path=tmp_path / "t.csv", video=video)


def test_images__matched_by_time_in_file_name(tmp_path: Path) -> None:
    d = tmp_path / "frames"
    d.mkdir()
    for t in (10.0, 10.5, 11.0):
        cv2.imwrite(str(d / f"cam_{t:.3f}.jpg"), np.full((20, 30, 3), 100, np.uint8))
    gpx = tmp_path / "t.gpx"
    gpx.write_text(
        '<gpx version="1.1" xmlns="http://www.topografix.com/GPX/1/1"><trk><trkseg>'
        + "".join(
            f'<trkpt lat="{49 + 1e-5 * i}" lon="8.4"><time>1970-01-01T00:00:{t}Z</time></trkpt>'
            for i, t in enumerate(("10.1", "10.9", "12.0"))
        )
        + "</trkseg></trk></gpx>"
    )
    track = read_track(gpx)
    refs = plan_frames(track.fixes, track_path=gpx, images_dir=d)
    assert [r.name for r in refs[:2]] == ["cam_10.000.jpg", "cam_11.000.jpg"]
    assert refs[2].path is None and "within 0.5 s" in refs[2].note
    with pytest.raises(FrameError, match="no image whose file name is a time"):
        empty = tmp_path / "empty"
        empty.mkdir()
        plan_frames(track.fixes, track_path=gpx, images_dir=empty)


def test_images__a_frame_file_over_the_limit_is_refused_unread(tmp_path: Path) -> None:
    # a 1 GiB sparse "frame" was read whole before the decoder refused it
    from model.preprocess import MAX_IMAGE_FILE_BYTES
    from service.batch.frames import FrameRef

    big = tmp_path / "big.jpg"
    with open(big, "wb") as f:
        f.truncate(MAX_IMAGE_FILE_BYTES + 1)
    ok = tmp_path / "ok.png"
    cv2.imwrite(str(ok), np.full((48, 64, 3), 90, np.uint8))
    out = list(iter_frames([FrameRef(path=big), FrameRef(path=ok)]))
    assert out[0][0] is None and "over" in out[0][1] and str(MAX_IMAGE_FILE_BYTES) in out[0][1]
    assert out[1][0] is not None and out[1][0].shape == (48, 64, 3)
