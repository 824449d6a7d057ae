"""decode_image / prepare / to_input_tensor with real codecs and hand-built files."""

from __future__ import annotations

import struct
from pathlib import Path

import cv2
import numpy as np
import pytest

from model.config import ModelConfig
from model.errors import ImageDecodeError, ImageTooLargeError, ModelError, UnsupportedImageError
from model.geometry import crop_box_3x2, transform_point
from model.preprocess import (
    decode_image,
    decode_image_scaled,
    image_size,
    prepare,
    to_input_tensor,
)


def _jpeg(img: np.ndarray, quality: int = 95) -> bytes:
    ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, quality])
    assert ok
    return buf.tobytes()


def _png(img: np.ndarray) -> bytes:
    ok, buf = cv2.imencode(".png", img)
    assert ok
    return buf.tobytes()


def _exif_app1(orientation: int) -> bytes:
    """APP1 segment with a big-endian TIFF IFD holding one Orientation (0x0112) entry."""
    ifd = struct.pack(">H", 1) + struct.pack(">HHIHH", 0x0112, 3, 1, orientation, 0)
    tiff = b"MM\x00\x2a" + struct.pack(">I", 8) + ifd + struct.pack(">I", 0)
    body = b"Exif\x00\x00" + tiff
    return b"\xff\xe1" + struct.pack(">H", len(body) + 2) + body


def _landscape_top_white(w: int = 96, h: int = 64) -> np.ndarray:
    img = np.zeros((h, w, 3), np.uint8)
    img[: h // 2] = 255  # top half white, bottom half black
    return img


def test_decode_image__jpeg_round_trip_bgr():
    img = np.zeros((64, 96, 3), np.uint8)
    img[..., 2] = 200  # red in BGR
    out = decode_image(_jpeg(img))
    assert out.shape == (64, 96, 3) and out.dtype == np.uint8
    assert out[..., 2].mean() > 190 and out[..., 0].mean() < 10


def test_decode_image__exif_orientation_6_comes_out_upright():
    # A phone held upright stores the frame sideways with Orientation 6 ("rotate 90 deg
    # clockwise to display"): the stored top edge becomes the displayed right edge.
    data = _jpeg(_landscape_top_white())
    tagged = data[:2] + _exif_app1(6) + data[2:]
    out = decode_image(tagged)
    assert out.shape == (96, 64, 3)  # portrait after rotation
    right, left = out[:, 40:].mean(), out[:, :24].mean()
    assert right > 240 and left < 15
    # Without the tag the same pixels stay landscape.
    assert decode_image(data).shape == (64, 96, 3)


def test_decode_image__exif_orientation_3_rotates_180():
    data = _jpeg(_landscape_top_white())
    out = decode_image(data[:2] + _exif_app1(3) + data[2:])
    assert out.shape == (64, 96, 3)
    assert out[40:].mean() > 240 and out[:24].mean() < 15  # white now at the bottom


def test_decode_image__large_jpeg_decoded_at_reduced_scale():
    rng = np.random.default_rng(0)
    big = cv2.resize(rng.integers(0, 255, (48, 72, 3), dtype=np.uint8), (3072, 2048))
    data = _jpeg(big, quality=80)
    out = decode_image(data)  # paper input 384x256 -> 1/8 still covers it
    assert out.shape == (256, 384, 3)
    assert decode_image(data, min_size_wh=(768, 512)).shape == (512, 768, 3)
    # The reduced decode is the same picture (mean colour within a few levels).
    ref = cv2.resize(big, (384, 256), interpolation=cv2.INTER_AREA)
    assert np.abs(out.astype(float) - ref).mean() < 12
    # Stored sideways (Orientation 6): displayed 2048x3072, whose 3:2 crop (2048x1365)
    # only covers 384x256 down to 1/4; the result is upright.
    rotated = decode_image(data[:2] + _exif_app1(6) + data[2:])
    assert rotated.shape == (768, 512, 3)


def test_decode_image__grayscale_and_rgba_png_converted():
    gray = np.full((40, 60), 128, np.uint8)
    out = decode_image(_png(gray))
    assert out.shape == (40, 60, 3) and int(out[0, 0, 0]) == 128
    rgba = np.zeros((40, 60, 4), np.uint8)
    rgba[..., 1] = 250  # green in BGRA
    rgba[..., 3] = 255
    out = decode_image(_png(rgba))
    assert out.shape == (40, 60, 3) and int(out[0, 0, 1]) == 250 and int(out[0, 0, 0]) == 0


def test_decode_image__sixteen_bit_png_to_eight_bit():
    img = np.full((32, 48, 3), 65535, np.uint16)
    out = decode_image(_png(img))
    assert out.dtype == np.uint8 and int(out.min()) == 255


def test_decode_image__empty_bytes():
    with pytest.raises(ImageDecodeError, match="empty"):
        decode_image(b"")


def test_decode_image__text_file():
    with pytest.raises(ImageDecodeError, match="not a JPEG or PNG"):
        decode_image(b"lat,lon\n48.1,11.5\n")


@pytest.mark.parametrize("keep", [0.2, 0.5, 0.9])
def test_decode_image__truncated_jpeg(keep):
    rng = np.random.default_rng(1)
    data = _jpeg(rng.integers(0, 255, (128, 192, 3), dtype=np.uint8))
    with pytest.raises(ImageDecodeError, match="truncated"):
        decode_image(data[: int(len(data) * keep)])


def test_decode_image__truncated_header_only():
    data = _jpeg(np.zeros((64, 96, 3), np.uint8))
    with pytest.raises(ImageDecodeError):
        decode_image(data[:40])


def test_decode_image__truncated_png():
    rng = np.random.default_rng(2)
    data = _png(rng.integers(0, 255, (64, 96, 3), dtype=np.uint8))
    with pytest.raises(ImageDecodeError):
        decode_image(data[: len(data) // 2])


def test_decode_image__one_pixel_image():
    with pytest.raises(UnsupportedImageError, match="too small"):
        decode_image(_png(np.zeros((1, 1, 3), np.uint8)))


def _patch_jpeg_size(data: bytes, w: int, h: int) -> bytes:
    i = data.index(b"\xff\xc0")
    return data[: i + 5] + struct.pack(">HH", h, w) + data[i + 9 :]


def test_decode_image__30000x30000_jpeg_header_refused_before_decoding():
    data = _patch_jpeg_size(_jpeg(np.zeros((64, 96, 3), np.uint8)), 30000, 30000)
    assert image_size(data) == ("jpeg", 30000, 30000)
    with pytest.raises(ImageTooLargeError, match="30000x30000"):
        decode_image(data)


def test_decode_image__30000x30000_png_header_refused():
    data = bytearray(_png(np.zeros((64, 96, 3), np.uint8)))
    data[16:24] = struct.pack(">II", 30000, 30000)
    with pytest.raises(ImageTooLargeError):
        decode_image(bytes(data))


def test_decode_image__png_bomb_refused_by_decoded_size():
    # 8000x6000 = 48 MP: under the header limit, but a PNG has no reduced decode, so it
    # would decode in full (a 10 MB body can hold such a PNG when it is flat).
    data = bytearray(_png(np.zeros((64, 96, 3), np.uint8)))
    data[16:24] = struct.pack(">II", 8000, 6000)
    with pytest.raises(ImageTooLargeError, match="would decode to more than 40 MP"):
        decode_image(bytes(data))


def test_decode_image__errors_share_the_model_base():
    for bad in (b"", b"hello", b"\xff\xd8\xff\xe0"):
        with pytest.raises(ModelError):
            decode_image(bad)
    with pytest.raises(ImageDecodeError):
        decode_image("not bytes")  # type: ignore[arg-type]


def test_prepare__crops_3x2_and_maps_points():
    cfg = ModelConfig.lite()
    img = np.zeros((400, 300, 3), np.uint8)  # portrait 300 wide x 400 tall
    img[200, 150] = 255
    out, h = prepare(img, cfg)
    assert out.shape == (128, 192, 3)
    # 3:2 crop keeps rows 100..299 (200 tall); the image centre maps to the input centre.
    np.testing.assert_allclose(transform_point(h, (149.5, 199.5)), (95.5, 63.5), atol=1e-9)


def test_prepare__rejects_non_bgr():
    with pytest.raises(UnsupportedImageError):
        prepare(np.zeros((10, 10), np.uint8), ModelConfig.lite())
    with pytest.raises(UnsupportedImageError):
        prepare(np.zeros((10, 10, 3), np.float32), ModelConfig.lite())


def test_to_input_tensor__bgr_to_rgb_unit_range():
    img = np.zeros((4, 6, 3), np.uint8)
    img[..., 0] = 255  # blue
    x = to_input_tensor([img, img])
    assert tuple(x.shape) == (2, 3, 4, 6) and str(x.dtype) == "torch.float32"
    assert float(x[:, 2].min()) == 1.0 and float(x[:, 0].max()) == 0.0
    with pytest.raises(UnsupportedImageError):
        to_input_tensor([img, np.zeros((5, 6, 3), np.uint8)])


def test_decode_image_scaled__reports_full_upright_size():
    big = np.zeros((1024, 1536, 3), np.uint8)
    data = _jpeg(big)
    img, size = decode_image_scaled(data, (192, 128))
    assert img.shape == (128, 192, 3) and size == (1536, 1024)
    img, size = decode_image_scaled(data[:2] + _exif_app1(8) + data[2:], (192, 128))
    assert size == (1024, 1536) and img.shape[0] > img.shape[1]


SHARED_FRAMES = Path(__file__).resolve().parents[2].parent / "shared" / "data" / "frames"


@pytest.mark.skipif(not SHARED_FRAMES.is_dir(), reason="../shared/data/frames not available")
def test_decode_image__real_third_party_frames():
    files = sorted(SHARED_FRAMES.rglob("*.jpg")) + sorted(SHARED_FRAMES.rglob("*.png"))
    assert files
    for path in files[:60]:
        data = path.read_bytes()
        full = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED)
        _, w, h = image_size(data)
        assert (w, h) == (full.shape[1], full.shape[0]), path  # header parser agrees
        img, size = decode_image_scaled(data, (192, 128))
        assert size == (w, h) and img.ndim == 3 and img.shape[2] == 3, path
        _, _, cw, ch = crop_box_3x2(img.shape[1], img.shape[0])
        assert cw >= 192 and ch >= 128, path


@pytest.mark.parametrize("fmt", ["jpeg", "png"])
def test_decode_image__bytes_after_the_end_are_ignored_for_both_formats(fmt):
    """One rule for both codecs: what follows EOI / IEND (motion-photo video, maker data)
    is ignored, the image is decoded as without it."""
    rng = np.random.default_rng(5)
    img = rng.integers(0, 255, (64, 96, 3), dtype=np.uint8)
    data = _jpeg(img) if fmt == "jpeg" else _png(img)
    trailer = b"\x00\x00\x00\x18ftypmp42" + bytes(rng.integers(0, 256, 500, dtype=np.uint8))
    np.testing.assert_array_equal(decode_image(data + trailer), decode_image(data))


@pytest.mark.parametrize("fmt", ["jpeg", "png"])
def test_decode_image__cut_before_the_end_is_refused_for_both_formats(fmt):
    rng = np.random.default_rng(6)
    img = rng.integers(0, 255, (64, 96, 3), dtype=np.uint8)
    data = _jpeg(img) if fmt == "jpeg" else _png(img)
    end = data.rfind(b"\xff\xd9") if fmt == "jpeg" else data.rfind(b"IEND") - 4
    with pytest.raises(ImageDecodeError, match="truncated"):
        decode_image(data[:end])


def _textured(w: int = 320, h: int = 240, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return cv2.GaussianBlur(rng.integers(0, 255, (h, w, 3), dtype=np.uint8), (9, 9), 3)


def _patch_sof(data: bytes, w: int, h: int, marker: bytes = b"\xff\xc0") -> bytes:
    i = data.index(marker)
    return data[: i + 5] + struct.pack(">HH", h, w) + data[i + 9 :]


def test_decode_image__fill_bytes_before_the_frame_header_refused():
    # 9.9 MB of 0xFF fill: 5 s of decoding on the inference thread; now one fast refusal
    data = _jpeg(_textured())
    with pytest.raises(ImageDecodeError, match="bytes before its frame header"):
        decode_image(data[:2] + b"\xff" * 9_900_000 + data[2:])
    # fill within the limit is still an image (libjpeg skips it)
    assert decode_image(data[:2] + b"\xff" * 100_000 + data[2:]).shape == (240, 320, 3)


@pytest.mark.parametrize("where", ["before the scan", "after the scan"])
def test_decode_image__millions_of_empty_comments_refused(where):
    data = _jpeg(_textured())
    comments = b"\xff\xfe\x00\x02" * 2_400_000
    bad = data[:2] + comments + data[2:] if where == "before the scan" else (
        data[:-2] + comments + data[-2:]
    )  # fmt: skip
    with pytest.raises(ImageDecodeError, match="more than 1000 markers"):
        decode_image(bad)


def test_decode_image__restart_markers_do_not_count_as_markers():
    # a restart interval of one MCU: 300 RST markers in a 320x240 4:2:0 scan
    ok, buf = cv2.imencode(".jpg", _textured(), [cv2.IMWRITE_JPEG_RST_INTERVAL, 1])
    assert ok
    assert decode_image(buf.tobytes()).shape == (240, 320, 3)


def test_decode_image__progressive_memory_bound_by_pixels_and_sampling():
    # a 27 KB progressive JPEG declaring 10000x10000 took 286 MB to decode: refused by the
    # estimate (whole-image coefficient buffers), 413
    prog = cv2.imencode(".jpg", _textured(), [cv2.IMWRITE_JPEG_PROGRESSIVE, 1])[1].tobytes()
    with pytest.raises(ImageTooLargeError, match="progressive JPEG of 10000x10000"):
        decode_image(_patch_sof(prog, 10000, 10000, b"\xff\xc2"))
    # 8000x8000 costs 192 MB of coefficients in 4:4:4 (refused) but 96 MB in 4:2:0 (that
    # one is then refused for having far too little image data, not for its memory)
    params = [cv2.IMWRITE_JPEG_PROGRESSIVE, 1, cv2.IMWRITE_JPEG_SAMPLING_FACTOR]
    p444 = cv2.imencode(".jpg", _textured(), [*params, cv2.IMWRITE_JPEG_SAMPLING_FACTOR_444])
    p420 = cv2.imencode(".jpg", _textured(), [*params, cv2.IMWRITE_JPEG_SAMPLING_FACTOR_420])
    with pytest.raises(ImageTooLargeError, match="progressive"):
        decode_image(_patch_sof(p444[1].tobytes(), 8000, 8000, b"\xff\xc2"))
    with pytest.raises(ImageDecodeError, match="truncated"):
        decode_image(_patch_sof(p420[1].tobytes(), 8000, 8000, b"\xff\xc2"))
    # a baseline file of that size decodes row by row: no coefficient buffers to count
    with pytest.raises(ImageDecodeError, match="truncated"):
        decode_image(_patch_sof(_jpeg(_textured()), 8000, 8000))


@pytest.mark.parametrize("size_wh", [(640, 480), (336, 256), (3200, 2400)])
def test_decode_image__patched_size_with_too_little_data_is_truncated(size_wh):
    # libjpeg only warns ("premature end of data segment") and fills the rest grey; OpenCV
    # does not report the warning, so the frame used to be answered 200, accepted
    data = _patch_sof(_jpeg(_textured()), *size_wh)
    with pytest.raises(ImageDecodeError, match="truncated JPEG"):
        decode_image(data)


def test_decode_image__grey_and_black_images_are_not_truncated():
    # libjpeg's fill is exact grey 128; a uniform grey image is all of it, not cut
    for img in (np.full((240, 320, 3), 128, np.uint8), np.zeros((240, 320, 3), np.uint8)):
        assert decode_image(_jpeg(img)).shape == (240, 320, 3)
