"""Lighting and sensor effects, applied vectorised to the whole frame.

:class:`Photometric` is a plain description (sampled by :func:`sample_photometric`);
the renderer uses ``sun_dir`` for face shading and the rest in :func:`apply_sensor`.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import cv2
import numpy as np


@dataclass(frozen=True, slots=True)
class Photometric:
    """Scene lighting and camera effects.

    ``sun_azimuth_deg`` clockwise from the scene's ``+y`` axis, ``sun_elevation_deg``
    above the ground plane. ``exposure`` multiplies linear brightness; ``color_cast_bgr``
    multiplies channels; ``noise_sigma`` in 8-bit levels; ``motion_blur_px`` and
    ``defocus_px`` are kernel sizes in output pixels (0: none); ``jpeg_quality`` 0 skips
    the JPEG round trip; ``wet`` in [0, 1] adds a sky sheen near the horizon on the road;
    ``glare`` in [0, 1] adds a veil around the sun; ``haze_m`` is the visibility distance.
    """

    condition: str = "day"
    sun_azimuth_deg: float = 135.0
    sun_elevation_deg: float = 40.0
    exposure: float = 1.0
    contrast: float = 1.0
    color_cast_bgr: tuple[float, float, float] = (1.0, 1.0, 1.0)
    noise_sigma: float = 2.0
    motion_blur_px: int = 0
    defocus_px: float = 0.0
    jpeg_quality: int = 0
    wet: float = 0.0
    glare: float = 0.0
    haze_m: float = 600.0
    vignette: float = 0.2

    @property
    def sun_dir(self) -> np.ndarray:
        """Unit vector (3,) towards the sun in the scene frame."""
        az, el = math.radians(self.sun_azimuth_deg), math.radians(self.sun_elevation_deg)
        return np.array([math.sin(az) * math.cos(el), math.cos(az) * math.cos(el), math.sin(el)])

    @property
    def ambient(self) -> float:
        return {"day": 0.55, "overcast": 0.8, "dusk": 0.6, "night": 0.7}[self.condition]

    @property
    def sun_strength(self) -> float:
        return {"day": 0.5, "overcast": 0.12, "dusk": 0.35, "night": 0.0}[self.condition]


def sample_photometric(
    rng: np.random.Generator, *, night_share: float = 0.1, blur_share: float = 0.2
) -> Photometric:
    """Draw lighting and sensor effects (shares are of frames)."""
    u = rng.random()
    if u < night_share:
        cond = "night"
    elif u < night_share + 0.12:
        cond = "dusk"
    elif u < night_share + 0.4:
        cond = "overcast"
    else:
        cond = "day"
    elev = {
        "day": rng.uniform(15, 70),
        "overcast": 45.0,
        "dusk": rng.uniform(2, 12),
        "night": -20.0,
    }[cond]
    cast = np.clip(1.0 + rng.normal(0, 0.06, 3), 0.8, 1.2)
    if cond == "dusk":
        cast = cast * np.array([0.8, 0.92, 1.12])
    blur = rng.random() < blur_share
    return Photometric(
        condition=cond,
        sun_azimuth_deg=float(rng.uniform(0, 360)),
        sun_elevation_deg=float(elev),
        exposure=float(np.exp(rng.normal(0, 0.18))),
        contrast=float(rng.uniform(0.8, 1.15)),
        color_cast_bgr=tuple(float(c) for c in cast),
        noise_sigma=float(rng.uniform(0.5, 6.0)),
        motion_blur_px=int(rng.integers(3, 9)) if blur and rng.random() < 0.5 else 0,
        defocus_px=float(rng.uniform(0.6, 1.8)) if blur and rng.random() < 0.6 else 0.0,
        jpeg_quality=int(rng.integers(35, 95)) if rng.random() < 0.35 else 0,
        wet=float(rng.uniform(0.3, 1.0)) if rng.random() < 0.15 else 0.0,
        glare=float(rng.uniform(0.2, 0.8)) if rng.random() < 0.2 else 0.0,
        haze_m=float(rng.uniform(250, 1500))
        if cond != "overcast"
        else float(rng.uniform(150, 500)),
        vignette=float(rng.uniform(0.05, 0.4)) if rng.random() < 0.4 else 0.0,
    )


def apply_sensor(
    img: np.ndarray,
    ph: Photometric,
    rng: np.random.Generator,
    *,
    light_field: np.ndarray | None = None,
    sun_px: tuple[float, float] | None = None,
) -> np.ndarray:
    """Night falloff, glare, tone, colour cast, vignette, blur, noise, JPEG (HxWx3 uint8).

    ``light_field`` (H, W) multiplies brightness (headlight falloff at night). ``sun_px`` is the sun's image position.
    """
    h, w = img.shape[:2]
    gain = np.float32(ph.exposure) * np.asarray(ph.color_cast_bgr, dtype=np.float32)
    if ph.condition == "night":
        gain = gain * np.float32(0.8)
    elif ph.condition == "dusk":
        gain = gain * np.float32(0.75)
    # tone: out = ((f - 110) * contrast + 110) * gain, one affine map per channel
    c = np.float32(ph.contrast)
    M = np.zeros((3, 4), np.float32)
    M[[0, 1, 2], [0, 1, 2]] = c * gain
    M[:, 3] = 110.0 * (1 - c) * gain
    field = None
    if light_field is not None:
        field = light_field.astype(np.float32)
    if ph.vignette > 0:
        vig = 1.0 - np.float32(ph.vignette * 0.5) * _radius2(w, h)
        field = vig if field is None else field * vig
    needs_float = (
        field is not None
        or (ph.glare > 0 and sun_px is not None)
        or ph.defocus_px > 0
        or ph.motion_blur_px > 1
    )
    if not needs_float:
        # common case, all in uint8 with saturation: tone map, then signed noise
        out = cv2.transform(img, M)
        if ph.noise_sigma > 0:
            pos, neg = _noise_u8(_noise_level(ph.noise_sigma))
            y0 = int(rng.integers(0, pos.shape[0] - h + 1)) if pos.shape[0] > h else 0
            x0 = int(rng.integers(0, pos.shape[1] - w + 1)) if pos.shape[1] > w else 0
            pw, nw = pos[y0 : y0 + h, x0 : x0 + w], neg[y0 : y0 + h, x0 : x0 + w]
            if pw.shape[:2] == (h, w):
                cv2.add(out, pw, dst=out)
                cv2.subtract(out, nw, dst=out)
        return _jpeg(out, ph.jpeg_quality)
    f = cv2.transform(img.astype(np.float32), M)
    if field is not None:
        f *= cv2.merge((field, field, field))
    if ph.glare > 0 and sun_px is not None:
        lw, lh = max(2, w // 8), max(2, h // 8)
        yy = (np.arange(lh, dtype=np.float32)[:, None] + 0.5) * np.float32(h / lh) - np.float32(
            sun_px[1]
        )
        xx = (np.arange(lw, dtype=np.float32)[None, :] + 0.5) * np.float32(w / lw) - np.float32(
            sun_px[0]
        )
        r2 = (xx * xx + yy * yy) / np.float32((0.35 * max(h, w)) ** 2)
        g = cv2.resize(
            np.float32(255.0 * ph.glare) / (1.0 + 4.0 * r2), (w, h), interpolation=cv2.INTER_LINEAR
        )
        f += g[..., None]
    if ph.defocus_px > 0:
        f = cv2.GaussianBlur(f, (0, 0), ph.defocus_px)
    if ph.motion_blur_px > 1:
        k = np.zeros((ph.motion_blur_px, ph.motion_blur_px), np.float32)
        if rng.random() < 0.5:
            k[ph.motion_blur_px // 2, :] = 1.0
        else:
            np.fill_diagonal(k, 1.0)
        f = cv2.filter2D(f, -1, k / k.sum())
    if ph.noise_sigma > 0:
        # a random window of a fixed noise bank: per-pixel Gaussian noise without drawing
        # h*w normals every frame; the same value on all channels (luma noise). Added and
        # saturated to uint8 in one pass.
        nz = noise_window(rng, w, h)
        out = cv2.addWeighted(f, 1.0, nz, float(ph.noise_sigma), 0.0, dtype=cv2.CV_8U)
    else:
        out = np.clip(f, 0, 255, out=f).astype(np.uint8)
    return _jpeg(out, ph.jpeg_quality)


def _jpeg(out: np.ndarray, quality: int) -> np.ndarray:
    if quality > 0:
        ok, buf = cv2.imencode(".jpg", out, [cv2.IMWRITE_JPEG_QUALITY, int(quality)])
        if ok:
            return cv2.imdecode(buf, cv2.IMREAD_COLOR)
    return out


_NOISE_LEVELS = (1.0, 2.0, 3.0, 4.5, 6.0)


def _noise_level(sigma: float) -> float:
    return min(_NOISE_LEVELS, key=lambda v: abs(v - sigma))


@functools.lru_cache(maxsize=len(_NOISE_LEVELS))
def _noise_u8(sigma: float) -> tuple[np.ndarray, np.ndarray]:
    """Positive and negative parts (uint8, 512x512x3) of a Gaussian noise bank."""
    g = (
        np.random.default_rng(int(sigma * 1000)).standard_normal((512, 512, 1), dtype=np.float32)
        * sigma
    )
    g = np.repeat(np.round(g), 3, axis=2)
    pos = np.clip(g, 0, 255).astype(np.uint8)
    neg = np.clip(-g, 0, 255).astype(np.uint8)
    pos.setflags(write=False)
    neg.setflags(write=False)
    return pos, neg


@functools.lru_cache(maxsize=1)
def _noise_bank3() -> np.ndarray:
    """Unit Gaussian noise (1024, 1024, 3) float32, equal on the three channels."""
    g = np.random.default_rng(20240601).standard_normal((1024, 1024, 1), dtype=np.float32)
    out = np.ascontiguousarray(np.repeat(g, 3, axis=2))
    out.setflags(write=False)
    return out


def noise_window(rng: np.random.Generator, w: int, h: int) -> np.ndarray:
    """Unit Gaussian noise (h, w, 3) float32, equal on the channels: a random window of a
    fixed bank (no h*w normals drawn per frame), fresh normals for frames larger than it."""
    bank = _noise_bank3()
    if bank.shape[0] < h or bank.shape[1] < w:
        return np.repeat(rng.standard_normal((h, w, 1), dtype=np.float32), 3, axis=2)
    y0 = int(rng.integers(0, bank.shape[0] - h + 1))
    x0 = int(rng.integers(0, bank.shape[1] - w + 1))
    return bank[y0 : y0 + h, x0 : x0 + w]


@functools.lru_cache(maxsize=16)
def _radius2(w: int, h: int) -> np.ndarray:
    yy = np.linspace(-1, 1, h, dtype=np.float32)[:, None]
    xx = np.linspace(-1, 1, w, dtype=np.float32)[None, :]
    out = xx * xx + yy * yy
    out.setflags(write=False)
    return out


def smooth_noise(
    rng: np.random.Generator, size_wh: tuple[int, int], cells: tuple[int, int]
) -> np.ndarray:
    """Low-frequency noise (H, W) float32 in about [-1, 1] (clouds, asphalt blotches)."""
    small = rng.standard_normal((cells[1], cells[0])).astype(np.float32)
    return cv2.resize(small, size_wh, interpolation=cv2.INTER_CUBIC)
