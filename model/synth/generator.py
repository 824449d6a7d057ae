"""Procedural road scenes: fills a :class:`~model.synth.scene.Scene` from a recipe.

The generator lays a reference line (the left edge of the travel carriageway) through
the origin along ``+y`` with random curvature (radius down to ~150 m) and grade, puts
lanes to its right and an optional opposite carriageway to its left, then kerbs,
sidewalks or verges, buildings, trees, poles, traffic, shadows, crosswalks and arrows.
It also places the camera: the ego lane is uniform among the lanes, with lateral offset
and heading noise, and a share of frames straddling a lane line.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from model.synth.look import Look
from model.synth.props import box_shadow, jitter_color, make_tree, make_vehicle
from model.synth.road_frame import RoadFrame, road_frame_along
from model.synth.scene import (
    COLORS_BGR,
    Billboard,
    Box,
    LaneArea,
    LaneBoundary,
    Marking,
    RoadStretch,
    Scene,
    Shadow,
    Solid,
    Surface,
    as_points3,
    offset_polyline,
    section_crossings,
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


@dataclass(frozen=True, slots=True)
class GeneratedScene:
    """A generated scene and the facts the camera placement needs.

    ``offsets_m``: lateral positions of the carriageway boundaries at the camera (station
    0), left to right (a lane that starts ahead is not there yet); ``sky_bgr``: (horizon,
    zenith) colours; ``in_intersection``: the camera stands where markings stop.
    """

    scene: Scene
    road: RoadFrame
    offsets_m: np.ndarray
    sky_bgr: tuple
    in_intersection: bool

    @property
    def lanes(self) -> int:
        return len(self.offsets_m) - 1


@dataclass(frozen=True, slots=True)
class _Layout:
    """The carriageway's cross-section along the road: ``n`` lanes of ``widths`` with
    boundaries at ``offsets`` (lateral, m, from the left edge), an optional intersection
    ``inter`` (start, end stations) where markings stop, an optional lane-count change
    ``change`` (station, True = the rightmost lane ends), and the opposite carriageway."""

    n: int
    widths: np.ndarray
    offsets: np.ndarray
    inter: tuple[float, float] | None
    change: tuple[float, bool] | None
    opposite_lanes: int
    opposite_width: float
    median: float

    @property
    def left_edge(self) -> float:
        if self.opposite_lanes == 0:
            return 0.0
        return -self.median - self.opposite_lanes * self.opposite_width

    def right_edge(self, ss: np.ndarray) -> np.ndarray:
        base = np.full_like(ss, self.offsets[-1])
        if self.change is None:
            return base
        sc, ends = self.change
        t = np.clip((ss - sc) / 40.0, 0, 1)
        share = 1 - t if ends else t
        return self.offsets[-2] + self.widths[-1] * share

    def pieces(self, lo: float, hi: float) -> list[tuple[float, float]]:
        """Station intervals of ``[lo, hi]`` outside the intersection (markings)."""
        if self.inter is None:
            return [(lo, hi)]
        out = []
        if self.inter[0] > lo:
            out.append((lo, min(hi, self.inter[0])))
        if self.inter[1] < hi:
            out.append((max(lo, self.inter[1]), hi))
        return [(a, b) for a, b in out if b - a > 2.0]


def _layout(rng: np.random.Generator, recipe: SceneRecipe) -> _Layout:
    n = int(rng.integers(recipe.lanes_range[0], recipe.lanes_range[1] + 1))
    widths = rng.uniform(*recipe.lane_width_range_m, size=n)
    if rng.random() < 0.6:
        widths[:] = widths[0]
    offsets = np.concatenate([[0.0], np.cumsum(widths)])
    inter = None
    if rng.random() < recipe.in_intersection_prob:
        a = rng.uniform(-22, -3)
        inter = (a, a + rng.uniform(22, 35))
    elif rng.random() < recipe.intersection_prob:
        a = rng.uniform(25, 140)
        inter = (a, a + rng.uniform(20, 35))
    change = None
    if n >= 2 and rng.random() < recipe.lane_count_change_prob:
        change = (rng.uniform(25, 130), rng.random() < 0.5)
    m_opp, median = 0, 0.0
    if rng.random() < recipe.opposite_prob:
        m_opp = int(
            rng.integers(recipe.opposite_lanes_range[0], recipe.opposite_lanes_range[1] + 1)
        )
        if rng.random() < 0.3 and recipe.env != "rural":
            median = float(rng.uniform(1.0, 4.0))
    return _Layout(n, widths, offsets, inter, change, m_opp, float(widths.mean()), median)


class _SceneBuilder:
    """Collects the parts of one generated scene; one method per kind of part."""

    def __init__(self, rng, recipe: SceneRecipe, look: Look, rf: RoadFrame, lay: _Layout):
        self.rng, self.recipe, self.look, self.rf, self.lay = rng, recipe, look, rf, lay
        self.ph = look.photometric
        self.sun = self.ph.sun_dir
        self.night = self.ph.condition == "night"
        self.bounds: list[LaneBoundary] = []
        self.others: list[LaneBoundary] = []
        self.surfaces: list[Surface] = []
        self.shadows: list[Shadow] = []
        self.solids: list[Solid] = []
        self.lanes: list[LaneArea] = []
        self.tunnel_height_m = float(rng.uniform(4.5, 6.5))
        self.asphalt = jitter_color(rng, look.asphalt_bgr, 6)
        self.ground = jitter_color(rng, look.ground_bgr, 10)
        self.mk = {
            "wear": look.wear,
            "phase_m": float(rng.uniform(0, look.dash_m + look.gap_m)),
            "dash_m": look.dash_m,
            "gap_m": look.gap_m,
            "contrast": look.contrast,
        }

    # -- geometry helpers
    def line(self, l_of_s, lo, hi, marking: Marking) -> list[LaneBoundary]:
        s_all = self.rf.s
        out = []
        for a, b in self.lay.pieces(lo, hi):
            ss = np.concatenate([[a], s_all[(s_all > a) & (s_all < b)], [b]])
            out.append(LaneBoundary(self.rf.point(ss, l_of_s(ss)), marking))
        return out

    def strip(self, l0, l1, color, layer, kind, dz=0.0, ss=None):
        ss = self.rf.s if ss is None else ss
        a = self.rf.point(ss, l0)
        b = self.rf.point(ss, l1)
        a[:, 2] += dz
        b[:, 2] += dz
        # both sides are finite (N, 3) float arrays already: no need for strip_polygon's checks
        self.surfaces.append(Surface(np.concatenate([a, b[::-1]]), color, layer, kind))

    def station_poly(self, s0, s1, l0, l1, dz) -> np.ndarray:
        # the strip between (s0..s1, l0) and (s0..s1, l1), in strip_polygon's order
        poly = self.rf.point((s0, s1, s1, s0), (l0, l0, l1, l1))
        poly[:, 2] += dz
        return poly

    # -- the travel carriageway
    def markings(self) -> None:
        lay, look, rng, mk = self.lay, self.look, self.rng, self.mk
        s_all = self.rf.s
        lo_s, hi_s = float(s_all[0]), float(s_all[-1])
        opposite = lay.opposite_lanes > 0
        centre_kind = _pick(rng, look.centre_kinds) if opposite else "solid"
        if not opposite and not look.edge_line:
            centre_kind = "none"
        self.bounds += self.line(
            np.zeros_like,
            lo_s,
            hi_s,
            Marking(
                kind=centre_kind,
                color=look.centre_color if opposite else look.line_color,
                width_m=look.line_width_m,
                **mk,
            ),
        )
        for i in range(1, lay.n):
            lo, hi = lo_s, hi_s
            if i == lay.n - 1 and lay.change is not None:
                sc, ends = lay.change
                lo, hi = (lo_s, sc + 20) if ends else (sc + 20, hi_s)
            self.bounds += self.line(
                lambda ss, o=lay.offsets[i]: np.full_like(ss, o),
                lo,
                hi,
                Marking(kind="dashed", color=look.line_color, width_m=look.line_width_m, **mk),
            )
        edge_kind = "solid" if look.edge_line else "none"
        self.bounds += self.line(
            lay.right_edge,
            lo_s,
            hi_s,
            Marking(kind=edge_kind, color=look.line_color, width_m=look.edge_width_m, **mk),
        )
        # lane areas for the dense lane map (cut at the intersection like the markings)
        for i in range(lay.n):
            for a, b in lay.pieces(lo_s, hi_s):
                ss = np.concatenate([[a], s_all[(s_all > a) & (s_all < b)], [b]])
                left = self.rf.point(ss, np.full_like(ss, lay.offsets[i]))
                right_l = (
                    lay.right_edge(ss) if i == lay.n - 1 else np.full_like(ss, lay.offsets[i + 1])
                )
                right = self.rf.point(ss, right_l)
                self.lanes.append(LaneArea(np.concatenate([left, right[::-1]]), i))

    def opposite(self) -> None:
        lay, look, mk = self.lay, self.look, self.mk
        if lay.opposite_lanes == 0:
            return
        lo_s, hi_s = float(self.rf.s[0]), float(self.rf.s[-1])
        for j in range(1, lay.opposite_lanes):
            o = -lay.median - j * lay.opposite_width
            self.others += self.line(
                lambda ss, o=o: np.full_like(ss, o),
                lo_s,
                hi_s,
                Marking(kind="dashed", color=look.line_color, width_m=look.line_width_m, **mk),
            )
        o = lay.left_edge
        self.others += self.line(
            lambda ss, o=o: np.full_like(ss, o),
            lo_s,
            hi_s,
            Marking(
                kind="solid" if look.edge_line else "none",
                color=look.line_color,
                width_m=look.edge_width_m,
                **mk,
            ),
        )
        if lay.median > 0:
            self.others += self.line(
                lambda ss: np.full_like(ss, -lay.median),
                lo_s,
                hi_s,
                Marking(kind="solid", color=look.centre_color, width_m=look.line_width_m, **mk),
            )

    def road_surface(self) -> None:
        """Asphalt across the layout (both carriageways and a shoulder), the median."""
        lay, rng = self.lay, self.rng
        shoulder = 0.3 if self.recipe.env == "urban" else float(rng.uniform(0.5, 2.5))
        re = lay.right_edge(self.rf.s)
        self.strip(lay.left_edge - shoulder, re + shoulder, self.asphalt, 2, "road")
        if lay.median > 0:
            col = (150, 150, 150) if rng.random() < 0.5 else self.ground
            self.strip(-lay.median + 0.3, -0.3, jitter_color(rng, col, 8), 3, "median", 0.15)
        self._road_edges(lay.left_edge - shoulder, re + shoulder)

    def map_carriageway(self, bounds_pts: list[np.ndarray], stretch: RoadStretch) -> None:
        """A map's carriageway (boundaries (N, 3), left to right) and its opposite lines,
        painted in the look: the map's marking kinds, the look's colours and widths."""
        look, mk = self.look, self.mk
        n = len(bounds_pts)
        for i, (pts, kind) in enumerate(zip(bounds_pts, stretch.markings, strict=True)):
            edge = i in (0, n - 1)
            if edge and not look.edge_line and kind == "solid":
                kind = "none"
            elif not edge and kind == "none":
                # maps leave many lane dividers unpainted ("virtual"); a frame whose lanes
                # cannot be told apart would teach nothing but noise
                kind = "dashed"
            color = (
                look.centre_color if (i == 0 and stretch.other_boundaries_m) else look.line_color
            )
            width = look.edge_width_m if edge else look.line_width_m
            self.bounds.append(
                LaneBoundary(pts, Marking(kind=kind, color=color, width_m=width, **mk))
            )
        for pts, kind in zip(stretch.other_boundaries_m, stretch.other_markings, strict=False):
            self.others.append(
                LaneBoundary(
                    as_points3(pts),
                    Marking(kind=kind, color=look.line_color, width_m=look.line_width_m, **mk),
                )
            )
        self.lanes += [
            LaneArea(strip_polygon(bounds_pts[i], bounds_pts[i + 1]), i) for i in range(n - 1)
        ]

    def map_road_surface(self, left_m: np.ndarray, right_m: np.ndarray, width_m: float) -> None:
        """Asphalt between a map carriageway's outer boundaries (N, 3), widened by a
        random shoulder; ``width_m``: the carriageway's width at the camera."""
        shoulder = float(self.rng.uniform(0.3, 1.5))
        left_s = offset_polyline(left_m, shoulder)
        right_s = offset_polyline(right_m, -shoulder)
        self.surfaces.append(Surface(strip_polygon(left_s, right_s), self.asphalt, 2, "road"))
        self._road_edges(-shoulder, np.full_like(self.rf.s, width_m + shoulder))

    def _road_edges(self, left_m: float, right_m: np.ndarray) -> None:
        # The asphalt's outer edges in the road frame (m, > 0 right of travel), where the
        # roadside starts: the left one constant, the right one per station of ``rf.s``
        # (a lane that ends narrows the road); most parts beyond need only its widest.
        self.edge_left_m = float(left_m)
        self.edge_right_m = np.asarray(right_m, dtype=np.float64)
        self.edge_right_max_m = float(np.max(self.edge_right_m))

    # -- beside the road
    def roadside(self) -> None:
        """Kerbs, sidewalks, verges, gravel, barriers, guard rails or walls, then terrain.
        Sets ``side_l``/``side_r``: the lateral limits of the roadside (objects beyond)."""
        style = self.look.roadside
        if style == "env":
            style = {"urban": "curb", "suburban": "suburb", "rural": "gravel"}[self.recipe.env]
        rng, L, R = self.rng, self.edge_left_m, self.edge_right_m
        ground = self.ground
        if style in ("curb", "suburb"):
            sidewalk = rng.uniform(2.5, 6.0) if style == "curb" else rng.uniform(1.5, 3.0)
            verge = 0.0 if style == "curb" else float(rng.uniform(1.0, 4.0))
            walk_col = jitter_color(
                rng, [(150, 155, 160), (120, 130, 150), (170, 170, 165)][rng.integers(0, 3)], 10
            )
            kerb_col = jitter_color(rng, (185, 185, 185), 10)
            self.strip(L - 0.25, L, kerb_col, 4, "kerb", 0.05)
            self.strip(R, R + 0.25, kerb_col, 4, "kerb", 0.05)
            if verge > 0:
                self.strip(L - 0.25 - verge, L - 0.25, ground, 1, "verge", 0.12)
                self.strip(R + 0.25, R + 0.25 + verge, ground, 1, "verge", 0.12)
            self.strip(L - 0.25 - verge - sidewalk, L - 0.25 - verge, walk_col, 1, "sidewalk", 0.12)
            self.strip(R + 0.25 + verge, R + 0.25 + verge + sidewalk, walk_col, 1, "sidewalk", 0.12)
            side_l = L - 0.25 - verge - sidewalk
            side_r = R + 0.25 + verge + sidewalk
            self.strip(side_l - 40, side_l, ground, 0, "terrain", 0.12)
            self.strip(side_r, side_r + 40, ground, 0, "terrain", 0.12)
            if style == "suburb" and verge >= 1.2:
                self._verge_trees(L - 0.25 - verge / 2, float(np.max(R)) + 0.25 + verge / 2)
        elif style == "gravel":
            gravel = jitter_color(rng, (110, 125, 135), 10)
            self.strip(L - 1.2, L, gravel, 1, "gravel")
            self.strip(R, R + 1.2, gravel, 1, "gravel")
            self.strip(L - 60, L - 1.2, ground, 0, "verge")
            self.strip(R + 1.2, R + 60, ground, 0, "verge")
            side_l, side_r = L - 1.2, R + 1.2
        else:  # grass, bare, barrier, guardrail, wall: ground right at the road's edge
            self.strip(L - 60, L, ground, 0, "verge")
            self.strip(R, R + 60, ground, 0, "verge")
            side_l, side_r = L - 0.5, R + 0.5
            if style in ("barrier", "guardrail", "wall"):
                self._rails(style)
            if style == "wall":  # objects stand beyond the walls
                side_l, side_r = L - 0.7, self.edge_right_max_m + 0.7
        self.side_l, self.side_r = float(side_l), float(np.max(side_r))

    def _verge_trees(self, left_m: float, right_m: float) -> None:
        rng = self.rng
        for side, edge in ((-1, left_m), (1, right_m)):
            for st in np.arange(rng.uniform(-10, 10), 220, rng.uniform(12, 25)):
                base = self.rf.point1(st, edge + side * rng.normal(0, 0.2))
                base[2] += 0.12
                t, shs = make_tree(rng, base, self.sun, big=rng.random() < 0.8)
                self.solids.append(t)
                self.shadows += shs

    def _rails(self, style: str) -> None:
        """Concrete barriers, guard rails or walls along both road edges, in pieces that
        follow the curve (one box per piece, so painter's order stays right)."""
        rng = self.rng
        col = {
            "barrier": jitter_color(rng, (165, 168, 170), 20),
            "guardrail": jitter_color(rng, (175, 178, 180), 15),
            "wall": jitter_color(rng, tuple(int(v) for v in rng.integers(70, 200, 3)), 10),
        }[style]
        wall_h = self.tunnel_height_m if self.look.tunnel else float(rng.uniform(2.5, 6.0))
        height = {"barrier": 0.8, "guardrail": 0.3, "wall": wall_h}[style]
        lift = 0.45 if style == "guardrail" else 0.0
        thick = {"barrier": 0.5, "guardrail": 0.08, "wall": 0.4}[style]
        piece = 6.0 if style != "wall" else 8.0
        sides = [(-1, self.edge_left_m - 0.3), (1, self.edge_right_max_m + 0.3)]
        if self.lay.opposite_lanes and rng.random() < 0.5:
            sides = sides[1:]  # only the right edge: the left one is the opposite carriageway
        for side, edge in sides:
            for st in np.arange(-10.0, 160.0, piece):
                c = self.rf.point1(st + piece / 2, edge + side * thick / 2)
                c[2] += lift
                head = self.rf.heading_deg(st + piece / 2)
                parts: tuple = (Box(c, (piece + 0.05, thick, height), head, col),)
                if style == "guardrail":
                    post = self.rf.point1(st, edge + side * 0.1)
                    parts = (Box(post, (0.1, 0.1, 0.75), head, (90, 90, 95)), *parts)
                self.solids.append(Solid(c, parts, kind=style))

    # -- on the road
    def road_details(self) -> None:
        lay, rng, rf, look = self.lay, self.rng, self.rf, self.look
        paint = COLORS_BGR[look.line_color]
        inter = lay.inter
        if inter is not None:
            a, b = inter
            for l0, l1 in (
                (self.side_l - 60, self.edge_left_m),
                (self.edge_right_max_m, self.side_r + 60),
            ):
                pa = rf.point(np.full(2, a + 2), np.array([l0, l1]))
                pb = rf.point(np.full(2, b - 2), np.array([l0, l1]))
                poly = np.stack([pa[0], pa[1], pb[1], pb[0]])
                poly[:, 2] += 0.13
                self.surfaces.append(Surface(poly, self.asphalt, 5, "crossing"))
            if a > 3:  # stop line before the intersection
                re0 = float(lay.right_edge(np.zeros(1))[0])
                sl = self.station_poly(a - 4.4, a - 4.0, 0.2, re0 - 0.1, 0.012)
                self.surfaces.append(Surface(sl, paint, 6, "stop_line"))
        if (inter is not None and inter[0] > 3 and rng.random() < 0.8) or (
            rng.random() < self.recipe.crosswalk_prob
        ):
            st = inter[0] - 3.5 if inter is not None and inter[0] > 3 else rng.uniform(15, 120)
            for l0 in np.arange(lay.left_edge + 0.3, lay.offsets[-1] - 0.3, 1.0):
                q = self.station_poly(st - 3.5, st, l0, l0 + 0.5, 0.013)
                self.surfaces.append(Surface(q, paint, 6, "crosswalk"))
        if rng.random() < self.recipe.arrow_prob:
            st = rng.uniform(12, 60)
            for i in range(lay.n):
                c = 0.5 * (lay.offsets[i] + lay.offsets[i + 1])
                shaft = self.station_poly(st, st + 3.0, c - 0.08, c + 0.08, 0.013)
                head = np.stack(
                    [
                        rf.point(st + 3.0, c - 0.45)[0],
                        rf.point(st + 4.6, c)[0],
                        rf.point(st + 3.0, c + 0.45)[0],
                    ]
                )
                head[:, 2] += 0.013
                for poly in (shaft, head):
                    self.surfaces.append(Surface(poly, paint, 6, "arrow"))
        if look.tyre_tracks > 0:  # wheel paths: darker (or polished) bands along each lane
            d = int(look.tyre_tracks) * (1 if rng.random() < 0.8 else -1)
            dark = jitter_color(rng, tuple(min(max(int(c) - d, 0), 255) for c in self.asphalt), 3)
            for i in range(lay.n):
                c = 0.5 * (lay.offsets[i] + lay.offsets[i + 1])
                for off in (-0.85, 0.85):
                    self.strip(c + off - 0.3, c + off + 0.3, dark, 3, "wheel_path", 0.003)
        for _ in range(look.patches):  # repair patches
            st = rng.uniform(5, 120)
            l0 = rng.uniform(lay.left_edge, lay.offsets[-1] - 1)
            poly = strip_polygon(
                rf.point(np.array([st, st + rng.uniform(2, 15)]), np.full(2, l0)),
                rf.point(
                    np.array([st, st + rng.uniform(2, 15)]), np.full(2, l0 + rng.uniform(0.6, 3))
                ),
            )
            poly[:, 2] += 0.005
            self.surfaces.append(Surface(poly, jitter_color(rng, self.asphalt, 20), 3, "patch"))
        if look.slab_m > 0:  # concrete slab joints across the carriageway
            joint = tuple(int(c * 0.6) for c in self.asphalt)
            re0 = self.edge_right_max_m
            for st in np.arange(rng.uniform(0, look.slab_m), 120.0, look.slab_m):
                q = self.station_poly(st, st + 0.04, self.edge_left_m, re0, 0.004)
                self.surfaces.append(Surface(q, joint, 3, "joint"))

    # -- surroundings
    def surroundings(self) -> None:
        mode = self.look.surroundings
        if self.look.tunnel:
            self._tunnel()
            return
        if mode == "none":
            return
        if mode == "distractors":
            self._distractors()
            if self.rng.random() < 0.5:
                self._trees_poles()
            return
        self._buildings()
        self._trees_poles()

    def _buildings(self) -> None:
        rng, rf, env = self.rng, self.rf, self.recipe.env
        palette = self.look.building_palette
        if env == "rural" and rng.random() >= 0.3:
            return
        setback_range = {"urban": (0.0, 2.0), "suburban": (4.0, 15.0), "rural": (10.0, 40.0)}[env]
        height_range = {"urban": (8.0, 60.0), "suburban": (4.0, 10.0), "rural": (3.0, 7.0)}[env]
        gap_range = {"urban": (0.0, 3.0), "suburban": (4.0, 20.0), "rural": (20.0, 80.0)}[env]
        for side, edge in ((-1, self.side_l), (1, self.side_r)):
            st = rng.uniform(-25, 0)
            while st < 200:
                front = rng.uniform(8, 30)
                depth = rng.uniform(8, 20)
                hgt = rng.uniform(*height_range)
                setback = rng.uniform(*setback_range)
                c = rf.point1(st + front / 2, edge + side * (setback + depth / 2))
                head = rf.heading_deg(st + front / 2)
                col = jitter_color(rng, _pick(rng, palette), 15)
                floors = (
                    int(min(14, max(1, hgt / 3.3))) if env == "urban" else int(rng.integers(1, 3))
                )
                lit = self.night and rng.random() < 0.6
                b = Box(
                    c,
                    (front, depth, hgt),
                    head,
                    col,
                    top_color_bgr=jitter_color(rng, (110, 110, 115)),
                    window_bands=floors,
                    window_color_bgr=jitter_color(rng, (90, 190, 235), 25)
                    if lit
                    else jitter_color(rng, (80, 70, 60), 20),
                )
                self.solids.append(Solid(c, (b,), kind="building"))
                sh = box_shadow(b, self.sun, 0.55, float(c[2]))
                if sh is not None:
                    self.shadows.append(sh)
                st += front + rng.uniform(*gap_range)

    def _trees_poles(self) -> None:
        rng, rf, env = self.rng, self.rf, self.recipe.env
        tree_rate = {"urban": 0.3, "suburban": 0.5, "rural": 0.6}[env]
        for side, edge in ((-1, self.side_l), (1, self.side_r)):
            if env == "urban":
                spacing = rng.uniform(20, 40)
                for st in np.arange(rng.uniform(-10, 10), 220, spacing):
                    base = rf.point1(st, edge - side * 0.6)
                    base[2] += 0.12
                    ph_m = rng.uniform(6, 9)
                    head = rf.heading_deg(st)
                    pole = Box(base, (0.18, 0.18, ph_m), 0.0, (120, 120, 125))
                    # the lamp's arm, in plain floats in the order of the array expressions
                    # (base + up * ph_m, then across by the arm): the same results
                    hh = math.radians(head)
                    bx, by, bz = base.tolist()
                    arm = -side * 1.2
                    lx, ly, lz = (
                        bx + 0.0 + math.cos(hh) * arm,
                        by + 0.0 - math.sin(hh) * arm,
                        bz + ph_m,
                    )
                    lamp = Box(np.array((lx, ly, lz)), (0.5, 1.6, 0.15), head + 90.0, (90, 90, 95))
                    parts: tuple = (pole, lamp)
                    if self.night:
                        glow_at = np.array((lx - 0.0, ly - 0.0, lz - 0.1))
                        glow = Billboard(glow_at, 0.35, (200, 240, 255))
                        parts = (*parts, glow)
                    self.solids.append(Solid(base, parts, kind="pole"))
            if rng.random() < tree_rate:
                step = rng.uniform(8, 30)
                for st in np.arange(rng.uniform(-10, 10), 240, step):
                    if rng.random() < 0.3:
                        continue
                    lat = edge + side * rng.uniform(0.5, 8.0 if env != "urban" else 1.0)
                    t, shs = make_tree(rng, rf.point1(st, lat), self.sun)
                    self.solids.append(t)
                    self.shadows += shs

    def _distractors(self) -> None:
        """Random boxes, discs and ground shapes of any colour off the road: things a
        model must learn to ignore (signs, hoardings, parked things, crops, graffiti)."""
        rng, rf = self.rng, self.rf
        for _ in range(self.look.distractors):
            side = -1 if rng.random() < 0.5 else 1
            edge = self.side_l if side < 0 else self.side_r
            st = float(rng.uniform(-5, 150))
            lat = edge + side * float(rng.uniform(0.5, 25.0))
            col = tuple(int(v) for v in rng.integers(0, 256, 3))
            base = rf.point1(st, lat)
            u = rng.random()
            if u < 0.45:
                size = (
                    float(rng.uniform(0.3, 12)),
                    float(rng.uniform(0.2, 6)),
                    float(rng.uniform(0.3, 9)),
                )
                lift = float(rng.uniform(0, 3)) if rng.random() < 0.3 else 0.0
                c = base + np.array([0.0, 0.0, lift])
                head = rf.heading_deg(st) + float(rng.uniform(-90, 90))
                self.solids.append(
                    Solid(
                        c,
                        (Box(c, size, head, col, window_bands=int(rng.integers(0, 4))),),
                        kind="distractor",
                    )
                )
            elif u < 0.75:
                r = float(rng.uniform(0.3, 4.0))
                c = base + np.array([0.0, 0.0, r + float(rng.uniform(0, 4))])
                self.solids.append(Solid(c, (Billboard(c, r, col),), kind="distractor"))
            else:  # a ground shape (crop field, car park, graffiti on the verge)
                k = int(rng.integers(3, 7))
                ang = np.sort(rng.uniform(0, 2 * np.pi, k))
                rad = rng.uniform(1.0, 12.0, k)
                poly = np.stack(
                    [
                        base[0] + rad * np.cos(ang),
                        base[1] + rad * np.sin(ang),
                        np.full(k, base[2] + 0.02),
                    ],
                    axis=1,
                )
                self.surfaces.append(Surface(poly, col, 1, "distractor"))

    def _tunnel(self) -> None:
        """Walls (from :meth:`roadside`, forced by the look), a ceiling and lamps."""
        rng, rf = self.rng, self.rf
        L, R = self.edge_left_m - 0.5, self.edge_right_max_m + 0.5
        h = self.tunnel_height_m
        ceil = jitter_color(rng, (55, 55, 60), 15)
        ss = np.arange(-10.0, 200.0, 4.0)
        a, b = rf.point(ss, np.full_like(ss, L)), rf.point(ss, np.full_like(ss, R))
        a[:, 2] += h
        b[:, 2] += h
        self.surfaces.append(Surface(np.concatenate([a, b[::-1]]), ceil, 9, "ceiling"))
        lamp_lat = float(rng.uniform(L + 0.5, R - 0.5))
        col = (180, 230, 255) if rng.random() < 0.6 else (240, 240, 240)
        for st in np.arange(rng.uniform(0, 6), 200.0, float(rng.uniform(6, 15))):
            c = rf.point1(st, lamp_lat)
            c[2] += h - 0.1
            self.solids.append(
                Solid(c, (Box(c, (1.2, 0.25, 0.08), rf.heading_deg(st), col),), kind="lamp")
            )

    def traffic(self) -> None:
        rng, lay, dens = self.rng, self.lay, self.recipe.traffic_density
        inter = lay.inter
        for i in range(lay.n):
            c = 0.5 * (lay.offsets[i] + lay.offsets[i + 1])
            st = rng.uniform(8, 40) / max(dens, 1e-3) ** 0.5
            while st < 130 and dens > 0:
                if not (inter is not None and inter[0] - 2 < st < inter[1]):
                    v, shs = make_vehicle(
                        rng, self.rf, st, c + rng.normal(0, 0.2), False, self.sun, self.night
                    )
                    self.solids.append(v)
                    self.shadows += shs
                st += rng.exponential(25.0 / dens) + 7
        for j in range(lay.opposite_lanes):
            c = -lay.median - (j + 0.5) * lay.opposite_width
            st = rng.uniform(5, 60)
            while st < 160 and dens > 0:
                v, shs = make_vehicle(
                    rng, self.rf, st, c + rng.normal(0, 0.2), True, self.sun, self.night
                )
                self.solids.append(v)
                self.shadows += shs
                st += rng.exponential(30.0 / dens) + 8

    def scene(self) -> Scene:
        return Scene(
            carriageway=tuple(self.bounds),
            other_boundaries=tuple(self.others),
            surfaces=tuple(self.surfaces),
            shadows=tuple(self.shadows),
            solids=tuple(self.solids),
            ground_color_bgr=self.ground,
            asphalt_color_bgr=self.asphalt,
            lanes=tuple(self.lanes),
        )


def make_scene(rng: np.random.Generator, recipe: SceneRecipe, look: Look) -> GeneratedScene:
    """A random scene of ``recipe`` painted in ``look`` (see the module docstring)."""
    rf = make_reference(rng, recipe)
    lay = _layout(rng, recipe)
    b = _SceneBuilder(rng, recipe, look, rf, lay)
    b.markings()
    b.opposite()
    b.road_surface()
    b.roadside()
    b.road_details()
    b.surroundings()
    b.traffic()
    # lanes present at the camera (station 0): a lane that starts ahead is not there yet
    starts_ahead = lay.change is not None and not lay.change[1]
    cam_offsets = lay.offsets[:-1] if starts_ahead else lay.offsets
    return GeneratedScene(
        scene=b.scene(),
        road=rf,
        offsets_m=cam_offsets,
        sky_bgr=look.sky_bgr,
        in_intersection=lay.inter is not None and lay.inter[0] < 0 < lay.inter[1],
    )


def _pick(rng, seq):
    return seq[int(rng.integers(0, len(seq)))]


def place_lateral(
    rng: np.random.Generator,
    offsets_m: np.ndarray,
    lane_change_prob: float,
    *,
    ego: int | None = None,
) -> tuple[int, float, bool]:
    """Ego lane (uniform unless ``ego`` is given), the camera's lateral position (m, right
    of the left edge) and whether the frame straddles a lane line (the camera centre
    stays in the ego lane)."""
    n = len(offsets_m) - 1
    ego = int(rng.integers(0, n)) if ego is None else int(np.clip(ego, 0, n - 1))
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


def _lateral_at(rf: RoadFrame, points_m: np.ndarray) -> float:
    """Signed lateral offset in ``rf``'s convention (m, > 0 right of travel) at station 0
    where the polyline ``points_m`` crosses the cross-section there (the crossing nearest
    the reference line; the nearest vertex if it does not cross)."""
    c = rf.point1(0.0, 0.0)[:2]
    h = math.radians(rf.heading_deg(0.0))
    d = np.array([math.sin(h), math.cos(h)])
    left, _, _ = section_crossings(points_m, c, d)
    if len(left):
        return float(-left[np.argmin(np.abs(left))])
    rel = np.asarray(points_m, dtype=np.float64)[:, :2] - c
    along, lat = rel @ d, rel @ np.array([math.cos(h), -math.sin(h)])
    return float(lat[int(np.argmin(np.hypot(along, lat)))])


def make_map_scene(
    rng: np.random.Generator, recipe: SceneRecipe, look: Look, stretch: RoadStretch
) -> GeneratedScene:
    """A scene of a real map's carriageway (``stretch``) painted in ``look``.

    The carriageway (boundaries, their marking kinds, lane areas) and the road surface
    follow the map's polylines exactly; the markings take the look's colours, widths,
    dash pattern, wear and contrast. Roadside, surroundings and traffic are laid along a
    road frame that follows the left boundary, at the lateral offsets found at the pose.
    ``offsets_m`` are the boundaries' offsets at the pose from the left boundary.
    """
    bounds_pts = [as_points3(b) for b in stretch.boundaries_m]
    rf = road_frame_along(bounds_pts[0], np.asarray(stretch.position_m, dtype=np.float64))
    offsets = np.array([_lateral_at(rf, b) for b in bounds_pts])
    offsets = np.maximum.accumulate(offsets - offsets[0])
    widths = np.maximum(np.diff(offsets), 2.0)
    offsets = np.concatenate([[0.0], np.cumsum(widths)])
    lay = _Layout(len(widths), widths, offsets, None, None, 0, float(widths.mean()), 0.0)
    b = _SceneBuilder(
        rng, replace(recipe, traffic_density=recipe.traffic_density * 0.5), look, rf, lay
    )
    b.map_carriageway(bounds_pts, stretch)
    b.map_road_surface(bounds_pts[0], bounds_pts[-1], float(offsets[-1]))
    b.roadside()
    b.road_details()
    b.surroundings()
    b.traffic()
    return GeneratedScene(
        scene=b.scene(),
        road=rf,
        offsets_m=offsets,
        sky_bgr=look.sky_bgr,
        in_intersection=False,
    )
