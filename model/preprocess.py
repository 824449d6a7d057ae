"""Image decoding and model-input preparation.

``decode_image`` turns JPEG/PNG bytes into an upright ``HxWx3 uint8`` BGR array:

* the header (JPEG SOF, PNG IHDR) is parsed first, so absurd dimensions are refused with
  :class:`ImageTooLargeError` before any pixel memory is allocated;
* EXIF orientation is applied (``cv2.imdecode`` with ``IMREAD_COLOR*`` does it);
* JPEGs far larger than the model input are decoded at 1/2, 1/4 or 1/8 scale by libjpeg's
  DCT scaling (``cv2.IMREAD_REDUCED_COLOR_*``), never below what the 3:2 crop needs;
* grayscale, palette, 16-bit and RGBA images are converted to 8-bit BGR (alpha dropped);
* one rule for both formats: **the codec decides**. What OpenCV's libjpeg / libpng decode
  is used; what they refuse (a JPEG cut before its end-of-image marker, a PNG cut anywhere
  before IEND) is :class:`ImageDecodeError`. Bytes after the image's end (EOI, IEND) are
  ignored, as the codecs ignore them: phones append motion-photo video or maker data
  after a JPEG's EOI. No structural check of our own second-guesses the codec (one used
  to reject a PNG with bytes after IEND while it passed a cut JPEG with an EOI appended).
  The header walk follows the JPEG's marker structure to its end-of-image marker (below),
  so a JPEG cut anywhere before EOI is refused exactly, before it is decoded, as libjpeg
  would after decoding it. Limit of the rule: libjpeg decodes a scan that is cut and
  then followed by an EOI marker (it fills the rest grey and only warns, which neither
  OpenCV nor Pillow reports). Knowing exactly whether a scan holds all its blocks takes
  decoding its Huffman codes, which is the decode itself. Two checks of our own catch
  most of what that warning would have said (:func:`_check_complete`): a scan with fewer
  entropy-coded bytes than its blocks need at the least, and a decode whose last row of
  blocks is libjpeg's exact fill grey (128, 128, 128) under an image that is not; both
  are :class:`ImageDecodeError`. A cut inside the last row of blocks passes both;
* the JPEG marker stream is walked once, to EOI, in bounded time and memory
  (:func:`_jpeg_header`): at most ``MAX_JPEG_MARKERS`` markers in the file (restart
  markers aside) and ``MAX_JPEG_HEADER_BYTES`` before the frame header, else
  :class:`ImageDecodeError`; what the decode will allocate is estimated from the header
  (the output, plus for a progressive JPEG libjpeg's whole-image coefficient buffers, 2
  bytes per coefficient of every component at full resolution whatever the DCT scaling,
  so 4:4:4 costs twice 4:2:0) and refused over ``MAX_DECODE_BYTES`` with
  :class:`ImageTooLargeError`.

``prepare`` then centre-crops to 3:2 and resizes with ``model.geometry.crop_resize`` and
returns the homography from original to input pixels.
"""

from __future__ import annotations

import math
import re
import struct
from dataclasses import dataclass

import cv2
import numpy as np
import torch

from model.config import ModelConfig
from model.errors import ImageDecodeError, ImageTooLargeError, UnsupportedImageError
from model.geometry import crop_box_3x2, crop_resize

# What one request may decode to: a PNG (no reduced decode) or a JPEG after DCT scaling.
# Far above what the model needs (it sees 384x256 at most) and small enough that a 10 MB
# highly compressible PNG cannot make a worker allocate gigabytes.
MAX_DECODED_PIXELS = 40_000_000
MAX_PIXELS = 100_000_000  # 100 MP: above every phone camera in use, 1/9 of 30000^2
MAX_SIDE_PX = 30_000
MIN_SIDE_PX = 16  # a 16 px side is already upscaled >= 8x into the paper's input
# The JPEG marker stream: a phone photo has a few dozen markers and its metadata (EXIF,
# XMP with an extended part, ICC, MPF) stays under a few hundred KiB before the frame
# header; a file padded with millions of fill bytes or empty comments costs seconds of
# libjpeg's time (and used to cost more of ours) for nothing.
MAX_JPEG_MARKERS = 1000
MAX_JPEG_HEADER_BYTES = 4 * 1024 * 1024
# Memory one decode may allocate: a progressive 24 MP 4:4:4 photo (about 150 MB of
# coefficients) fits; a 27 KB progressive file declaring 10000x10000 (300 MB) does not.
MAX_DECODE_BYTES = 192 * 1024 * 1024
# An image file larger than this is refused before it is read (a batch frame; the HTTP
# body limit is lower): above any camera's JPEG, room for a 24 MP PNG.
MAX_IMAGE_FILE_BYTES = 64 * 1024 * 1024

_JPEG_MAGIC = b"\xff\xd8\xff"
_PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
# SOF markers carry the frame size; C4 (DHT), C8 (JPG) and CC (DAC) share the range.
_SOF_MARKERS = {0xC0, 0xC1, 0xC2, 0xC3, 0xC5, 0xC6, 0xC7, 0xC9, 0xCA, 0xCB, 0xCD, 0xCE, 0xCF}
_PROGRESSIVE = {0xC2, 0xC6, 0xCA, 0xCE}
_HUFFMAN = {0xC0, 0xC1, 0xC2, 0xC3, 0xC5, 0xC6, 0xC7}  # the others are arithmetic-coded
_NOT_FILL = re.compile(rb"[^\xff]")
# a marker inside or after the entropy-coded data: 0xFF then neither a stuffed 0x00, a
# fill byte nor a restart marker (RSTn, which a restart interval repeats legitimately)
_SCAN_MARKER = re.compile(rb"\xff[\x01-\xcf\xd8-\xfe]")
_REDUCED = {1: cv2.IMREAD_COLOR, 2: cv2.IMREAD_REDUCED_COLOR_2, 4: cv2.IMREAD_REDUCED_COLOR_4,
            8: cv2.IMREAD_REDUCED_COLOR_8}  # fmt: skip


def _exif_orientation(segment: bytes) -> int:
    """EXIF Orientation (1..8) from an APP1 body (after the length field); 1 if absent."""
    if not segment.startswith(b"Exif\x00\x00") or len(segment) < 14:
        return 1
    tiff = segment[6:]
    order = {b"II": "<", b"MM": ">"}.get(tiff[:2])
    if order is None:
        return 1
    try:
        (ifd,) = struct.unpack(order + "I", tiff[4:8])
        (count,) = struct.unpack(order + "H", tiff[ifd : ifd + 2])
        for k in range(count):
            entry = tiff[ifd + 2 + 12 * k : ifd + 14 + 12 * k]
            tag, typ = struct.unpack(order + "HH", entry[:4])
            if tag == 0x0112 and typ == 3:
                (value,) = struct.unpack(order + "H", entry[8:10])
                return value if 1 <= value <= 8 else 1
    except struct.error:
        return 1
    return 1


@dataclass(frozen=True, slots=True)
class _JpegHeader:
    """What the marker stream says before the image data. ``sampling``: ``(h, v)`` factors
    per component; ``scan_bytes``: bytes from the first scan to the end-of-image marker."""

    width: int
    height: int
    orientation: int
    marker: int  # the SOF marker: progressive / Huffman
    sampling: tuple[tuple[int, int], ...]
    scan_bytes: int

    def blocks(self) -> int:
        """8x8 blocks of all components at full resolution."""
        hmax = max(h for h, _ in self.sampling)
        vmax = max(v for _, v in self.sampling)
        return sum(
            math.ceil(math.ceil(self.width * h / hmax) / 8)
            * math.ceil(math.ceil(self.height * v / vmax) / 8)
            for h, v in self.sampling
        )

    def decode_bytes(self, factor: int) -> int:
        """Memory the decode at scale ``1/factor`` allocates: the BGR output, and for a
        progressive JPEG the coefficient buffers (64 x 2 bytes a block)."""
        out = math.ceil(self.width / factor) * math.ceil(self.height / factor) * 3
        return out + (128 * self.blocks() if self.marker in _PROGRESSIVE else 0)


def _jpeg_header(data: bytes) -> _JpegHeader:
    """Walk the JPEG marker stream once, in bounded time (see the module docstring)."""
    pos = 2
    size: tuple[int, int] | None = None
    sof = 0
    sampling: tuple[tuple[int, int], ...] = ()
    orientation = 1
    markers = 0
    n = len(data)
    while pos + 4 <= n:
        if size is None and pos > MAX_JPEG_HEADER_BYTES:
            raise ImageDecodeError(
                f"JPEG has more than {MAX_JPEG_HEADER_BYTES} bytes before its frame header"
            )
        if data[pos] != 0xFF:
            raise ImageDecodeError(f"corrupt JPEG: bad marker at byte {pos}")
        marker = data[pos + 1]
        if marker == 0xFF:  # fill bytes: skip the run at C speed
            m = _NOT_FILL.search(data, pos + 1)
            pos = (m.start() if m else n) - 1
            continue
        markers += 1
        if markers > MAX_JPEG_MARKERS:
            raise ImageDecodeError(f"JPEG has more than {MAX_JPEG_MARKERS} markers")
        if marker in (0xD8, 0x01) or 0xD0 <= marker <= 0xD7:  # no length field
            pos += 2
            continue
        (length,) = struct.unpack(">H", data[pos + 2 : pos + 4])
        if length < 2:
            raise ImageDecodeError(f"corrupt JPEG: bad segment length at byte {pos}")
        if marker in _SOF_MARKERS:
            if pos + 10 > n:
                break
            height, width, count = struct.unpack(">HHB", data[pos + 5 : pos + 10])
            comps = data[pos + 10 : pos + 10 + 3 * count]
            sampling = tuple((b >> 4, b & 15) for b in comps[1::3])
            if len(sampling) != count or count == 0 or min(min(hv) for hv in sampling) < 1:
                raise ImageDecodeError("corrupt JPEG: bad frame header")
            size, sof = (width, height), marker
        if marker == 0xE1 and orientation == 1:
            orientation = _exif_orientation(data[pos + 4 : pos + 2 + length])
        if marker == 0xDA:  # start of scan: entropy-coded data follows
            if size is None:
                raise ImageDecodeError("corrupt JPEG: scan before frame header")
            end = _scan_end(data, pos + 2 + length, MAX_JPEG_MARKERS - markers)
            return _JpegHeader(size[0], size[1], orientation, sof, sampling, end - pos)
        if marker == 0xD9:
            break
        pos += 2 + length
    raise ImageDecodeError("truncated JPEG: header ends before the image data")


def _scan_end(data: bytes, start: int, markers_left: int) -> int:
    """Offset of the end-of-image marker, reached through the marker structure from the
    first scan's entropy-coded data at ``start``: each run of entropy-coded data ends at
    the next marker that is no stuffed 0x00, fill byte or restart marker (found at C
    speed), and each segment after it (the tables, comments and further scans of a
    progressive file) is skipped by its length. :class:`ImageDecodeError` where the data
    ends first (a cut file; libjpeg refuses it too, after decoding it) or past
    ``markers_left`` more markers."""
    n = len(data)
    pos = start
    for _ in range(markers_left + 1):
        m = _SCAN_MARKER.search(data, pos)
        if m is None:
            break
        pos = m.start()
        marker = data[pos + 1]
        if marker == 0xD9:
            return pos
        if marker in (0xD8, 0x01):  # no length field (libjpeg refuses a second SOI)
            pos += 2
            continue
        if pos + 4 > n:
            break
        (length,) = struct.unpack(">H", data[pos + 2 : pos + 4])
        if length < 2:
            raise ImageDecodeError(f"corrupt JPEG: bad segment length at byte {pos}")
        pos += 2 + length  # a scan's entropy-coded data follows its header
    else:
        raise ImageDecodeError(f"JPEG has more than {MAX_JPEG_MARKERS} markers")
    raise ImageDecodeError("truncated JPEG: the data ends before its end-of-image marker")


# EXIF orientation -> the edge of the upright image that holds the file's last pixel row
_LAST_ROW_EDGE = {1: "bottom", 2: "bottom", 3: "top", 4: "top", 5: "right", 6: "left",
                  7: "left", 8: "right"}  # fmt: skip


def _check_complete(header: _JpegHeader, img: np.ndarray, factor: int) -> None:
    """:class:`ImageDecodeError` where libjpeg ran out of data and filled the rest.

    A Huffman-coded block takes at least 2 bits in a sequential scan (a DC code and an AC
    code, each at least 1 bit) and 1 bit in a progressive file's first DC scan, so fewer
    bytes than that cannot hold the declared size. A short scan that is not that short
    shows in the decode: libjpeg fills the blocks it has no data for with zero
    coefficients, exact (128, 128, 128), from the first missing one to the end, so the
    last row of blocks is all of it; an image that is not all of it was cut.
    """
    if header.marker in _HUFFMAN:
        bits = 1 if header.marker in _PROGRESSIVE else 2
        if header.blocks() * bits > 8 * header.scan_bytes:
            raise ImageDecodeError(
                f"truncated JPEG: {header.scan_bytes} bytes of image data cannot hold "
                f"{header.width}x{header.height} px (cut, or a patched size)"
            )
    # the file's last row of blocks, where EXIF orientation put it, and its first row
    t = max(1, 8 // factor)
    edges = {"bottom": img[-t:], "top": img[:t], "left": img[:, :t], "right": img[:, -t:]}
    last = _LAST_ROW_EDGE.get(header.orientation, "bottom")
    first = {"bottom": "top", "top": "bottom", "left": "right", "right": "left"}[last]
    if np.all(edges[last] == 128) and not np.all(edges[first] == 128):
        raise ImageDecodeError(
            "truncated JPEG: the image data ends early and the decoder filled the rest grey "
            "(cut, or a patched size)"
        )


def _png_header(data: bytes) -> tuple[int, int]:
    if len(data) < 33 or data[12:16] != b"IHDR":
        raise ImageDecodeError("truncated or corrupt PNG: no IHDR header")
    width, height = struct.unpack(">II", data[16:24])
    return width, height


def image_size(data: bytes) -> tuple[str, int, int]:
    """``(format, width, height)`` from the header alone (stored size, before EXIF)."""
    if data.startswith(_JPEG_MAGIC):
        header = _jpeg_header(data)
        return "jpeg", header.width, header.height
    if data.startswith(_PNG_MAGIC):
        w, h = _png_header(data)
        return "png", w, h
    raise ImageDecodeError("not a JPEG or PNG image")


def _reduction(width: int, height: int, min_size_wh: tuple[int, int]) -> int:
    """Largest libjpeg scale 1/f whose 3:2 crop still covers ``min_size_wh``.

    ``width``/``height`` are the displayed (post-EXIF-rotation) size.
    """
    tw, th = min_size_wh
    for f in (8, 4, 2):
        _, _, cw, ch = crop_box_3x2(-(-width // f), -(-height // f))  # libjpeg rounds up
        if cw >= tw and ch >= th:
            return f
    return 1


def decode_image(data: bytes, min_size_wh: tuple[int, int] = (384, 256)) -> np.ndarray:
    """Decode JPEG/PNG bytes to an upright ``HxWx3 uint8`` BGR image.

    A large JPEG comes back at 1/2, 1/4 or 1/8 scale (see :func:`decode_image_scaled`
    for the size of the full-resolution image, to report results in its pixels).

    Args:
        data: the file's bytes.
        min_size_wh: the smallest image (after the 3:2 crop) a reduced-scale JPEG decode
            may produce; the model input size (default the paper's 384x256).

    Raises:
        ImageDecodeError: empty, truncated, corrupt or not JPEG/PNG.
        ImageTooLargeError: header announces more than ``MAX_PIXELS`` or ``MAX_SIDE_PX``.
        UnsupportedImageError: a side shorter than ``MIN_SIDE_PX`` (e.g. a 1x1 image).
    """
    return decode_image_scaled(data, min_size_wh)[0]


def decode_image_scaled(
    data: bytes, min_size_wh: tuple[int, int] = (384, 256)
) -> tuple[np.ndarray, tuple[int, int]]:
    """Like :func:`decode_image`, also returning the full-resolution upright size ``(W, H)``.

    The decoded image may be smaller than ``(W, H)`` (reduced-scale JPEG decode); pass
    ``(W, H)`` as ``original_size_wh`` to ``EgoLanePredictor.predict`` to get the vanishing
    point and horizon in full-resolution pixels.
    """
    if not isinstance(data, bytes | bytearray | memoryview):
        raise ImageDecodeError(f"image data must be bytes, got {type(data).__name__}")
    data = bytes(data)
    if not data:
        raise ImageDecodeError("empty image data")
    header: _JpegHeader | None = None
    if data.startswith(_JPEG_MAGIC):
        header = _jpeg_header(data)  # once: it walks the whole marker stream
        fmt, width, height = "jpeg", header.width, header.height
    else:
        fmt, width, height = image_size(data)
    if width == 0 or height == 0:
        raise ImageDecodeError(f"corrupt {fmt.upper()}: zero size {width}x{height}")
    if width > MAX_SIDE_PX or height > MAX_SIDE_PX or width * height > MAX_PIXELS:
        raise ImageTooLargeError(
            f"image of {width}x{height} px exceeds the limit "
            f"({MAX_PIXELS // 1_000_000} MP, {MAX_SIDE_PX} px a side)"
        )
    if min(width, height) < MIN_SIDE_PX:
        raise UnsupportedImageError(
            f"image of {width}x{height} px is too small (each side needs >= {MIN_SIDE_PX} px)"
        )
    factor = 1
    shown_wh = (width, height)
    if header is not None:
        orientation = header.orientation
        shown_wh = (height, width) if orientation >= 5 else (width, height)  # 5..8 transpose
        factor = _reduction(*shown_wh, min_size_wh)
    if width * height / factor**2 > MAX_DECODED_PIXELS:
        raise ImageTooLargeError(
            f"{fmt.upper()} of {width}x{height} px would decode to more than "
            f"{MAX_DECODED_PIXELS // 1_000_000} MP"
        )
    if header is not None and header.decode_bytes(factor) > MAX_DECODE_BYTES:
        kind = "progressive " if header.marker in _PROGRESSIVE else ""
        raise ImageTooLargeError(
            f"{kind}JPEG of {width}x{height} px would take {header.decode_bytes(factor)} bytes "
            f"to decode, over the limit of {MAX_DECODE_BYTES}"
        )
    try:
        img = cv2.imdecode(np.frombuffer(data, np.uint8), _REDUCED[factor])
    except cv2.error as e:
        raise ImageDecodeError(f"could not decode {fmt.upper()}: {e.msg.strip()}") from e
    if img is None or img.size == 0:
        raise ImageDecodeError(f"could not decode {fmt.upper()} data: corrupt or truncated file")
    if img.dtype != np.uint8:
        img = (img / 257).astype(np.uint8) if img.dtype == np.uint16 else img.astype(np.uint8)
    if img.ndim == 2:
        img = cv2.cvtColor(img, cv2.COLOR_GRAY2BGR)
    elif img.shape[2] == 4:
        img = cv2.cvtColor(img, cv2.COLOR_BGRA2BGR)
    if header is not None:
        _check_complete(header, img, factor)
    if factor == 1:  # PNGs with an eXIf rotation, or a JPEG tag the header walk missed
        shown_wh = (int(img.shape[1]), int(img.shape[0]))
    return np.ascontiguousarray(img), shown_wh


def _check_bgr(img: np.ndarray) -> None:
    if not isinstance(img, np.ndarray) or img.ndim != 3 or img.shape[2] != 3:
        shape = getattr(img, "shape", None)
        raise UnsupportedImageError(f"expected an HxWx3 BGR image, got shape {shape}")
    if img.dtype != np.uint8:
        raise UnsupportedImageError(f"expected a uint8 image, got {img.dtype}")
    if min(img.shape[:2]) < 1:
        raise UnsupportedImageError(f"empty image of shape {img.shape}")


def prepare(image_bgr: np.ndarray, cfg: ModelConfig) -> tuple[np.ndarray, np.ndarray]:
    """3:2 centre crop + resize to the model input.

    Returns ``(input_bgr (input_height, input_width, 3) uint8, H)`` with ``H`` the 3x3
    homography from original pixels to input pixels (``p_in = H p_orig``).
    """
    _check_bgr(image_bgr)
    return crop_resize(image_bgr, cfg.input_width, cfg.input_height)


def to_input_array(images_bgr: list[np.ndarray]) -> np.ndarray:
    """Stack input-size BGR uint8 images into RGB float32 ``(B, 3, H, W)`` in [0, 1].

    numpy only: the ONNX Runtime path never enters torch (whose OpenMP thread teams are
    per calling thread, see ``service/inference.py``). Same values as torch's
    ``x.float() / 255`` (IEEE float32 division).
    """
    if len(images_bgr) == 0:
        raise ValueError("to_input_array needs at least one image")
    for img in images_bgr:
        _check_bgr(img)
    shapes = {img.shape for img in images_bgr}
    if len(shapes) != 1:
        raise UnsupportedImageError(f"images differ in size: {sorted(shapes)}")
    batch = np.stack(images_bgr)[..., ::-1].transpose(0, 3, 1, 2)  # (B, 3, H, W) RGB
    return np.divide(batch, np.float32(255.0), dtype=np.float32)


def to_input_tensor(images_bgr: list[np.ndarray]) -> torch.Tensor:
    """:func:`to_input_array` as a torch tensor (training and evaluation)."""
    if len(images_bgr) == 0:
        raise ValueError("to_input_tensor needs at least one image")
    return torch.from_numpy(to_input_array(images_bgr))
