"""The JPEG header walk follows the marker structure to the end-of-image marker: a file
cut anywhere before EOI is a truncated JPEG before it is decoded, on real photos, on
progressive files and on files with restart markers; bytes after EOI are ignored."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from model.errors import ImageDecodeError
from model.preprocess import _jpeg_header, decode_image

SHARED_FRAMES = Path(__file__).resolve().parents[2] / ".." / "shared" / "data" / "frames"
CUT_BEFORE_EOI = "truncated JPEG: the data ends before its end-of-image marker"


def _real_jpegs() -> list[Path]:
    if not SHARED_FRAMES.is_dir():
        pytest.skip("../shared/data/frames not available")
    files = sorted(SHARED_FRAMES.rglob("*.jpg"))[::4]  # a spread of the folders
    assert files
    return files


def _encode(img: np.ndarray, *params: int) -> bytes:
    ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, 90, *params])
    assert ok
    return buf.tobytes()


def _textured(seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return cv2.GaussianBlur(rng.integers(0, 255, (240, 320, 3), dtype=np.uint8), (5, 5), 2)


def test_decode_image__real_jpegs_cut_before_eoi_are_truncated() -> None:
    for path in _real_jpegs():
        data = path.read_bytes()
        start = data.rfind(b"\xff\xd9") - _jpeg_header(data).scan_bytes  # the first scan
        for cut in [start + 20, *(int(len(data) * f) for f in (0.5, 0.9, 0.99, 0.999))]:
            with pytest.raises(ImageDecodeError, match=CUT_BEFORE_EOI):
                decode_image(data[:cut])
        with pytest.raises(ImageDecodeError, match=CUT_BEFORE_EOI):
            decode_image(data[: data.rfind(b"\xff\xd9")])  # only the EOI marker missing


def test_decode_image__real_jpegs_cut_with_an_eoi_appended_are_truncated() -> None:
    # libjpeg decodes these (grey fill, a warning nobody reports): _check_complete's
    # checks; a cut inside the last row of blocks is their known limit (docs/SERVICE.md)
    for path in _real_jpegs():
        data = path.read_bytes()
        for f in (0.3, 0.6, 0.9):
            with pytest.raises(ImageDecodeError, match="truncated JPEG"):
                decode_image(data[: int(len(data) * f)] + b"\xff\xd9")


def test_decode_image__real_jpegs_with_trailing_bytes_decode_as_without() -> None:
    for path in _real_jpegs():
        data = path.read_bytes()
        trailer = b"\x00\x00\x00\x18ftypmp42" + b"\xff\xd8\xff\xe0junk\xff\xd9" + bytes(300)
        np.testing.assert_array_equal(decode_image(data + trailer), decode_image(data))


@pytest.mark.parametrize(
    "params",
    [(), (cv2.IMWRITE_JPEG_PROGRESSIVE, 1), (cv2.IMWRITE_JPEG_RST_INTERVAL, 4)],
    ids=["baseline", "progressive", "restart-markers"],
)
def test_jpeg_header__walks_every_scan_to_eoi(params) -> None:
    data = _encode(_textured(), *params)
    header = _jpeg_header(data)
    assert header.scan_bytes == len(data) - 2 - data.index(b"\xff\xda")  # first scan to EOI
    decode_image(data)
    # cut at every marker after the first scan (a later scan, its tables) and between
    cuts = [k for k in range(data.index(b"\xff\xda") + 2, len(data) - 2) if data[k] == 0xFF]
    cuts = cuts[:: max(1, len(cuts) // 40)]
    for cut in [*cuts, len(data) - 2, len(data) - 1]:
        with pytest.raises(ImageDecodeError, match=CUT_BEFORE_EOI):
            _jpeg_header(data[:cut])


def test_jpeg_header__an_eoi_inside_a_segment_between_scans_is_not_the_end() -> None:
    data = _encode(_textured(1), cv2.IMWRITE_JPEG_PROGRESSIVE, 1)
    second_scan = data.index(b"\xff\xda", data.index(b"\xff\xda") + 2)
    comment = b"\xff\xfe\x00\x08\xff\xd9xyz\xff"  # COM whose text holds the EOI bytes
    cut = data[:second_scan] + comment
    with pytest.raises(ImageDecodeError, match=CUT_BEFORE_EOI):
        _jpeg_header(cut)
    whole = data[:second_scan] + comment + data[second_scan:]
    assert _jpeg_header(whole).scan_bytes == len(whole) - 2 - data.index(b"\xff\xda")
