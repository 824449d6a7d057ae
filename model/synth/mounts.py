"""Where the camera sits on the vehicle: the three mounts and the car body each shows.

A mount is ``roof`` (mapping vehicle), ``dashboard`` (a phone low behind the windscreen,
hood in view) or ``windscreen`` (a phone high on the glass). Two uses draw on it:

- the synthetic splits draw the camera from a distribution per mount
  (:class:`model.synth.splits.CameraRecipe`) and the car body from :func:`draw_cockpit`;
- a simulated drive (``service.datagen.drive``) keeps one fixed camera for the whole drive:
  :data:`NOMINAL_MOUNTS` and :func:`nominal_cockpit`, values inside the splits' ranges.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from model.synth.render import Cockpit

MOUNT_NAMES = ("roof", "dashboard", "windscreen")


@dataclass(frozen=True, slots=True)
class MountSpec:
    """A fixed camera on the vehicle: height over the road (m), pitch (deg, > 0 down) and
    horizontal field of view (deg)."""

    height_m: float
    pitch_deg: float
    hfov_deg: float


NOMINAL_MOUNTS: dict[str, MountSpec] = {
    "roof": MountSpec(2.2, 1.0, 80.0),
    "dashboard": MountSpec(1.25, 2.0, 72.0),
    "windscreen": MountSpec(1.35, 1.0, 70.0),
}


def nominal_cockpit(mount: str) -> Cockpit | None:
    """The car body of a fixed ``mount`` (None: a roof camera sees none of it)."""
    if mount == "dashboard":
        return Cockpit(hood_front_m=1.9, hood_drop_m=0.3, pillar_x_m=(-0.72, 0.72))
    if mount == "windscreen":
        return Cockpit(hood_front_m=2.2, hood_drop_m=0.5, pillar_x_m=(-0.72, 0.72), top_band_m=0.08)
    return None


def draw_cockpit(rng: np.random.Generator, mount: str) -> Cockpit | None:
    """A random car body for ``mount``: hood colour, hood and pillar placement, the phone
    off the car's centre line (None for ``roof``)."""
    color = [
        (50, 50, 55),
        (200, 200, 205),
        (30, 30, 120),
        (120, 70, 30),
        (230, 230, 230),
        (80, 80, 80),
    ][int(rng.integers(0, 6))]
    if mount == "dashboard":
        cx = float(rng.uniform(-0.35, 0.35))
        return Cockpit(
            hood_front_m=float(rng.uniform(1.5, 2.3)),
            hood_drop_m=float(rng.uniform(0.22, 0.42)),
            hood_width_m=float(rng.uniform(1.6, 1.8)),
            hood_color_bgr=color,
            pillar_x_m=(cx - 0.72, cx + 0.72) if rng.random() < 0.85 else (),
            pillar_y_m=float(rng.uniform(0.45, 0.75)),
            dash_color_bgr=tuple(int(v) for v in rng.integers(15, 70, 3)),
            center_x_m=cx,
        )
    if mount == "windscreen":
        cx = float(rng.normal(0, 0.05))
        return Cockpit(
            hood_front_m=float(rng.uniform(1.9, 2.6)),
            hood_drop_m=float(rng.uniform(0.45, 0.62)),
            hood_color_bgr=color,
            pillar_x_m=(cx - 0.72, cx + 0.72),
            pillar_y_m=float(rng.uniform(0.8, 1.0)),
            top_band_m=float(rng.uniform(0.12, 0.25)),
            center_x_m=cx,
        )
    return None
