"""Props of a generated scene: vehicles and trees with their ground shadows."""

from __future__ import annotations

import math

import cv2
import numpy as np

from model.synth.road_frame import RoadFrame
from model.synth.scene import Billboard, Box, Shadow, Solid


def jitter_color(rng, color, amount=12):
    """``color`` (BGR) with each channel moved by up to ``amount`` at random, clipped."""
    # rng.random is much cheaper than rng.integers(size=3) for tiny draws
    r0, r1, r2 = rng.random(3).tolist()
    n = 2 * amount + 1
    c0, c1, c2 = color
    return (
        min(255, max(0, int(c0) + (int(r0 * n) - amount))),
        min(255, max(0, int(c1) + (int(r1 * n) - amount))),
        min(255, max(0, int(c2) + (int(r2 * n) - amount))),
    )


_FOOT = ((-1.0, -1.0), (1.0, -1.0), (1.0, 1.0), (-1.0, 1.0))  # footprint corners, (right, forward)


def box_shadow(b: Box, sun: np.ndarray, strength: float, ground_z: float) -> Shadow | None:
    """Shadow of a box on flat ground at height ``ground_z`` (convex hull of the
    footprint and the footprint displaced away from the sun ``sun`` (3,)); None when the
    sun is too low."""
    if sun[2] <= 0.05:
        return None
    # plain floats, in the order of the array expressions they replace (same results)
    L, W, H = b.size_m
    h = math.radians(b.heading_deg)
    ch, sh = math.cos(h), math.sin(h)
    a00, a01, a10, a11 = ch * W / 2, -sh * W / 2, sh * L / 2, ch * L / 2  # right, forward
    cx, cy, cz = (float(v) for v in b.center_m)
    sx, sy, sz = (float(v) for v in sun)
    foot = [(cx + (f0 * a00 + f1 * a10), cy + (f0 * a01 + f1 * a11)) for f0, f1 in _FOOT]
    k = (cz - ground_z + H) / sz
    dx, dy = -sx * k, -sy * k
    n = math.hypot(dx, dy)
    if n > 40.0:  # low sun: cap the length
        dx, dy = dx * 40.0 / n, dy * 40.0 / n
    pts = np.array(foot + [(x + dx, y + dy) for x, y in foot], dtype=np.float32)
    hull = cv2.convexHull(pts)[:, 0, :].astype(np.float64)
    return Shadow(np.column_stack([hull, np.full(len(hull), ground_z + 0.02)]), strength)


def make_vehicle(
    rng, rf: RoadFrame, s: float, lat: float, oncoming: bool, sun: np.ndarray, night: bool
) -> tuple[Solid, list[Shadow]]:
    """A car, van, truck or bus on the road at station ``s``, lateral ``lat``."""
    p = rf.point1(s, lat)
    head = rf.heading_deg(s) + (180.0 if oncoming else 0.0) + rng.normal(0, 1.5)
    kind = ("car", "car", "car", "suv", "van", "truck", "bus")[int(rng.integers(0, 7))]
    body_col = jitter_color(
        rng,
        [
            (30, 30, 30),
            (200, 200, 205),
            (150, 150, 150),
            (40, 40, 140),
            (120, 60, 30),
            (235, 235, 235),
            (60, 90, 60),
            (30, 80, 170),
        ][rng.integers(0, 8)],
        15,
    )
    parts: list[Box | Billboard] = []
    hr = math.radians(head)
    # positions in plain floats, each in the order of the array expression it replaces
    # (p + (0, 0, dz), p - fwd * a + rgt * sx * b + (0, 0, dz)): the same results
    px, py, pz = p.tolist()
    fx, fy = math.sin(hr), math.cos(hr)

    def at(dz: float) -> np.ndarray:
        return np.array((px + 0, py + 0, pz + dz))

    if kind in ("truck", "bus"):
        L, W, H = rng.uniform(8, 12), rng.uniform(2.4, 2.55), rng.uniform(3.0, 3.6)
        parts.append(Box(at(0.0), (L * 0.85, W * 0.9, 0.5), head, (20, 20, 22)))
        parts.append(
            Box(
                at(0.4),
                (L, W, H - 0.4),
                head,
                body_col,
                window_bands=1 if kind == "bus" else 0,
                window_color_bgr=(50, 40, 35),
            )
        )
        main = parts[-1]
    else:
        L = {
            "car": rng.uniform(4.0, 4.8),
            "suv": rng.uniform(4.4, 5.0),
            "van": rng.uniform(4.8, 5.4),
        }[kind]
        W = rng.uniform(1.72, 1.95)
        hb = {"car": 0.75, "suv": 0.95, "van": 1.3}[kind]
        hc = {"car": 0.6, "suv": 0.7, "van": 0.6}[kind]
        parts.append(Box(p.copy(), (L * 0.8, W * 0.92, 0.35), head, (18, 18, 20)))
        parts.append(Box(at(0.25), (L, W, hb), head, body_col))
        cab_len = L * (0.5 if kind == "car" else 0.7)
        back = 0.08 * L if kind == "car" else 0.12 * L
        cab_c = np.array((px + 0 - fx * back, py + 0 - fy * back, pz + (0.25 + hb) - 0.0 * back))
        parts.append(
            Box(cab_c, (cab_len, W * 0.88, hc), head, (55, 50, 48), top_color_bgr=body_col)
        )
        main = parts[1]
        # tail lights at the back, brighter at night (only near: far ones are sub-pixel)
        rx, ry = math.cos(hr), -math.sin(hr)
        tl = (40, 40, 255) if night else (30, 30, 170)
        a, b, dz = L / 2 + 0.01, W / 2 - 0.2, 0.25 + hb * 0.6
        for sx in (-1, 1) if s < 70 else ():
            c = np.array(
                (
                    px - fx * a + rx * sx * b + 0,
                    py - fy * a + ry * sx * b + 0,
                    pz - 0.0 * a + 0.0 * sx * b + dz,
                )
            )
            parts.append(Box(c, (0.03, 0.3, 0.15), head, tl))
    sh = box_shadow(main, sun, 0.65, float(p[2]))
    shadows = [sh] if sh is not None else []
    return Solid(p, tuple(parts), kind="vehicle"), shadows


_RING = np.linspace(0, 2 * np.pi, 10, endpoint=False)
_RING_COS, _RING_SIN = np.cos(_RING), np.sin(_RING)  # a tree's round shadow


def make_tree(
    rng, base: np.ndarray, sun: np.ndarray, big: bool = True
) -> tuple[Solid, list[Shadow]]:
    h_trunk = rng.uniform(1.5, 3.5) if big else rng.uniform(0.3, 0.8)
    r = rng.uniform(1.5, 3.5) if big else rng.uniform(0.6, 1.4)
    green = jitter_color(
        rng, [(40, 90, 50), (50, 110, 70), (35, 80, 60), (60, 120, 90)][rng.integers(0, 4)], 15
    )
    parts: list[Box | Billboard] = [
        Box(base.copy(), (0.3, 0.3, h_trunk + r * 0.5), 0.0, (40, 55, 70))
    ]
    bx, by, bz = (float(v) for v in base)  # plain floats: base + offset, as the arrays did
    for _ in range(3):
        ox, oy = rng.normal(0, r * 0.3), rng.normal(0, r * 0.3)
        oz = h_trunk + r * rng.uniform(0.6, 1.1)
        centre = np.array((bx + ox, by + oy, bz + oz))
        parts.append(Billboard(centre, r * rng.uniform(0.6, 0.9), jitter_color(rng, green, 18)))
    shadows = []
    sx, sy, sz = (float(v) for v in sun)
    if sz > 0.05:
        cx, cy = bx - sx / sz * (h_trunk + r), by - sy / sz * (h_trunk + r)
        pts = np.stack([cx + r * _RING_COS, cy + r * _RING_SIN, np.full(10, bz + 0.02)], axis=1)
        shadows.append(Shadow(pts, 0.5))
    return Solid(base, tuple(parts), kind="tree"), shadows
