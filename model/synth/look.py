"""Looks: the appearance of a scene, drawn independently of its geometry and camera.

A :class:`Look` says how a scene is painted (road surface, markings, road edges,
surroundings, light, sensor); the split recipe (``model.synth.splits``) says what the
scene is (lane counts, road type, traffic) and where the camera is. Any split can be
rendered in any look, and looks come in named families so that one family can be held
out of training and used as an unseen-look test:

``classic``
    the renderer's original appearance, with the palettes of the split's recipe;
``plain``
    flat colours and almost nothing else: flat road, plain sky, flat fields, clean paint,
    mild light and a clean sensor. **Held out of training** (:data:`HELD_OUT_LOOK`), so it
    measures whether a model counts lanes or memorised our textures;
``photo``
    towards camera photographs: grainy or concrete road, patches and tyre tracks, wet
    sheen, worn or low-contrast paint of several countries, kerbs, barriers, guard rails
    and walls, night with glare, tunnels, heavy sensor effects and windscreen dirt;
``wild``
    domain randomisation: any road colour from near-black to light grey, any paint colour
    and contrast, random distractor shapes of any colour, extreme light and sensor.

``sample_look(family, rng, recipe)`` draws one; ``family=None`` mixes
:data:`TRAIN_LOOKS` (every family but the held-out one).
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from model.synth.photometric import Photometric, sample_photometric
from model.synth.scene import SynthError

LOOK_FAMILIES: tuple[str, ...] = ("classic", "plain", "photo", "wild")
HELD_OUT_LOOK = "plain"
"""The family never used in training: the unseen-look column of Table I."""
TRAIN_LOOKS: tuple[str, ...] = tuple(f for f in LOOK_FAMILIES if f != HELD_OUT_LOOK)

SURFACES = ("flat", "blotchy", "grain", "concrete")
ROADSIDES = ("env", "curb", "grass", "gravel", "barrier", "guardrail", "wall", "bare")
"""``env``: as the split's scene type has it (urban kerbs and sidewalks, suburban verges,
rural gravel); ``bare``: the road surface runs into flat ground with nothing painted."""
SURROUNDINGS = ("env", "none", "distractors")
"""``env``: buildings, trees and poles of the split's scene type; ``none``: flat fields and
sky only; ``distractors``: random boxes and discs of any colour instead of buildings."""

# lane-line dash and gap lengths (m) of several countries' rules
DASH_PATTERNS_M: dict[str, tuple[float, float]] = {
    "de-motorway": (6.0, 12.0),
    "de-urban": (3.0, 6.0),
    "us": (3.05, 9.15),
    "uk": (2.0, 7.0),
    "fr": (3.0, 10.0),
    "nl": (3.0, 9.0),
    "jp": (5.0, 5.0),
    "cn": (6.0, 9.0),
    "au": (3.0, 9.0),
    "short": (1.0, 2.0),
}


@dataclass(frozen=True, slots=True)
class Look:
    """Appearance of one scene (colours BGR uint8 tuples, lengths in metres).

    Surface: ``surface`` (one of :data:`SURFACES`), ``asphalt_bgr``, ``texture`` (strength
    of low-frequency blotches), ``grain`` (high-frequency grain, 8-bit levels), ``slab_m``
    (concrete slab length; joints drawn across the road), ``patches`` (repair patches),
    ``tyre_tracks`` (darkening of the wheel paths, 0 none), ``wet`` in [0, 1].
    Markings: ``line_color``/``centre_color`` names of ``scene.COLORS_BGR``,
    ``line_width_m``, ``edge_width_m``, ``dash_m``/``gap_m``, ``wear`` in [0, 1] (faded and
    missing pieces), ``contrast`` in (0, 1] (paint blended towards the asphalt),
    ``edge_line`` (the carriageway edge is painted), ``centre_kinds`` to choose from.
    Edges and surroundings: ``roadside`` (:data:`ROADSIDES`), ``surroundings``
    (:data:`SURROUNDINGS`), ``ground_bgr``, ``sky_bgr`` (horizon, zenith), ``clouds``,
    ``building_palette``, ``distractors`` (how many). Light and sensor: ``photometric``,
    ``tunnel`` (walls, a ceiling and lamps), ``dirt`` and ``reflection`` on the windscreen.
    """

    family: str
    surface: str = "blotchy"
    asphalt_bgr: tuple[int, int, int] = (88, 88, 90)
    texture: float = 0.05
    grain: float = 0.0
    slab_m: float = 0.0
    patches: int = 0
    tyre_tracks: float = 0.0
    wet: float = 0.0
    line_color: str = "white"
    centre_color: str = "yellow"
    line_width_m: float = 0.15
    edge_width_m: float = 0.2
    dash_m: float = 3.0
    gap_m: float = 5.0
    wear: float = 0.0
    contrast: float = 1.0
    edge_line: bool = True
    centre_kinds: tuple[str, ...] = ("double_solid", "solid", "dashed")
    roadside: str = "env"
    surroundings: str = "env"
    ground_bgr: tuple[int, int, int] = (80, 120, 95)
    sky_bgr: tuple[tuple[int, int, int], tuple[int, int, int]] = (
        (235, 222, 205),
        (205, 150, 95),
    )
    clouds: bool = True
    building_palette: tuple[tuple[int, int, int], ...] = ((160, 165, 170),)
    distractors: int = 0
    photometric: Photometric = Photometric()
    tunnel: bool = False
    dirt: float = 0.0
    reflection: float = 0.0

    def __post_init__(self) -> None:
        if self.family not in LOOK_FAMILIES:
            raise SynthError(f"unknown look {self.family!r}; expected one of {LOOK_FAMILIES}")
        if self.surface not in SURFACES:
            raise SynthError(f"unknown surface {self.surface!r}; expected one of {SURFACES}")
        if self.roadside not in ROADSIDES:
            raise SynthError(f"unknown roadside {self.roadside!r}; expected one of {ROADSIDES}")
        if self.surroundings not in SURROUNDINGS:
            raise SynthError(f"unknown surroundings {self.surroundings!r}")


def check_look(family: str | None) -> str | None:
    """``family`` if it is a look family or None (mixed); a clear error otherwise."""
    if family is not None and family not in LOOK_FAMILIES:
        raise SynthError(f"unknown look {family!r}; expected one of {', '.join(LOOK_FAMILIES)}")
    return family


def _pick(rng: np.random.Generator, seq):
    return seq[int(rng.integers(0, len(seq)))]


def _grey(rng: np.random.Generator, lo: int, hi: int, tint: int = 4) -> tuple[int, int, int]:
    g = float(rng.uniform(lo, hi))
    return tuple(int(min(max(g + rng.uniform(-tint, tint), 0), 255)) for _ in range(3))


def _any_color(rng: np.random.Generator) -> tuple[int, int, int]:
    return tuple(int(v) for v in rng.integers(0, 256, 3))


def _dash(rng: np.random.Generator) -> tuple[float, float]:
    d, g = _pick(rng, list(DASH_PATTERNS_M.values()))
    s = float(rng.uniform(0.9, 1.1))
    return d * s, g * s


def sample_look(family: str | None, rng: np.random.Generator, recipe) -> Look:
    """Draw a look of ``family`` (None: one of :data:`TRAIN_LOOKS`, uniformly).

    ``recipe`` is the split's :class:`~model.synth.generator.SceneRecipe`: the ``classic``
    family takes its palettes, wear and dash options from it; other families use it only
    for the share of night frames (``night_share`` passed through ``recipe`` is not
    needed: lighting shares are the family's own).
    """
    family = check_look(family) or _pick(rng, TRAIN_LOOKS)
    return {"classic": _classic, "plain": _plain, "photo": _photo, "wild": _wild}[family](
        rng, recipe
    )


def _classic(rng: np.random.Generator, recipe) -> Look:
    dash, gap = _pick(rng, recipe.dash_gap_options_m)
    return Look(
        family="classic",
        surface="blotchy",
        asphalt_bgr=_pick(rng, recipe.asphalt_palette),
        texture=0.05,
        patches=int(rng.integers(0, 4)),
        tyre_tracks=8.0 if rng.random() < 0.7 else 0.0,
        line_color="white",
        centre_color="yellow" if rng.random() < recipe.centre_yellow_prob else "white",
        dash_m=dash,
        gap_m=gap,
        wear=float(rng.uniform(*recipe.wear_range)),
        edge_line=rng.random() < 0.85,
        centre_kinds=recipe.centre_line,
        ground_bgr=_pick(rng, recipe.ground_palette),
        sky_bgr=_pick(rng, recipe.sky_palette),
        building_palette=recipe.building_palette,
        photometric=sample_photometric(rng, night_share=0.1, blur_share=0.2),
    )


def _plain(rng: np.random.Generator, recipe) -> Look:
    g = _grey(rng, 70, 120, 2)
    sky = _grey(rng, 190, 240, 6)
    ph = Photometric(
        condition="overcast" if rng.random() < 0.5 else "day",
        sun_azimuth_deg=float(rng.uniform(0, 360)),
        sun_elevation_deg=float(rng.uniform(30, 70)),
        exposure=float(rng.uniform(0.9, 1.1)),
        contrast=1.0,
        noise_sigma=float(rng.uniform(0.0, 1.5)),
        haze_m=2000.0,
        vignette=0.0,
    )
    return Look(
        family="plain",
        surface="flat",
        asphalt_bgr=g,
        texture=0.0,
        line_color="white",
        centre_color="white" if rng.random() < 0.5 else "yellow",
        line_width_m=float(rng.uniform(0.12, 0.2)),
        edge_width_m=float(rng.uniform(0.15, 0.25)),
        dash_m=3.0,
        gap_m=float(_pick(rng, (5.0, 6.0, 9.0))),
        wear=0.0,
        edge_line=rng.random() < 0.8,
        centre_kinds=("solid", "double_solid", "dashed"),
        roadside="bare",
        surroundings="none",
        ground_bgr=tuple(int(v) for v in rng.integers(60, 150, 3)),
        sky_bgr=(sky, sky),
        clouds=False,
        photometric=ph,
    )


NIGHT_AUTO_EXPOSURE = 1.4
"""Gain a phone's auto-exposure adds at night (longer exposure, higher ISO): without it
the headlight-lit road of a night frame sat near black and its paint could not be seen."""

EXPOSURE_RANGE = (0.65, 1.6)
"""Exposure of the hard families, log-normal and clipped to this range: metering keeps a
real frame's road within it; beyond it the paint of too many frames was lost (the
visibility statistics of ``model.synth.visibility``, MODEL.md)."""


def _photometric_hard(rng: np.random.Generator, night_share: float) -> Photometric:
    ph = sample_photometric(rng, night_share=night_share, blur_share=0.45)
    exposure = float(np.clip(np.exp(rng.normal(0, 0.3)), *EXPOSURE_RANGE))
    if ph.condition == "night":
        exposure *= NIGHT_AUTO_EXPOSURE
    return replace(
        ph,
        noise_sigma=float(rng.uniform(1.0, 9.0)),
        jpeg_quality=int(rng.integers(30, 96)) if rng.random() < 0.7 else 0,
        exposure=exposure,
        contrast=float(rng.uniform(0.65, 1.25)),
        vignette=float(rng.uniform(0.1, 0.6)) if rng.random() < 0.6 else 0.0,
        glare=float(rng.uniform(0.3, 1.0)) if rng.random() < 0.3 else ph.glare,
        motion_blur_px=int(rng.integers(3, 11)) if rng.random() < 0.2 else ph.motion_blur_px,
        defocus_px=float(rng.uniform(0.6, 2.2)) if rng.random() < 0.25 else ph.defocus_px,
    )


def _photo(rng: np.random.Generator, recipe) -> Look:
    surface = _pick(rng, ("blotchy", "grain", "grain", "concrete"))
    base = _grey(rng, 45, 150, 5) if surface != "concrete" else _grey(rng, 120, 175, 6)
    dash, gap = _dash(rng)
    yellow_lines = rng.random() < 0.12  # e.g. road works, some countries' edge lines
    tunnel = rng.random() < 0.06
    ph = _photometric_hard(rng, 0.10)
    if tunnel:
        gain = 1.0 if ph.condition == "night" else NIGHT_AUTO_EXPOSURE
        ph = replace(
            ph,
            condition="night",
            sun_elevation_deg=-20.0,
            glare=0.0,
            exposure=ph.exposure * gain,
        )
    sky_h = _grey(rng, 170, 250, 10)
    sky_z = tuple(int(v) for v in np.clip(np.asarray(sky_h) - rng.uniform(0, 90, 3), 0, 255))
    return Look(
        family="photo",
        surface=surface,
        asphalt_bgr=base,
        texture=float(rng.uniform(0.03, 0.15)),
        grain=float(rng.uniform(4.0, 14.0)) if surface in ("grain", "concrete") else 2.0,
        slab_m=float(rng.uniform(4.5, 6.5)) if surface == "concrete" else 0.0,
        patches=int(rng.integers(0, 7)),
        tyre_tracks=float(rng.uniform(4, 18)) if rng.random() < 0.6 else 0.0,
        wet=float(rng.uniform(0.3, 1.0)) if rng.random() < 0.2 else 0.0,
        line_color="yellow" if yellow_lines else "white",
        centre_color="yellow" if rng.random() < 0.5 else "white",
        line_width_m=float(rng.uniform(0.10, 0.30)),
        edge_width_m=float(rng.uniform(0.12, 0.30)),
        dash_m=dash,
        gap_m=gap,
        wear=float(rng.uniform(0.0, 0.9)) if rng.random() < 0.6 else 0.0,
        contrast=float(rng.uniform(0.55, 1.0)),
        edge_line=rng.random() < 0.75,
        centre_kinds=("double_solid", "solid", "dashed", "solid_dashed"),
        roadside="wall" if tunnel else _pick(rng, ROADSIDES[1:]),
        surroundings="none" if tunnel else _pick(rng, ("env", "env", "none", "distractors")),
        ground_bgr=tuple(int(v) for v in np.clip(rng.normal((85, 120, 110), 25), 0, 255)),
        sky_bgr=(sky_h, sky_z),
        clouds=rng.random() < 0.6,
        building_palette=tuple(_grey(rng, 80, 210, 25) for _ in range(5)),
        distractors=int(rng.integers(3, 15)),
        photometric=ph,
        tunnel=tunnel,
        dirt=float(rng.uniform(0.1, 0.6)) if rng.random() < 0.25 else 0.0,
        reflection=float(rng.uniform(0.05, 0.3)) if rng.random() < 0.25 else 0.0,
    )


def _wild(rng: np.random.Generator, recipe) -> Look:
    surface = _pick(rng, SURFACES)
    dash, gap = _dash(rng)
    ph = _photometric_hard(rng, 0.10)
    ph = replace(
        ph,
        color_cast_bgr=tuple(float(c) for c in np.clip(1.0 + rng.normal(0, 0.18, 3), 0.6, 1.5)),
    )
    return Look(
        family="wild",
        surface=surface,
        asphalt_bgr=_any_color(rng) if rng.random() < 0.3 else _grey(rng, 25, 200, 12),
        texture=float(rng.uniform(0.0, 0.3)),
        grain=float(rng.uniform(0.0, 12.0)),
        slab_m=float(rng.uniform(3.0, 8.0)) if surface == "concrete" else 0.0,
        patches=int(rng.integers(0, 9)),
        tyre_tracks=float(rng.uniform(0, 25)) if rng.random() < 0.5 else 0.0,
        wet=float(rng.uniform(0.0, 1.0)) if rng.random() < 0.25 else 0.0,
        line_color=_pick(rng, ("white", "white", "yellow")),
        centre_color=_pick(rng, ("white", "yellow")),
        line_width_m=float(rng.uniform(0.08, 0.35)),
        edge_width_m=float(rng.uniform(0.08, 0.35)),
        dash_m=dash,
        gap_m=gap,
        wear=float(rng.uniform(0.0, 0.9)),
        contrast=float(rng.uniform(0.55, 1.0)),
        edge_line=rng.random() < 0.6,
        centre_kinds=("double_solid", "solid", "dashed", "solid_dashed", "dashed_solid"),
        roadside=_pick(rng, ROADSIDES),
        surroundings=_pick(rng, SURROUNDINGS),
        ground_bgr=_any_color(rng),
        sky_bgr=(_any_color(rng), _any_color(rng)),
        clouds=rng.random() < 0.5,
        building_palette=tuple(_any_color(rng) for _ in range(6)),
        distractors=int(rng.integers(5, 30)),
        photometric=ph,
        tunnel=rng.random() < 0.05,
        dirt=float(rng.uniform(0.1, 0.8)) if rng.random() < 0.3 else 0.0,
        reflection=float(rng.uniform(0.05, 0.4)) if rng.random() < 0.3 else 0.0,
    )
