"""Procedural road scenes: fills a :class:`~model.synth.scene.Scene` from a recipe.

The generator lays a reference line (the left edge of the travel carriageway) through
the origin along ``+y`` with random curvature (radius down to ~150 m) and grade, puts
lanes to its right and an optional opposite carriageway to its left, then kerbs,
sidewalks or verges, buildings, trees, poles, traffic, shadows, crosswalks and arrows.
It also places the camera: the ego lane is uniform among the lanes, with lateral offset
and heading noise, and a share of frames straddling a lane line.
"""

from __future__ import annotations

import bisect
import math
from dataclasses import dataclass

import cv2
import numpy as np

from model.synth.photometric import Photometric
from model.synth.scene import (
    Billboard,
    Box,
    LaneBoundary,
    Marking,
    Scene,
    Shadow,
    Solid,
    Surface,
    strip_polygon,
)


@dataclass(frozen=True, slots=True)
class SceneRecipe:
    """Distributions of the scene (``*_range`` are uniform (low, high) bounds)."""

    lanes_range: tuple[int, int] = (2, 6)
    lane_width_range_m: tuple[float, float] = (2.9, 3.5)
    opposite_prob: float = 0.8
    opposite_lanes_range: tuple[int, int] = (1, 4)
    min_radius_m: float = 150.0
    straight_prob: float = 0.45
    grade_range: tuple[float, float] = (-0.04, 0.04)
    env: str = "urban"  # urban | suburban | rural
    traffic_density: float = 0.5  # vehicles per lane per 25 m
    wear_range: tuple[float, float] = (0.0, 0.3)
    dash_gap_options_m: tuple[tuple[float, float], ...] = ((3.0, 5.0), (3.0, 9.0), (6.0, 12.0))
    intersection_prob: float = 0.25
    in_intersection_prob: float = 0.04
    lane_change_prob: float = 0.12
    lane_count_change_prob: float = 0.2
    crosswalk_prob: float = 0.3
    arrow_prob: float = 0.4
    asphalt_palette: tuple[tuple[int, int, int], ...] = (
        (82, 82, 86),
        (95, 94, 96),
        (70, 72, 76),
        (105, 108, 112),
    )
    building_palette: tuple[tuple[int, int, int], ...] = (
        (160, 165, 170),
        (120, 130, 150),
        (180, 190, 200),
        (110, 110, 115),
        (140, 160, 185),
        (90, 100, 120),
    )
    ground_palette: tuple[tuple[int, int, int], ...] = (
        (70, 110, 90),
        (80, 120, 110),
        (90, 125, 120),
    )
    sky_palette: tuple[tuple[tuple[int, int, int], tuple[int, int, int]], ...] = (
        ((235, 222, 205), (205, 150, 95)),
        ((230, 228, 220), (190, 160, 130)),
        ((240, 235, 228), (215, 175, 120)),
    )
    centre_line: tuple[str, ...] = ("double_solid", "solid", "dashed")
    centre_yellow_prob: float = 0.8


class RoadFrame:
    """Station/lateral coordinates along the reference line.

    ``point(s, l)``: world point (K, 3) at arc length ``s`` and lateral offset ``l``
    (> 0: right of the travel direction), on the road surface.
    """

    def __init__(self, s: np.ndarray, xyz: np.ndarray, heading_rad: np.ndarray):
        self.s, self.xyz, self.heading = s, xyz, heading_rad
        self._table = np.column_stack([xyz, heading_rad])
        # plain-float copies for the scalar paths (numpy calls cost microseconds each)
        self._s_list = s.tolist()
        self._xyz_list = xyz.tolist()
        self._h_list = heading_rad.tolist()

    def point(self, s, lat) -> np.ndarray:
        s = np.atleast_1d(np.asarray(s, dtype=np.float64))
        lat = np.asarray(lat, dtype=np.float64)
        # one index search for all four interpolated quantities (clamped at the ends)
        # (np.minimum/np.maximum: np.clip's Python dispatch costs more than the work here)
        i = np.minimum(np.maximum(self.s.searchsorted(s) - 1, 0), len(self.s) - 2)
        t = np.minimum(np.maximum((s - self.s[i]) / (self.s[i + 1] - self.s[i]), 0.0), 1.0)
        t = t[:, None]
        q = self._table[i] * (1 - t) + self._table[i + 1] * t  # (K, 4): x, y, z, heading
        out = q[:, :3].copy()
        out[:, 0] += np.cos(q[:, 3]) * lat
        out[:, 1] -= np.sin(q[:, 3]) * lat
        return out

    def point1(self, s: float, lat: float) -> np.ndarray:
        """:meth:`point` for one scalar station (fast path), (3,)."""
        sl = self._s_list
        i = min(len(sl) - 2, max(0, bisect.bisect_left(sl, s) - 1))
        t = min(1.0, max(0.0, (s - sl[i]) / (sl[i + 1] - sl[i])))
        p0, p1 = self._xyz_list[i], self._xyz_list[i + 1]
        h0, h1 = self._h_list[i], self._h_list[i + 1]
        h = h0 + t * (h1 - h0)
        return np.array(
            [
                p0[0] + t * (p1[0] - p0[0]) + math.cos(h) * lat,
                p0[1] + t * (p1[1] - p0[1]) - math.sin(h) * lat,
                p0[2] + t * (p1[2] - p0[2]),
            ]
        )

    def heading_deg(self, s: float) -> float:
        """Heading (degrees clockwise from ``+y``) at station ``s``, as ``np.interp``."""
        xs, fs = self._s_list, self._h_list
        s = float(s)
        if s <= xs[0]:
            return math.degrees(fs[0])
        if s >= xs[-1]:
            return math.degrees(fs[-1])
        j = bisect.bisect_right(xs, s) - 1
        if xs[j] == s:
            return math.degrees(fs[j])
        slope = (fs[j + 1] - fs[j]) / (xs[j + 1] - xs[j])
        return math.degrees(slope * (s - xs[j]) + fs[j])


def make_reference(
    rng: np.random.Generator,
    recipe: SceneRecipe,
    s0: float = -40.0,
    s1: float = 280.0,
    step: float = 2.0,
) -> RoadFrame:
    """Reference line through the origin heading ``+y`` with curvature and grade."""
    s = np.arange(s0, s1 + step, step)
    kappa = np.zeros_like(s)
    if rng.random() > recipe.straight_prob:
        k0 = rng.uniform(-1, 1) / max(recipe.min_radius_m, rng.uniform(recipe.min_radius_m, 1500))
        k1 = rng.uniform(-1, 1) / rng.uniform(recipe.min_radius_m, 1500)
        sc = rng.uniform(10, 150)
        kappa = np.where(s < sc, k0, k1)
        kappa = np.convolve(kappa, np.ones(9) / 9, mode="same")
        kappa[:5], kappa[-5:] = kappa[5], kappa[-6]
    i0 = int(np.argmin(np.abs(s)))
    heading = np.cumsum(kappa) * step
    heading -= heading[i0]
    x = np.cumsum(np.sin(heading)) * step
    y = np.cumsum(np.cos(heading)) * step
    x -= x[i0]
    y -= y[i0]
    g0 = rng.uniform(*recipe.grade_range)
    g1 = g0 + rng.uniform(-0.01, 0.05)  # mostly sags: ground never hides itself
    sg = rng.uniform(20, 150)
    z = np.where(s < sg, g0 * s, g0 * sg + g1 * (s - sg))
    return RoadFrame(s, np.stack([x, y, z], axis=1), heading)


def _jitter(rng, color, amount=12):
    # rng.random is much cheaper than rng.integers(size=3) for tiny draws
    d = [int(v * (2 * amount + 1)) - amount for v in rng.random(3).tolist()]
    return tuple(min(255, max(0, int(c) + e)) for c, e in zip(color, d, strict=True))


_FOOT = np.array([[-1.0, -1.0], [1.0, -1.0], [1.0, 1.0], [-1.0, 1.0]])


def _box_shadow(b: Box, sun: np.ndarray, strength: float, ground_z: float) -> Shadow | None:
    """Shadow of a box on flat ground at height ``ground_z`` (convex hull of the
    footprint and the footprint displaced away from the sun)."""
    if sun[2] <= 0.05:
        return None
    L, W, H = b.size_m
    h = math.radians(b.heading_deg)
    ch, sh = math.cos(h), math.sin(h)
    axes = np.array([[ch * W / 2, -sh * W / 2], [sh * L / 2, ch * L / 2]])  # right, forward
    foot = b.center_m[:2] + _FOOT @ axes
    k = (b.center_m[2] - ground_z + H) / sun[2]
    dx, dy = -sun[0] * k, -sun[1] * k
    n = math.hypot(dx, dy)
    if n > 40.0:  # low sun: cap the length
        dx, dy = dx * 40.0 / n, dy * 40.0 / n
    pts = np.concatenate([foot, foot + (dx, dy)]).astype(np.float32)
    hull = cv2.convexHull(pts)[:, 0, :].astype(np.float64)
    return Shadow(np.column_stack([hull, np.full(len(hull), ground_z + 0.02)]), strength)


def make_vehicle(
    rng, rf: RoadFrame, s: float, lat: float, oncoming: bool, sun: np.ndarray, night: bool
) -> tuple[Solid, list[Shadow]]:
    """A car, van, truck or bus on the road at station ``s``, lateral ``lat``."""
    p = rf.point1(s, lat)
    head = rf.heading_deg(s) + (180.0 if oncoming else 0.0) + rng.normal(0, 1.5)
    kind = ("car", "car", "car", "suv", "van", "truck", "bus")[int(rng.integers(0, 7))]
    body_col = _jitter(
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
    fwd = np.array([math.sin(hr), math.cos(hr), 0.0])
    if kind in ("truck", "bus"):
        L, W, H = rng.uniform(8, 12), rng.uniform(2.4, 2.55), rng.uniform(3.0, 3.6)
        parts.append(Box(p + np.array([0, 0, 0.0]), (L * 0.85, W * 0.9, 0.5), head, (20, 20, 22)))
        parts.append(
            Box(
                p + np.array([0, 0, 0.4]),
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
        parts.append(Box(p + np.array([0, 0, 0.25]), (L, W, hb), head, body_col))
        cab_len = L * (0.5 if kind == "car" else 0.7)
        cab_c = p + np.array([0, 0, 0.25 + hb]) - fwd * (0.08 * L if kind == "car" else 0.12 * L)
        parts.append(
            Box(cab_c, (cab_len, W * 0.88, hc), head, (55, 50, 48), top_color_bgr=body_col)
        )
        main = parts[1]
        # tail lights at the back, brighter at night (only near: far ones are sub-pixel)
        rgt = np.array([math.cos(hr), -math.sin(hr), 0.0])
        tl = (40, 40, 255) if night else (30, 30, 170)
        for sx in (-1, 1) if s < 70 else ():
            c = (
                p
                - fwd * (L / 2 + 0.01)
                + rgt * sx * (W / 2 - 0.2)
                + np.array([0, 0, 0.25 + hb * 0.6])
            )
            parts.append(Box(c, (0.03, 0.3, 0.15), head, tl))
    sh = _box_shadow(main, sun, 0.65, float(p[2]))
    shadows = [sh] if sh is not None else []
    return Solid(p, tuple(parts), kind="vehicle"), shadows


def make_tree(
    rng, base: np.ndarray, sun: np.ndarray, big: bool = True
) -> tuple[Solid, list[Shadow]]:
    h_trunk = rng.uniform(1.5, 3.5) if big else rng.uniform(0.3, 0.8)
    r = rng.uniform(1.5, 3.5) if big else rng.uniform(0.6, 1.4)
    green = _jitter(
        rng, [(40, 90, 50), (50, 110, 70), (35, 80, 60), (60, 120, 90)][rng.integers(0, 4)], 15
    )
    parts: list[Box | Billboard] = [
        Box(base.copy(), (0.3, 0.3, h_trunk + r * 0.5), 0.0, (40, 55, 70))
    ]
    for _ in range(3):
        off = np.array(
            [rng.normal(0, r * 0.3), rng.normal(0, r * 0.3), h_trunk + r * rng.uniform(0.6, 1.1)]
        )
        parts.append(Billboard(base + off, r * rng.uniform(0.6, 0.9), _jitter(rng, green, 18)))
    shadows = []
    if sun[2] > 0.05:
        c = base[:2] - sun[:2] / sun[2] * (h_trunk + r)
        ang = np.linspace(0, 2 * np.pi, 10, endpoint=False)
        pts = np.stack(
            [c[0] + r * np.cos(ang), c[1] + r * np.sin(ang), np.full(10, base[2] + 0.02)], axis=1
        )
        shadows.append(Shadow(pts, 0.5))
    return Solid(base, tuple(parts), kind="tree"), shadows


def make_scene(
    rng: np.random.Generator, recipe: SceneRecipe, ph: Photometric
) -> tuple[Scene, RoadFrame, dict]:
    """Random scene and the facts the camera placement needs.

    Returns ``(scene, road_frame, info)`` with ``info``: ``lanes`` (count at the camera),
    ``offsets_m`` (lateral positions of the carriageway boundaries at the camera, left
    to right), ``sky_bgr``.
    """
    rf = make_reference(rng, recipe)
    sun = ph.sun_dir
    night = ph.condition == "night"
    n = int(rng.integers(recipe.lanes_range[0], recipe.lanes_range[1] + 1))
    widths = rng.uniform(*recipe.lane_width_range_m, size=n)
    if rng.random() < 0.6:
        widths[:] = widths[0]
    offsets = np.concatenate([[0.0], np.cumsum(widths)])
    s_all = rf.s
    wear = float(rng.uniform(*recipe.wear_range))
    dash, gap = recipe.dash_gap_options_m[int(rng.integers(0, len(recipe.dash_gap_options_m)))]
    phase = float(rng.uniform(0, dash + gap))

    # intersection where markings stop (possibly around the camera: unknown labels)
    inter = None
    if rng.random() < recipe.in_intersection_prob:
        a = rng.uniform(-22, -3)
        inter = (a, a + rng.uniform(22, 35))
    elif rng.random() < recipe.intersection_prob:
        a = rng.uniform(25, 140)
        inter = (a, a + rng.uniform(20, 35))

    def pieces(lo: float, hi: float) -> list[tuple[float, float]]:
        if inter is None:
            return [(lo, hi)]
        out = []
        if inter[0] > lo:
            out.append((lo, min(hi, inter[0])))
        if inter[1] < hi:
            out.append((max(lo, inter[1]), hi))
        return [(a, b) for a, b in out if b - a > 2.0]

    def line(l_of_s, lo, hi, marking: Marking) -> list[LaneBoundary]:
        out = []
        for a, b in pieces(lo, hi):
            ss = np.concatenate([[a], s_all[(s_all > a) & (s_all < b)], [b]])
            ll = l_of_s(ss)
            out.append(LaneBoundary(rf.point(ss, ll), marking))
        return out

    # lane count change: the rightmost lane starts or ends ahead
    lo_s, hi_s = float(s_all[0]), float(s_all[-1])
    change = None
    if n >= 2 and rng.random() < recipe.lane_count_change_prob:
        sc = rng.uniform(25, 130)
        change = (sc, rng.random() < 0.5)  # (station, True = lane ends there)

    def right_edge(ss):
        base = np.full_like(ss, offsets[-1])
        if change is None:
            return base
        sc, ends = change
        t = np.clip((ss - sc) / 40.0, 0, 1)
        share = 1 - t if ends else t
        return offsets[-2] + widths[-1] * share

    yellow = rng.random() < recipe.centre_yellow_prob
    opposite = rng.random() < recipe.opposite_prob
    centre_kind = (
        recipe.centre_line[int(rng.integers(0, len(recipe.centre_line)))] if opposite else "solid"
    )
    bounds: list[LaneBoundary] = []
    mk = {"wear": wear, "phase_m": phase}
    bounds += line(
        lambda ss: np.zeros_like(ss),
        lo_s,
        hi_s,
        Marking(
            kind=centre_kind,
            color="yellow" if (opposite and yellow) else "white",
            dash_m=dash,
            gap_m=gap,
            **mk,
        ),
    )
    for i in range(1, n):
        lo, hi = lo_s, hi_s
        if i == n - 1 and change is not None:
            sc, ends = change
            lo, hi = (lo_s, sc + 20) if ends else (sc + 20, hi_s)
        kind = "dashed"
        bounds += line(
            lambda ss, o=offsets[i]: np.full_like(ss, o),
            lo,
            hi,
            Marking(kind=kind, dash_m=dash, gap_m=gap, **mk),
        )
    edge_kind = "solid" if rng.random() < 0.85 else "none"
    bounds += line(right_edge, lo_s, hi_s, Marking(kind=edge_kind, width_m=0.2, **mk))
    # sort carriageway so boundary pieces keep left-to-right order (labels do not need it)

    others: list[LaneBoundary] = []
    left_edge = 0.0
    median = 0.0
    solids: list[Solid] = []
    shadows: list[Shadow] = []
    surfaces: list[Surface] = []
    m_opp = 0
    opp_w = float(widths.mean())
    if opposite:
        m_opp = int(
            rng.integers(recipe.opposite_lanes_range[0], recipe.opposite_lanes_range[1] + 1)
        )
        if rng.random() < 0.3 and recipe.env != "rural":
            median = float(rng.uniform(1.0, 4.0))
        for j in range(1, m_opp):
            o = -median - j * opp_w
            others += line(
                lambda ss, o=o: np.full_like(ss, o),
                lo_s,
                hi_s,
                Marking(kind="dashed", dash_m=dash, gap_m=gap, **mk),
            )
        o = -median - m_opp * opp_w
        others += line(
            lambda ss, o=o: np.full_like(ss, o),
            lo_s,
            hi_s,
            Marking(kind="solid", width_m=0.2, **mk),
        )
        if median > 0:
            others += line(
                lambda ss: np.full_like(ss, -median),
                lo_s,
                hi_s,
                Marking(kind="solid", color="yellow" if yellow else "white", **mk),
            )
        left_edge = -median - m_opp * opp_w
    asphalt = _jitter(
        rng, recipe.asphalt_palette[int(rng.integers(0, len(recipe.asphalt_palette)))], 6
    )
    ground = _jitter(
        rng, recipe.ground_palette[int(rng.integers(0, len(recipe.ground_palette)))], 10
    )
    shoulder = 0.3 if recipe.env == "urban" else float(rng.uniform(0.5, 2.5))
    ss = s_all

    def strip(l0, l1, color, layer, kind, dz=0.0):
        a = rf.point(ss, l0)
        b = rf.point(ss, l1)
        a[:, 2] += dz
        b[:, 2] += dz
        # both sides are finite (N, 3) float arrays already: no need for strip_polygon's checks
        surfaces.append(Surface(np.concatenate([a, b[::-1]]), color, layer, kind))

    re = right_edge(ss)
    strip(left_edge - shoulder, re + shoulder, asphalt, 2, "road")
    if median > 0:
        strip(
            -median + 0.3,
            -0.3,
            _jitter(rng, (150, 150, 150) if rng.random() < 0.5 else ground, 8),
            3,
            "median",
            0.15,
        )
    # sides: kerb + sidewalk (urban), verge (suburban/rural); far terrain strip beyond
    sidewalk = {"urban": rng.uniform(2.5, 6.0), "suburban": rng.uniform(1.5, 3.0), "rural": 0.0}[
        recipe.env
    ]
    walk_col = _jitter(
        rng, [(150, 155, 160), (120, 130, 150), (170, 170, 165)][rng.integers(0, 3)], 10
    )
    kerb_col = _jitter(rng, (185, 185, 185), 10)
    L_out = left_edge - shoulder
    R_out = re + shoulder
    if recipe.env == "rural":
        gravel = _jitter(rng, (110, 125, 135), 10)
        strip(L_out - 1.2, L_out, gravel, 1, "gravel")
        strip(R_out, R_out + 1.2, gravel, 1, "gravel")
        strip(L_out - 60, L_out - 1.2, ground, 0, "verge")
        strip(R_out + 1.2, R_out + 60, ground, 0, "verge")
        side_l, side_r = L_out - 1.2, R_out + 1.2
    else:
        verge = 0.0 if recipe.env == "urban" else float(rng.uniform(1.0, 4.0))
        strip(L_out - 0.25, L_out, kerb_col, 4, "kerb", 0.05)
        strip(R_out, R_out + 0.25, kerb_col, 4, "kerb", 0.05)
        if verge > 0:
            strip(L_out - 0.25 - verge, L_out - 0.25, ground, 1, "verge", 0.12)
            strip(R_out + 0.25, R_out + 0.25 + verge, ground, 1, "verge", 0.12)
        strip(L_out - 0.25 - verge - sidewalk, L_out - 0.25 - verge, walk_col, 1, "sidewalk", 0.12)
        strip(R_out + 0.25 + verge, R_out + 0.25 + verge + sidewalk, walk_col, 1, "sidewalk", 0.12)
        side_l = L_out - 0.25 - verge - sidewalk
        side_r = R_out + 0.25 + verge + sidewalk
        strip(side_l - 40, side_l, ground, 0, "terrain", 0.12)
        strip(side_r, side_r + 40, ground, 0, "terrain", 0.12)
        if recipe.env == "suburban":
            for side, edge in (
                (-1, L_out - 0.25 - verge / 2),
                (1, float(np.max(R_out)) + 0.25 + verge / 2),
            ):
                if verge < 1.2:
                    continue
                for st in np.arange(rng.uniform(-10, 10), 220, rng.uniform(12, 25)):
                    base = rf.point1(st, edge + side * rng.normal(0, 0.2))
                    base[2] += 0.12
                    t, shs = make_tree(rng, base, sun, big=rng.random() < 0.8)
                    solids.append(t)
                    shadows += shs

    # objects are placed against the widest extent of the (possibly tapering) right edge
    R_out = float(np.max(R_out))
    side_r = float(np.max(side_r))

    # crossing road at an intersection
    if inter is not None:
        a, b = inter
        mid = 0.5 * (a + b)
        for side_sign, l0, l1 in ((-1, side_l - 60, L_out), (1, R_out, side_r + 60)):
            pa = rf.point(np.full(2, a + 2), np.array([l0, l1]))
            pb = rf.point(np.full(2, b - 2), np.array([l0, l1]))
            poly = np.stack([pa[0], pa[1], pb[1], pb[0]])
            poly[:, 2] += 0.13
            surfaces.append(Surface(poly, asphalt, 5, "crossing"))
            del side_sign
        del mid
        # stop line + crosswalk before the intersection
        if a > 3:
            sl = strip_polygon(
                rf.point(np.full(2, a - 4.4), np.array([0.2, re[0] - 0.1])),
                rf.point(np.full(2, a - 4.0), np.array([0.2, re[0] - 0.1])),
            )
            sl[:, 2] += 0.012
            surfaces.append(Surface(sl, (225, 228, 228), 6, "stop_line"))
    if (
        inter is not None and inter[0] > 3 and rng.random() < 0.8
    ) or rng.random() < recipe.crosswalk_prob:
        st = inter[0] - 3.5 if inter is not None and inter[0] > 3 else rng.uniform(15, 120)
        stripe_w = 0.5
        for l0 in np.arange(left_edge + 0.3, offsets[-1] - 0.3, 1.0):
            q = strip_polygon(
                rf.point(np.array([st - 3.5, st]), np.full(2, l0)),
                rf.point(np.array([st - 3.5, st]), np.full(2, l0 + stripe_w)),
            )
            q[:, 2] += 0.013
            surfaces.append(Surface(q, (220, 225, 225), 6, "crosswalk"))
    if rng.random() < recipe.arrow_prob:
        st = rng.uniform(12, 60)
        for i in range(n):
            c = 0.5 * (offsets[i] + offsets[i + 1])
            shaft = strip_polygon(
                rf.point(np.array([st, st + 3.0]), np.full(2, c - 0.08)),
                rf.point(np.array([st, st + 3.0]), np.full(2, c + 0.08)),
            )
            head = np.stack(
                [
                    rf.point(st + 3.0, c - 0.45)[0],
                    rf.point(st + 4.6, c)[0],
                    rf.point(st + 3.0, c + 0.45)[0],
                ]
            )
            for poly in (shaft, head):
                poly = poly.copy()
                poly[:, 2] += 0.013
                surfaces.append(Surface(poly, (220, 225, 225), 6, "arrow"))

    # wheel paths: slightly darker bands along each lane
    if rng.random() < 0.7:
        dark = _jitter(rng, tuple(max(0, c - 8) for c in asphalt), 3)
        for i in range(n):
            c = 0.5 * (offsets[i] + offsets[i + 1])
            for off in (-0.85, 0.85):
                strip(c + off - 0.3, c + off + 0.3, dark, 3, "wheel_path", 0.003)

    # repair patches on the asphalt
    for _ in range(int(rng.integers(0, 4))):
        st = rng.uniform(5, 120)
        l0 = rng.uniform(left_edge, offsets[-1] - 1)
        poly = strip_polygon(
            rf.point(np.array([st, st + rng.uniform(2, 15)]), np.full(2, l0)),
            rf.point(np.array([st, st + rng.uniform(2, 15)]), np.full(2, l0 + rng.uniform(0.6, 3))),
        )
        poly[:, 2] += 0.005
        surfaces.append(Surface(poly, _jitter(rng, asphalt, 14), 3, "patch"))

    # buildings
    palette = recipe.building_palette
    if recipe.env != "rural" or rng.random() < 0.3:
        setback_range = {"urban": (0.0, 2.0), "suburban": (4.0, 15.0), "rural": (10.0, 40.0)}[
            recipe.env
        ]
        height_range = {"urban": (8.0, 60.0), "suburban": (4.0, 10.0), "rural": (3.0, 7.0)}[
            recipe.env
        ]
        gap_range = {"urban": (0.0, 3.0), "suburban": (4.0, 20.0), "rural": (20.0, 80.0)}[
            recipe.env
        ]
        for side, edge in ((-1, side_l), (1, side_r)):
            st = rng.uniform(-25, 0)
            while st < 200:
                front = rng.uniform(8, 30)
                depth = rng.uniform(8, 20)
                hgt = rng.uniform(*height_range)
                setback = rng.uniform(*setback_range)
                c = rf.point1(st + front / 2, edge + side * (setback + depth / 2))
                head = rf.heading_deg(st + front / 2)
                col = _jitter(rng, palette[int(rng.integers(0, len(palette)))], 15)
                floors = (
                    int(min(14, max(1, hgt / 3.3)))
                    if recipe.env == "urban"
                    else int(rng.integers(1, 3))
                )
                b = Box(
                    c,
                    (front, depth, hgt),
                    head,
                    col,
                    top_color_bgr=_jitter(rng, (110, 110, 115)),
                    window_bands=floors,
                    window_color_bgr=_jitter(rng, (90, 190, 235), 25)
                    if night and rng.random() < 0.6
                    else _jitter(rng, (80, 70, 60), 20),
                )
                solids.append(Solid(c, (b,), kind="building"))
                sh = _box_shadow(b, sun, 0.55, float(c[2]))
                if sh is not None:
                    shadows.append(sh)
                st += front + rng.uniform(*gap_range)
    # trees, poles
    tree_rate = {"urban": 0.3, "suburban": 0.5, "rural": 0.6}[recipe.env]
    for side, edge in ((-1, side_l), (1, side_r)):
        if recipe.env == "urban":
            spacing = rng.uniform(20, 40)
            for st in np.arange(rng.uniform(-10, 10), 220, spacing):
                base = rf.point1(st, edge - side * 0.6)
                base[2] += 0.12
                ph_m = rng.uniform(6, 9)
                pole = Box(base, (0.18, 0.18, ph_m), 0.0, (120, 120, 125))
                lamp_at = base + np.array([0.0, 0.0, ph_m])
                hh = math.radians(rf.heading_deg(st))
                lamp_at[:2] += np.array([math.cos(hh), -math.sin(hh)]) * (
                    -side * 1.2
                )  # arm over the road
                lamp = Box(lamp_at, (0.5, 1.6, 0.15), rf.heading_deg(st) + 90.0, (90, 90, 95))
                parts: tuple = (pole, lamp)
                if night:
                    parts = (
                        *parts,
                        Billboard(lamp_at - np.array([0.0, 0.0, 0.1]), 0.35, (200, 240, 255)),
                    )
                solids.append(Solid(base, parts, kind="pole"))
        if rng.random() < tree_rate:
            step = rng.uniform(8, 30)
            for st in np.arange(rng.uniform(-10, 10), 240, step):
                if rng.random() < 0.3:
                    continue
                lat = edge + side * rng.uniform(0.5, 8.0 if recipe.env != "urban" else 1.0)
                base = rf.point1(st, lat)
                t, shs = make_tree(rng, base, sun)
                solids.append(t)
                shadows += shs
    # traffic
    for i in range(n):
        c = 0.5 * (offsets[i] + offsets[i + 1])
        st = rng.uniform(8, 40) / max(recipe.traffic_density, 1e-3) ** 0.5
        while st < 130 and recipe.traffic_density > 0:
            if not (inter is not None and inter[0] - 2 < st < inter[1]):
                v, shs = make_vehicle(rng, rf, st, c + rng.normal(0, 0.2), False, sun, night)
                solids.append(v)
                shadows += shs
            st += rng.exponential(25.0 / recipe.traffic_density) + 7
    for j in range(m_opp):
        c = -median - (j + 0.5) * opp_w
        st = rng.uniform(5, 60)
        while st < 160 and recipe.traffic_density > 0:
            v, shs = make_vehicle(rng, rf, st, c + rng.normal(0, 0.2), True, sun, night)
            solids.append(v)
            shadows += shs
            st += rng.exponential(30.0 / recipe.traffic_density) + 8

    sky = recipe.sky_palette[int(rng.integers(0, len(recipe.sky_palette)))]
    scene = Scene(
        carriageway=tuple(bounds),
        other_boundaries=tuple(others),
        surfaces=tuple(surfaces),
        shadows=tuple(shadows),
        solids=tuple(solids),
        ground_color_bgr=ground,
        asphalt_color_bgr=asphalt,
    )
    # lanes present at the camera (station 0): a lane that starts ahead is not there yet
    cam_offsets = offsets[:-1] if (change is not None and not change[1]) else offsets
    return (
        scene,
        rf,
        {
            "lanes": len(cam_offsets) - 1,
            "offsets_m": cam_offsets,
            "sky_bgr": sky,
            "in_intersection": inter is not None and inter[0] < 0 < inter[1],
        },
    )


def place_lateral(
    rng: np.random.Generator, offsets_m: np.ndarray, lane_change_prob: float
) -> tuple[int, float, bool]:
    """Ego lane (uniform), the camera's lateral position (m, right of the left edge) and
    whether the frame straddles a lane line (the camera centre stays in the ego lane)."""
    n = len(offsets_m) - 1
    ego = int(rng.integers(0, n))
    lo, hi = offsets_m[ego], offsets_m[ego + 1]
    w = hi - lo
    straddle = rng.random() < lane_change_prob and n > 1
    if straddle:
        # near a line that has a neighbour lane behind it
        sides = [s for s, ok in ((-1, ego > 0), (1, ego < n - 1)) if ok]
        side = sides[int(rng.integers(0, len(sides)))]
        d = rng.uniform(0.03, 0.7)
        x = (lo + d) if side < 0 else (hi - d)
    else:
        x = lo + w / 2 + rng.uniform(-0.3, 0.3) * w
    return ego, float(x), straddle
