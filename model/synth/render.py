"""Rasteriser for :class:`~model.synth.scene.Scene`.

Approach (fast on one CPU core): ground polygons are clipped against the near plane,
projected with the pinhole model and filled with ``cv2.fillPoly`` in layer order;
markings become thin ground quads; solids are drawn far to near (painter's order) as
back-face-culled, sun-shaded box faces and camera-facing discs; lighting and sensor
effects are applied vectorised on the whole frame (:mod:`model.synth.photometric`).

Labels come from the geometry (:mod:`model.synth.labels`); with ``dense=True`` the
same pass also draws the dense lane map into the labels (lane areas, then markings,
then objects and the car's body as occluders), so it matches the image pixel for pixel.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import cv2
import numpy as np

from model.synth.camera import Camera
from model.synth.labels import (
    LANE_MARK,
    LANE_OFF,
    FrameLabels,
    frame_labels,
    lane_value,
    project_boundaries,
)
from model.synth.photometric import Photometric, apply_sensor, noise_window, smooth_noise
from model.synth.scene import COLORS_BGR, Box, Scene

NEAR_M = 0.25
_SHIFT = 4  # cv2 sub-pixel bits
_SCALE = float(1 << _SHIFT)


def _clip(a, lo, hi):
    """``np.clip(a, lo, hi)``, the same values (clip is minimum of maximum), without its
    Python dispatch, which costs several times the work on a frame's small arrays."""
    return np.minimum(np.maximum(a, lo), hi)


@dataclass(frozen=True, slots=True)
class Cockpit:
    """The camera car's own body, in the vehicle frame relative to the camera
    (``x`` right, ``y`` forward, ``z`` up, metres), drawn over the scene.

    ``hood_front_m``: how far ahead the hood's front edge is; ``hood_drop_m``: how far
    below the camera it is. ``pillar_y_m``: how far ahead the windscreen base is (where
    the hood ends, the A-pillars stand and the dashboard begins; the dashboard is always
    drawn, in ``dash_color_bgr``, so no road shows below the car's body);
    ``pillar_x_m``: the A-pillars' lateral positions (empty: none); ``top_band_m``:
    height above the camera of the windscreen's upper edge (``None``: not drawn).
    """

    hood_front_m: float = 2.0
    hood_drop_m: float = 0.45
    hood_width_m: float = 1.7
    hood_color_bgr: tuple[int, int, int] = (60, 60, 70)
    pillar_x_m: tuple[float, ...] = ()
    pillar_y_m: float = 0.6
    dash_color_bgr: tuple[int, int, int] = (30, 30, 32)
    top_band_m: float | None = None
    center_x_m: float = 0.0


# --------------------------------------------------------------------------------------
# projection helpers


def clip_polygon_near(pc: np.ndarray, near: float = NEAR_M) -> np.ndarray | None:
    """Sutherland-Hodgman clip of a camera-frame polygon (N, 3) against ``z >= near``."""
    if len(pc) <= _FEW_VERTICES:
        return _clip_few_near(pc, near)
    return _clip_near_arrays(pc, near)


def _clip_near_arrays(pc: np.ndarray, near: float) -> np.ndarray | None:
    """:func:`clip_polygon_near` in array operations (any polygon)."""
    inside = pc[:, 2] >= near
    if inside.all():
        return pc
    if not inside.any():
        return None
    nxt = np.concatenate([pc[1:], pc[:1]])
    nin = np.concatenate([inside[1:], inside[:1]])
    cross = inside != nin
    dz = nxt[:, 2] - pc[:, 2]
    t = np.where(cross, (near - pc[:, 2]) / np.where(dz == 0, 1.0, dz), 0.0)
    inter = pc + t[:, None] * (nxt - pc)
    pts = np.stack([pc, inter], axis=1).reshape(-1, 3)
    keep = np.stack([inside, cross], axis=1).reshape(-1)
    out = pts[keep]
    return out if len(out) >= 3 else None


_FEW_VERTICES = 8  # up to this many, clip_polygon_near computes in plain floats


def _clip_few_near(pc: np.ndarray, near: float) -> np.ndarray | None:
    """:func:`clip_polygon_near` of a small polygon in plain floats: the same operations
    on each vertex and edge as the array code (IEEE-identical results)."""
    pts = pc.tolist()
    inside = [p[2] >= near for p in pts]
    if all(inside):
        return pc
    if not any(inside):
        return None
    out = []
    n = len(pts)
    for k in range(n):
        p, q = pts[k], pts[(k + 1) % n]
        if inside[k]:
            out.append(p)
        if inside[k] != inside[(k + 1) % n]:
            dz = q[2] - p[2]
            t = (near - p[2]) / (dz if dz != 0 else 1.0)
            out.append(
                [p[0] + t * (q[0] - p[0]), p[1] + t * (q[1] - p[1]), p[2] + t * (q[2] - p[2])]
            )
    return np.array(out) if len(out) >= 3 else None


def _to_px(cam: Camera, pc: np.ndarray) -> np.ndarray:
    uv = pc @ cam.K.T
    px = uv[:, :2] / uv[:, 2:3]
    return _clip(px * _SCALE, -2e7, 2e7).astype(np.int32)


def _fill(img: np.ndarray, cam: Camera, pts_world: np.ndarray, color) -> bool:
    pc = clip_polygon_near(cam.to_camera(pts_world))
    if pc is None:
        return False
    cv2.fillPoly(img, [_to_px(cam, pc)], color, lineType=cv2.LINE_8, shift=_SHIFT)
    return True


def _fill_convex_batch(img: np.ndarray, cam: Camera, polys: list[np.ndarray], colors: list) -> None:
    """Fill convex world polygons (each (n_i, 3)) in order, projecting them in one go."""
    if not polys:
        return
    lens = [len(p) for p in polys]
    pc = cam.to_camera(np.concatenate(polys))
    front = pc[:, 2] >= NEAR_M
    uv = pc @ cam.K.T
    px = _clip(uv[:, :2] / np.maximum(uv[:, 2:3], 1e-6) * _SCALE, -2e7, 2e7).astype(np.int32)
    starts = np.cumsum([0, *lens[:-1]])
    n_front = np.add.reduceat(front, starts).tolist()  # vertices in front, per polygon
    start = 0
    fill = cv2.fillConvexPoly
    for n, nf, col in zip(lens, n_front, colors, strict=True):
        sl = slice(start, start + n)
        start += n
        if nf == n:
            fill(img, px[sl], col, cv2.LINE_8, _SHIFT)
        elif nf:
            c = clip_polygon_near(pc[sl])
            if c is not None:
                cv2.fillPoly(img, [_to_px(cam, c)], col, lineType=cv2.LINE_8, shift=_SHIFT)


# --------------------------------------------------------------------------------------
# markings


def _resample_at(table: np.ndarray, s: np.ndarray, at: np.ndarray) -> np.ndarray:
    """Rows of ``table`` (N, C), given at arc lengths ``s`` (N,), linearly interpolated
    at the arc lengths ``at`` (K,) (clamped to the ends), (K, C)."""
    i = _clip(np.searchsorted(s, at, side="right") - 1, 0, len(s) - 2)
    ds = np.maximum(s[i + 1] - s[i], 1e-12)
    t = _clip((at - s[i]) / ds, 0.0, 1.0)[:, None]
    return table[i] + t * (table[i + 1] - table[i])


def _stripes(m) -> list[tuple[float, str]]:
    """The painted stripes of a marking: ``(lateral offset in m, "solid" | "dashed")``."""
    half = m.gap_double_m / 2
    if m.kind == "double_solid":
        return [(-half, "solid"), (half, "solid")]
    if m.kind == "solid_dashed":
        return [(-half, "solid"), (half, "dashed")]
    if m.kind == "dashed_solid":
        return [(-half, "dashed"), (half, "solid")]
    return [(0.0, m.kind)]


def _scene_paint(boundaries) -> tuple[list, np.ndarray, np.ndarray, np.ndarray]:
    """Paint of all ``boundaries`` at once, as ground quads lifted 1 cm above the road.

    Returns unworn solid stripes as ``[(polygon (n, 3), colour, fade)]`` and all dashes
    and worn pieces as quads (Q, 4, 3) with paint colours (Q, 3) and fades (Q,). Arc
    lengths, normals and the resampling of all pieces are computed in a few array
    operations over the concatenated polylines. The wear pattern of a boundary is seeded
    from its geometry, so it is a property of the scene.
    """
    bs = [b for b in boundaries if b.marking.kind != "none"]
    if not bs:
        return [], np.zeros((0, 4, 3)), np.zeros((0, 3)), np.zeros(0)
    pl = _Polylines([b.points_m for b in bs])
    totals = pl.s_loc[pl.last].tolist()
    strips: list = []
    at0, at1, pieces = [], [], []  # stations of the pieces; per stripe (k, off, hw, col, fade, n)
    for k, b in enumerate(bs):
        m = b.marking
        col = COLORS_BGR[m.color]
        fade = 1.0 - (1.0 - 0.55 * m.wear) * m.contrast
        rng = None
        for off, kind in _stripes(m):
            if kind == "solid" and m.wear == 0:
                strips.append((pl.stripe(k, off, m.width_m), col, fade))
                continue
            starts, ends, rng = _paint_pieces(b, kind, totals[k], rng)
            if len(starts):
                at0.append(starts)
                at1.append(ends)
                pieces.append((k * 1e6, off, m.width_m / 2, col, fade, len(starts)))
    if not at0:
        return strips, np.zeros((0, 4, 3)), np.zeros((0, 3)), np.zeros(0)
    # per-piece values of each stripe, repeated in one go; the global arc length is
    # boundary k's station shifted by k * 1e6 m
    shift, offs, hws, cols, fades, counts = zip(*pieces, strict=True)
    q = pl.quads(
        np.concatenate(at0) + np.repeat(shift, counts),
        np.concatenate(at1) + np.repeat(shift, counts),
        np.repeat(offs, counts),
        np.repeat(hws, counts),
    )
    cols = np.repeat(np.asarray(cols, np.float64), counts, axis=0)
    return strips, q, cols, np.repeat(fades, counts).astype(np.float64)


class _Polylines:
    """Several polylines (each ``(n, 3)`` m) concatenated: vertex ``first`` / ``last``
    index and polyline ``bid`` of each vertex, arc length ``s_loc`` within its polyline
    and right normals ``nrm`` averaged at interior vertices (``scene.polyline_normals``
    negated)."""

    def __init__(self, lines) -> None:
        lens = np.array([len(p) for p in lines], dtype=np.int64)
        first = np.concatenate([[0], np.cumsum(lens)[:-1]])
        last = first + lens - 1
        P = np.concatenate([np.asarray(p, dtype=np.float64) for p in lines])
        d = np.diff(P[:, :2], axis=0)
        seg = np.sqrt((d * d).sum(1))
        seg[last[:-1]] = 0.0  # no segment joins two boundaries
        cum = np.concatenate([[0.0], np.cumsum(seg)])
        bid = np.repeat(np.arange(len(lines)), lens)
        d = d / np.maximum(seg, 1e-12)[:, None]
        dprev = np.concatenate([d[:1], d])
        dnext = np.concatenate([d, d[-1:]])
        t = dprev + dnext
        t[first] = dnext[first]
        t[last] = dprev[last]
        t /= np.maximum(np.sqrt((t * t).sum(1)), 1e-12)[:, None]
        self.P, self.first, self.last, self.bid = P, first, last, bid
        self.s_loc = cum - cum[first][bid]
        self.nrm = np.stack([t[:, 1], -t[:, 0]], axis=1)

    def stripe(self, k: int, off: float, width_m: float) -> np.ndarray:
        """The whole of polyline ``k`` as a stripe ``width_m`` wide, ``off`` m right of it,
        lifted 1 cm: one polygon (2n, 3)."""
        sl = slice(self.first[k], self.last[k] + 1)
        a = self.P[sl].copy()
        c = self.P[sl].copy()
        a[:, :2] += self.nrm[sl] * (off - width_m / 2)
        c[:, :2] += self.nrm[sl] * (off + width_m / 2)
        a[:, 2] += 0.01
        c[:, 2] += 0.01
        return np.concatenate([a, c[::-1]])

    def quads(self, at0: np.ndarray, at1: np.ndarray, off: np.ndarray, hw: np.ndarray):
        """Quads (Q, 4, 3) from global stations ``at0`` to ``at1`` (polyline ``k``'s
        stations shifted by ``k * 1e6`` m), ``off`` right of the line, ``hw`` half wide,
        lifted 1 cm."""
        s_glob = self.s_loc + self.bid * 1e6
        k = len(at0)
        r = _resample_at(
            np.concatenate([self.P, self.nrm], axis=1), s_glob, np.concatenate([at0, at1])
        )  # x, y, z, nx, ny at all starts, then all ends
        pz = r[:, 2] + 0.01
        nn = r[:, 3:5] / np.maximum(np.sqrt((r[:, 3:5] ** 2).sum(1)), 1e-12)[:, None]
        lo = r[:, :2] + nn * np.tile(off - hw, 2)[:, None]
        hi = r[:, :2] + nn * np.tile(off + hw, 2)[:, None]
        q = np.empty((k, 4, 3))
        q[:, 0, :2], q[:, 1, :2], q[:, 2, :2], q[:, 3, :2] = lo[:k], lo[k:], hi[k:], hi[:k]
        q[:, 0, 2], q[:, 1, 2], q[:, 2, 2], q[:, 3, 2] = pz[:k], pz[k:], pz[k:], pz[:k]
        return q


def _paint_pieces(b, kind: str, total: float, rng):
    """``(starts, ends, rng)``: stations (m) of the painted pieces of one stripe of
    boundary ``b`` (dashes, or 4 m pieces of a worn solid line), worn ones dropped.
    ``rng`` is the boundary's wear generator, seeded from its geometry on first use
    (None until then) and shared by its stripes."""
    m = b.marking
    if kind == "dashed":
        period = m.dash_m + m.gap_m
        k0 = math.floor(-m.phase_m / period)
        starts = m.phase_m + period * np.arange(k0, k0 + int(total / period) + 2)
        ends = np.minimum(starts + m.dash_m, total)
        starts = np.minimum(np.maximum(starts, 0.0), total)
        ends = np.maximum(ends, 0.0)
    else:
        n = max(1, int(math.ceil(total / 4.0)))
        edges = np.linspace(0.0, total, n + 1)
        starts, ends = edges[:-1], edges[1:]
    ok = ends - starts > 0.05
    starts, ends = starts[ok], ends[ok]
    if m.wear > 0 and len(starts):
        if rng is None:
            seed = int(abs(float(b.points_m[:, :2].sum())) * 1000) % (2**32)
            rng = np.random.default_rng(seed)
        keep = rng.random(len(starts)) >= 0.6 * m.wear
        starts, ends = starts[keep], ends[keep]
    return starts, ends, rng


class _GroundArrays:
    """Ground polygons and paint of a scene as arrays (built once per scene).

    ``pts`` (N, 3) holds the vertices of all ground polygons in drawing order (surfaces
    by layer, then unworn solid stripes), ``starts`` where each begins and ``nxt`` each
    vertex's successor in its polygon (for clipping all of them in one go). Dashes and
    worn pieces are ``quads`` (Q, 4, 3) with their paint colour and fade.
    """

    def __init__(self, scene: Scene):
        polys, base, is_mark, paint, fade = [], [], [], [], []
        for sf in sorted(scene.surfaces, key=lambda x: x.layer):
            polys.append(np.asarray(sf.points_m, dtype=np.float64))
            base.append(sf.color_bgr)
            is_mark.append(False)
            paint.append((0.0, 0.0, 0.0))
            fade.append(0.0)
        strips, quads, qpaint, qfade = _scene_paint((*scene.carriageway, *scene.other_boundaries))
        for poly, col, fd in strips:
            polys.append(poly)
            base.append((0, 0, 0))
            is_mark.append(True)
            paint.append(col)
            fade.append(fd)
        lens = np.array([len(p) for p in polys], dtype=np.int64)
        self.n = len(polys)
        self.pts = np.concatenate(polys) if polys else np.zeros((0, 3))
        self.starts = np.concatenate([[0], np.cumsum(lens)[:-1]]).astype(np.int64)
        nxt = np.arange(1, len(self.pts) + 1)
        nxt[np.cumsum(lens) - 1] = self.starts  # last vertex wraps to the first
        self.nxt = nxt
        self.base = np.array(base, dtype=np.float64).reshape(-1, 3)
        self.is_mark = np.array(is_mark, dtype=bool)
        self.paint = np.array(paint, dtype=np.float64).reshape(-1, 3)
        self.fade = np.array(fade, dtype=np.float64)
        self.quads, self.qpaint, self.qfade = quads, qpaint, qfade


_GROUND_CACHE: list = [None, None]  # (key tuple, _GroundArrays): views of one scene share it


def _ground_arrays(scene: Scene) -> _GroundArrays:
    key = (scene.surfaces, scene.carriageway, scene.other_boundaries)
    old = _GROUND_CACHE[0]
    if old is None or any(a is not b for a, b in zip(old, key, strict=True)):
        _GROUND_CACHE[:] = [key, _GroundArrays(scene)]
    return _GROUND_CACHE[1]


def _paint_colors(paint, fade, asphalt, light) -> np.ndarray:
    """Worn paint: fades towards the asphalt, (K, 3) int."""
    f = fade[:, None]
    return _clip(paint * light * (1 - f) + asphalt * f, 0, 255).astype(np.int64)


def _draw_ground(
    img: np.ndarray,
    cam: Camera,
    scene: Scene,
    light: float,
    max_dist_m: float,
    label: np.ndarray | None = None,
    ego: int = -1,
) -> None:
    """Ground surfaces by layer, then all paint (markings within ``max_dist_m``).

    With ``label`` (H, W) uint8, also the dense lane map: the carriageway's lane areas
    (values relative to the ego lane ``ego`` from the left; none when it is unknown),
    then every painted piece and every unpainted carriageway boundary as ``LANE_MARK``.
    """
    if label is not None:
        _draw_lane_areas(label, cam, scene, ego)
    ga = _ground_arrays(scene)
    asphalt = np.asarray(scene.asphalt_color_bgr, np.float64) * light
    if ga.n:
        _draw_ground_polygons(img, cam, ga, light, asphalt, max_dist_m, label)
    if label is not None:
        _draw_unpainted_boundaries(label, cam, scene, max_dist_m)
    if len(ga.quads):
        _draw_paint_quads(img, cam, ga, light, asphalt, max_dist_m, label)


def _draw_ground_polygons(
    img: np.ndarray,
    cam: Camera,
    ga: _GroundArrays,
    light: float,
    asphalt: np.ndarray,
    max_dist_m: float,
    label: np.ndarray | None,
) -> None:
    """The ground polygons (surfaces, and solid paint stripes within ``max_dist_m``),
    clipped at the near plane all at once (Sutherland-Hodgman, one plane)."""
    pos = cam.position_m
    line8 = cv2.LINE_8
    pc = (ga.pts - pos) @ cam.R.T
    z = pc[:, 2]
    inside = z >= NEAR_M
    nxt = pc[ga.nxt]
    cross = inside != inside[ga.nxt]
    dz = nxt[:, 2] - z
    t = np.where(cross, (NEAR_M - z) / np.where(dz == 0, 1.0, dz), 0.0)
    inter = pc + t[:, None] * (nxt - pc)
    keep = np.stack([inside, cross], axis=1)
    cnt = np.add.reduceat(keep.sum(1), ga.starts)
    kept = np.stack([pc, inter], axis=1)[keep]
    uv = kept @ cam.K.T
    px = _clip(uv[:, :2] / uv[:, 2:3] * _SCALE, -2e7, 2e7).astype(np.int32)
    polys = np.split(px, np.cumsum(cnt)[:-1])
    cols = np.minimum(255, ga.base * light).astype(np.int64)
    draw = cnt >= 3
    if ga.is_mark.any():
        m = ga.is_mark
        cols[m] = _paint_colors(ga.paint[m], ga.fade[m], asphalt, light)
        d = np.hypot(ga.pts[:, 0] - pos[0], ga.pts[:, 1] - pos[1]) <= max_dist_m
        draw &= ~m | np.logical_or.reduceat(d, ga.starts)
    cols = cols.tolist()
    fill = cv2.fillPoly
    for i in np.flatnonzero(draw).tolist():
        fill(img, [polys[i]], cols[i], line8, _SHIFT)
    if label is not None:
        for i in np.flatnonzero(draw & ga.is_mark).tolist():
            fill(label, [polys[i]], LANE_MARK, line8, _SHIFT)


def _draw_paint_quads(
    img: np.ndarray,
    cam: Camera,
    ga: _GroundArrays,
    light: float,
    asphalt: np.ndarray,
    max_dist_m: float,
    label: np.ndarray | None,
) -> None:
    """The paint quads (dashes, worn pieces) within ``max_dist_m``: those wholly in
    front of the near plane batched by colour, those it cuts clipped one by one."""
    pos = cam.position_m
    line8 = cv2.LINE_8
    d = np.hypot(ga.quads[:, 0, 0] - pos[0], ga.quads[:, 0, 1] - pos[1])
    sel = np.flatnonzero(d <= max_dist_m)
    quads = ga.quads[sel]
    q = len(quads)
    pc = ((quads.reshape(-1, 3) - pos) @ cam.R.T).reshape(q, 4, 3)
    zin = pc[:, :, 2] >= NEAR_M
    all_in = zin.all(1)
    uv = pc @ cam.K.T
    px = uv[..., :2] / np.maximum(uv[..., 2:3], 1e-6)
    h, w = img.shape[:2]
    x, y = px[..., 0], px[..., 1]
    onscreen = (x.max(1) >= 0) & (x.min(1) <= w) & (y.max(1) >= 0) & (y.min(1) <= h)
    # sub-pixel quads (far dashes) are skipped: they would light at most a pixel or two
    area = 0.5 * np.abs(
        (x[:, 0] - x[:, 2]) * (y[:, 1] - y[:, 3]) - (x[:, 1] - x[:, 3]) * (y[:, 0] - y[:, 2])
    )
    cols = _paint_colors(ga.qpaint[sel], ga.qfade[sel], asphalt, light)
    ok = all_in & onscreen & (area >= 0.5)
    if ok.any():
        # one fillPoly per paint colour: pieces of paint never overlap, so the even-odd
        # fill of several contours equals drawing them one by one
        pxi = _clip(px * _SCALE, -2e7, 2e7).astype(np.int32)
        ck = (cols[:, 0] << 16) | (cols[:, 1] << 8) | cols[:, 2]
        ck_ok = ck[ok]
        pxi_ok = pxi[ok]
        for key in np.unique(ck_ok).tolist():
            mine = pxi_ok[ck_ok == key]
            col = [(key >> 16) & 255, (key >> 8) & 255, key & 255]
            cv2.fillPoly(img, list(mine), col, line8, _SHIFT)
        if label is not None:
            cv2.fillPoly(label, list(pxi_ok), LANE_MARK, line8, _SHIFT)
    for k in np.flatnonzero(zin.any(1) & ~all_in).tolist():
        c = clip_polygon_near(pc[k])
        if c is not None:
            px_c = _to_px(cam, c)
            cv2.fillPoly(img, [px_c], cols[k].tolist(), line8, _SHIFT)
            if label is not None:
                cv2.fillPoly(label, [px_c], LANE_MARK, line8, _SHIFT)


def _draw_lane_areas(label: np.ndarray, cam: Camera, scene: Scene, ego: int) -> None:
    """Each lane area of the carriageway in its lane-map value (ego lane 100)."""
    if ego < 0:
        return
    for area in scene.lanes:
        value = lane_value(area.index, ego)
        if value is not None:
            _fill(label, cam, area.points_m, value)


def _draw_unpainted_boundaries(
    label: np.ndarray, cam: Camera, scene: Scene, max_dist_m: float
) -> None:
    """Carriageway boundaries without paint, as 1-px lines: they bound lanes all the same."""
    bare = [b for b in scene.carriageway if b.marking.kind == "none"]
    if not bare:
        return
    lines = project_boundaries(Scene(carriageway=tuple(bare)), cam, max_dist_m=max_dist_m)
    pts = [np.round(p * _SCALE).astype(np.int32) for p in lines if len(p) >= 2]
    if pts:
        cv2.polylines(label, pts, False, LANE_MARK, 1, cv2.LINE_8, _SHIFT)


# --------------------------------------------------------------------------------------
# solids (vectorised over all boxes of the frame, drawn in painter's order)

# faces as corner indices; corners 0..3 front (+length) face, 4..7 back face
_FACE_IDX = np.array([[0, 1, 2, 3], [5, 4, 7, 6], [1, 5, 6, 2], [4, 0, 3, 7], [3, 2, 6, 7]])
_LOCAL = np.array(
    [
        [-1, 1, 0],
        [1, 1, 0],
        [1, 1, 1],
        [-1, 1, 1],
        [-1, -1, 0],
        [1, -1, 0],
        [1, -1, 1],
        [-1, -1, 1],
    ],
    dtype=np.float64,
)


class _SolidArrays:
    """All boxes and billboards of a scene as arrays (built once per scene)."""

    def __init__(self, solids):
        self.anchors = np.array([so.anchor_m for so in solids], dtype=np.float64).reshape(-1, 3)
        boxes, bills, b_sol, b_part, l_sol, l_part = [], [], [], [], [], []
        for si, so in enumerate(solids):
            for pi, part in enumerate(so.parts):
                if isinstance(part, Box):
                    boxes.append(part)
                    b_sol.append(si)
                    b_part.append(pi)
                else:
                    bills.append(part)
                    l_sol.append(si)
                    l_part.append(pi)
        self.b_sol, self.b_part = np.array(b_sol, dtype=np.int64), np.array(b_part, dtype=np.int64)
        self.l_sol, self.l_part = np.array(l_sol, dtype=np.int64), np.array(l_part, dtype=np.int64)
        # bounding-sphere radius of each solid about its anchor (max over its parts)
        self.radius = np.zeros(len(solids))
        B = len(boxes)
        self.B = B
        if B:
            C = np.array([b.center_m for b in boxes], dtype=np.float64)
            S = np.array([b.size_m for b in boxes], dtype=np.float64)
            hr = np.radians([b.heading_deg for b in boxes])
            fwd = np.stack([np.sin(hr), np.cos(hr), np.zeros(B)], axis=1)
            rgt = np.stack([np.cos(hr), -np.sin(hr), np.zeros(B)], axis=1)
            up = np.broadcast_to(np.array([0.0, 0.0, 1.0]), (B, 3))
            corners = (
                C[:, None, :]
                + _LOCAL[None, :, 0:1] * (rgt * S[:, 1:2] / 2)[:, None, :]
                + _LOCAL[None, :, 1:2] * (fwd * S[:, 0:1] / 2)[:, None, :]
                + _LOCAL[None, :, 2:3] * (up * S[:, 2:3])[:, None, :]
            )  # (B, 8, 3)
            self.C = C
            self.corners = corners
            self.F = corners[:, _FACE_IDX]  # (B, 5, 4, 3)
            self.Fmid = self.F.mean(2)
            self.N = np.stack([fwd, -fwd, rgt, -rgt, up], axis=1)  # (B, 5, 3)
            base = np.array([b.color_bgr for b in boxes], dtype=np.float64)
            top = np.array([b.top_color_bgr or b.color_bgr for b in boxes], dtype=np.float64)
            col = np.repeat(base[:, None, :], 5, axis=1)
            col[:, 4] = top
            self.col = col
            self.bands = np.array([b.window_bands for b in boxes], dtype=np.int64)
            self.wcol = np.array([b.window_color_bgr for b in boxes], dtype=np.float64)
            d = np.linalg.norm(C - self.anchors[self.b_sol], axis=1)
            r = d + 0.5 * np.hypot(S[:, 0], S[:, 1]) + S[:, 2]
            np.maximum.at(self.radius, self.b_sol, r)
        self.L = len(bills)
        if bills:
            self.BC = np.array([bb.center_m for bb in bills], dtype=np.float64)
            self.brad = np.array([bb.radius_m for bb in bills], dtype=np.float64)
            self.bcol = np.array([bb.color_bgr for bb in bills], dtype=np.float64)
            d = np.linalg.norm(self.BC - self.anchors[self.l_sol], axis=1)
            np.maximum.at(self.radius, self.l_sol, d + self.brad)


_SOLID_CACHE: list = [None, None]  # (solids tuple, _SolidArrays): views of one scene share it


def _solid_arrays(solids) -> _SolidArrays:
    if _SOLID_CACHE[0] is not solids:
        _SOLID_CACHE[:] = [solids, _SolidArrays(solids)]
    return _SOLID_CACHE[1]


@dataclass(frozen=True, slots=True)
class _SolidView:
    """What the solid drawing of one frame needs of the camera and the light."""

    pos: np.ndarray  # camera position (m, world)
    Rt: np.ndarray  # world -> camera rotation, transposed (row vectors)
    Kt: np.ndarray  # intrinsics, transposed
    wid_px: int
    hgt_px: int
    ph: Photometric
    hz_col: np.ndarray  # haze colour (BGR, float)


def _draw_solids(
    img,
    cam: Camera,
    solids,
    ph: Photometric,
    haze_color,
    max_dist_m: float = 400.0,
    label: np.ndarray | None = None,
) -> None:
    """Draw solids far to near; within a solid its parts in order, box faces back-culled.
    With ``label``, every drawn face and disc is also drawn there as ``LANE_OFF``.

    Everything is projected in a few array operations per frame; what is left in Python
    is one OpenCV call per drawn face, window row set or disc, in painter's order.
    """
    if not solids:
        return
    sa = _solid_arrays(solids)
    hgt_px, wid_px = img.shape[:2]
    view = _SolidView(
        cam.position_m,
        cam.R.T,
        cam.K.T,
        wid_px,
        hgt_px,
        ph,
        np.asarray(haze_color, dtype=np.float64),
    )
    keep, rank = _cull_solids(cam, sa, max_dist_m)
    bsel = np.flatnonzero(keep[sa.b_sol]) if sa.B else np.zeros(0, np.int64)
    lsel = np.flatnonzero(keep[sa.l_sol]) if sa.L else np.zeros(0, np.int64)
    # one flat command list; sort key = ((rank * 16 + part) * 64 + face * 12 + band set)
    keys: list[np.ndarray] = []
    cmds: list[tuple] = []
    if len(bsel):
        _box_commands(view, sa, bsel, rank, keys, cmds)
    if len(lsel):
        _disc_commands(view, cam.K[0, 0], sa, lsel, rank, keys, cmds)
    if cmds:
        _paint_commands(img, label, cam, keys, cmds)


def _cull_solids(cam: Camera, sa: _SolidArrays, max_dist_m: float):
    """``(keep, rank)`` per solid: inside the view frustum by its bounding sphere and
    nearer than ``max_dist_m``; the painter's rank (0 = farthest)."""
    pos = cam.position_m
    anchors, radius = sa.anchors, sa.radius
    pa = (anchors - pos) @ cam.R.T
    fx, fy = cam.K[0, 0], cam.K[1, 1]
    cx, cy = cam.K[0, 2], cam.K[1, 2]
    zc = np.maximum(pa[:, 2], 1e-6)
    keep = pa[:, 2] > -radius
    near = pa[:, 2] <= radius  # may wrap around the camera: keep
    u = cx + fx * pa[:, 0] / zc
    v = cy + fy * pa[:, 1] / zc
    ru, rv = fx * radius / zc, fy * radius / zc
    inside = (u + ru >= 0) & (u - ru <= cam.width_px) & (v + rv >= 0) & (v - rv <= cam.height_px)
    dist = np.hypot(anchors[:, 0] - pos[0], anchors[:, 1] - pos[1])
    keep &= (near | inside) & (dist < max_dist_m)
    # painter's rank: far solids first
    rank = np.empty(len(dist), dtype=np.int64)
    rank[np.argsort(-dist, kind="stable")] = np.arange(len(dist))
    return keep, rank


def _box_commands(
    view: _SolidView,
    sa: _SolidArrays,
    bsel: np.ndarray,
    rank: np.ndarray,
    keys: list[np.ndarray],
    cmds: list[tuple],
) -> None:
    """Commands for the visible faces of the boxes ``bsel`` (kind 0 a projected face,
    kind 2 a face cut by the near plane, clipped when painted) and their window bands."""
    pos, Rt, Kt, ph = view.pos, view.Rt, view.Kt, view.ph
    wid_px, hgt_px, hz_col, sun = view.wid_px, view.hgt_px, view.hz_col, ph.sun_dir
    box_key = rank[sa.b_sol[bsel]] * 16 + np.minimum(sa.b_part[bsel], 15)
    N = sa.N[bsel]
    vis = np.einsum("bfk,bfk->bf", N, pos - sa.Fmid[bsel]) > 0
    # project the 8 corners of each box once; faces gather them
    P = (sa.corners[bsel] - pos) @ Rt  # (B, 8, 3)
    uv = P @ Kt
    pxc = uv[..., :2] / np.maximum(uv[..., 2:3], 1e-6)  # (B, 8, 2)
    px = pxc[:, _FACE_IDX]  # (B, 5, 4, 2)
    zin = P[..., 2][:, _FACE_IDX] >= NEAR_M  # (B, 5, 4)
    all_in = zin.all(-1)
    x, y = px[..., 0], px[..., 1]
    inimg = (x.max(-1) >= 0) & (y.max(-1) >= 0) & (x.min(-1) <= wid_px) & (y.min(-1) <= hgt_px)
    area = 0.5 * np.abs(
        (x[..., 0] - x[..., 2]) * (y[..., 1] - y[..., 3])
        - (x[..., 1] - x[..., 3]) * (y[..., 0] - y[..., 2])
    )
    # faces under a pixel are skipped (far tail lights) unless cut by the near plane
    draw = vis & zin.any(-1) & ((inimg & (area > 2.0)) | ~all_in)
    bi, fi = np.nonzero(draw)
    if len(bi):
        lam_all = ph.ambient + ph.sun_strength * np.maximum(0.0, N @ sun) + 0.08 * N[..., 2]
        hz = 1.0 - np.exp(-np.linalg.norm(sa.C[bsel] - pos, axis=1) / ph.haze_m)  # (B,)
        lam, h1 = lam_all[bi, fi][:, None], hz[bi][:, None]
        fcol = _clip(sa.col[bsel[bi], fi] * lam * (1 - h1) + hz_col * h1, 0, 255)
        fcol = fcol.astype(np.int32).tolist()
        pxi = _clip(px[bi, fi] * _SCALE, -2e7, 2e7).astype(np.int32)
        ain = all_in[bi, fi].tolist()
        keys.append(box_key[bi] * 64 + fi * 12)
        for k, ok in enumerate(ain):
            if ok:
                cmds.append((0, pxi[k], fcol[k]))
            else:  # cut by the near plane: clip in camera coordinates
                pc = (sa.F[bsel[bi[k]], fi[k]] - pos) @ Rt
                cmds.append((2, pc, fcol[k]))
    # window bands on visible, large side faces: all bands of a face in one call
    bands = sa.bands[bsel]
    bands = np.where((area[:, :4].max(1) * 0.4 / np.maximum(bands, 1)) > 30.0, bands, 0)
    sel_b, sel_f = np.nonzero(
        draw[:, :4] & all_in[:, :4] & (area[:, :4] > 150.0) & (bands[:, None] > 0)
    )
    if not len(sel_b):
        return
    nb = bands[sel_b][:, None]
    Kb = int(nb.max())
    j = np.arange(Kb)
    z0 = (j[None, :] + 0.35) / nb  # (M, K)
    z1 = (j[None, :] + 0.8) / nb
    # band corners are affine in the face's corners, so combine in camera space
    Fc = P[sel_b[:, None], _FACE_IDX[sel_f]]  # (M, 4, 3)
    b0 = Fc[:, 0]
    span = Fc[:, 1] - b0
    hv = Fc[:, 3] - b0
    q = np.empty((len(sel_b), Kb, 4, 3))
    for c_, (uu, zz) in enumerate(((0.04, z0), (0.96, z0), (0.96, z1), (0.04, z1))):
        q[:, :, c_] = (b0 + uu * span)[:, None, :] + zz[:, :, None] * hv[:, None, :]
    quv = q @ Kt
    wpx = _clip(quv[..., :2] / np.maximum(quv[..., 2:3], 1e-6) * _SCALE, -2e7, 2e7).astype(np.int32)
    lam_all = ph.ambient + ph.sun_strength * np.maximum(0.0, N @ sun) + 0.08 * N[..., 2]
    hz = (1.0 - np.exp(-np.linalg.norm(sa.C[bsel[sel_b]] - pos, axis=1) / ph.haze_m))[:, None]
    wcol = _clip(
        sa.wcol[bsel[sel_b]] * lam_all[sel_b, sel_f][:, None] * (1 - hz) + hz_col * hz,
        0,
        255,
    )
    wcol = wcol.astype(np.int32).tolist()
    keys.append(box_key[sel_b] * 64 + sel_f * 12 + 1)
    for m, n_ in enumerate(bands[sel_b].tolist()):
        cmds.append((3, list(wpx[m, :n_]), wcol[m]))


def _disc_commands(
    view: _SolidView,
    fx: float,
    sa: _SolidArrays,
    lsel: np.ndarray,
    rank: np.ndarray,
    keys: list[np.ndarray],
    cmds: list[tuple],
) -> None:
    """Commands (kind 1) for the lights ``lsel`` in view: discs facing the camera."""
    pos, Rt, Kt, ph = view.pos, view.Rt, view.Kt, view.ph
    wid_px, hgt_px, hz_col, sun = view.wid_px, view.hgt_px, view.hz_col, ph.sun_dir
    bpc = (sa.BC[lsel] - pos) @ Rt
    rad = sa.brad[lsel]
    buv = bpc @ Kt
    bxy = buv[:, :2] / np.maximum(buv[:, 2:3], 1e-6)
    br = fx * rad / np.maximum(bpc[:, 2], 1e-6)
    ok = (
        (bpc[:, 2] > NEAR_M + 0.5 * rad)
        & (bxy[:, 0] + br >= 0)
        & (bxy[:, 0] - br <= wid_px)
        & (bxy[:, 1] + br >= 0)
        & (bxy[:, 1] - br <= hgt_px)
    )
    ji = np.flatnonzero(ok)
    if not len(ji):
        return
    lamb = ph.ambient + ph.sun_strength * max(0.0, float(sun[2])) + 0.08
    hzb = (1.0 - np.exp(-bpc[ji, 2] / ph.haze_m))[:, None]
    bcol = sa.bcol[lsel[ji]]
    bcol = _clip(bcol * lamb * (1 - hzb) + hz_col * hzb, 0, 255).astype(np.int32)
    xy = np.round(bxy[ji] * _SCALE).clip(-(2**30), 2**30).astype(np.int64).tolist()
    rr = np.maximum(1, br[ji] * _SCALE).clip(1, 2**30).astype(np.int64).tolist()
    keys.append(rank[sa.l_sol[lsel[ji]]] * 1024 + np.minimum(sa.l_part[lsel[ji]], 15) * 64)
    cmds += [(1, (tuple(p), r), c) for p, r, c in zip(xy, rr, bcol.tolist(), strict=True)]


def _paint_commands(
    img, label: np.ndarray | None, cam: Camera, keys: list[np.ndarray], cmds: list[tuple]
) -> None:
    """Paint the commands in the order of their keys (stable), into ``img`` and, flat
    ``LANE_OFF``, into ``label``."""
    fill_convex, fill_poly, circle = cv2.fillConvexPoly, cv2.fillPoly, cv2.circle
    line8 = cv2.LINE_8
    dense = label is not None
    for j in np.argsort(np.concatenate(keys), kind="stable").tolist():
        kd, geo, col = cmds[j]
        if kd == 0:
            fill_convex(img, geo, col, line8, _SHIFT)
            if dense:
                fill_convex(label, geo, LANE_OFF, line8, _SHIFT)
        elif kd == 1:
            circle(img, geo[0], geo[1], col, -1, line8, _SHIFT)
            if dense:
                circle(label, geo[0], geo[1], LANE_OFF, -1, line8, _SHIFT)
        elif kd == 3:  # window bands lie on a face: nothing new for the label
            fill_poly(img, geo, col, line8, _SHIFT)
        else:  # kind 2: a face cut by the near plane
            c = clip_polygon_near(geo)
            if c is None:
                continue
            geo = [_to_px(cam, c)]
            fill_poly(img, geo, col, line8, _SHIFT)
            if dense:
                fill_poly(label, geo, LANE_OFF, line8, _SHIFT)


# --------------------------------------------------------------------------------------
# background and cockpit


def _cockpit_world(cam: Camera, pts: np.ndarray) -> np.ndarray:
    h = math.radians(cam.vehicle_heading_deg)
    fwd = np.array([math.sin(h), math.cos(h), 0.0])
    rgt = np.array([math.cos(h), -math.sin(h), 0.0])
    up = np.array([0.0, 0.0, 1.0])
    return cam.position_m + pts[:, :1] * rgt + pts[:, 1:2] * fwd + pts[:, 2:3] * up


def _draw_hood(
    img,
    cam: Camera,
    ck: Cockpit,
    light: float,
    base_y: float,
    base_z: float,
    sky_bgr,
    label: np.ndarray | None,
) -> None:
    """The hood in front of the windscreen base ``(base_y, base_z)`` (m, vehicle frame),
    shaded towards the sky's reflection at its front edge."""
    n = 24
    xs = np.linspace(-1, 1, n)
    # hood: curved front edge, rising back to the windscreen base
    front = np.stack(
        [
            ck.center_x_m + xs * ck.hood_width_m / 2,
            ck.hood_front_m - 0.25 * xs**2,
            -ck.hood_drop_m - 0.06 * xs**2,
        ],
        axis=1,
    )
    back = np.stack(
        [
            ck.center_x_m + xs[::-1] * ck.hood_width_m / 2 * 1.05,
            np.full(n, base_y),
            np.full(n, base_z),
        ],
        axis=1,
    )
    poly = np.concatenate([front, back])
    hood = np.zeros(img.shape[:2], np.uint8)
    col = tuple(int(c * light) for c in ck.hood_color_bgr)
    if _fill(hood, cam, _cockpit_world(cam, poly), 255):
        rows = np.flatnonzero(hood.any(1))
        if len(rows):
            r0, r1 = int(rows[0]), int(rows[-1]) + 1
            # sky reflection on the lacquer, strongest towards the front edge
            t = np.linspace(0.45, 0.05, r1 - r0, dtype=np.float32)[:, None]
            base = np.asarray(col, dtype=np.float32)[None, :]
            refl = np.asarray(sky_bgr, np.float32)[None, :]
            shade = (base * (1 - t) + refl * t).astype(np.uint8)  # (rows, 3)
            m = hood[r0:r1, :, None] > 0
            img[r0:r1] = np.where(m, shade[:, None, :], img[r0:r1])
            if label is not None:
                label[r0:r1][m[..., 0]] = LANE_OFF


def _draw_cockpit(
    img, cam: Camera, ck: Cockpit, ph: Photometric, sky_bgr, label: np.ndarray | None = None
) -> None:
    """The car's dashboard, hood, A-pillars and roof lining over the scene (and as
    ``LANE_OFF`` into ``label``)."""

    def fill(poly_m: np.ndarray, col) -> None:
        world = _cockpit_world(cam, poly_m)
        if _fill(img, cam, world, col) and label is not None:
            _fill(label, cam, world, LANE_OFF)

    light = ph.ambient + 0.5 * ph.sun_strength
    base_y = ck.pillar_y_m  # windscreen base: where the hood ends and the dashboard begins
    base_z = -ck.hood_drop_m * 0.7
    # interior below the windscreen base: dashboard top, then straight down in front of
    # the camera, so nothing of the road shows below the car's own body
    dash_col = tuple(int(c * light) for c in ck.dash_color_bgr)
    poly = np.array(
        [
            [ck.center_x_m - 3.0, base_y, base_z],
            [ck.center_x_m + 3.0, base_y, base_z],
            [ck.center_x_m + 3.0, 0.27, base_z - 0.04],
            [ck.center_x_m + 3.0, 0.26, -3.0],
            [ck.center_x_m - 3.0, 0.26, -3.0],
            [ck.center_x_m - 3.0, 0.27, base_z - 0.04],
        ]
    )
    fill(poly, dash_col)
    if ck.hood_front_m > base_y:
        _draw_hood(img, cam, ck, light, base_y, base_z, sky_bgr, label)
    for px in ck.pillar_x_m:
        sgn = 1.0 if px > 0 else -1.0
        poly = np.array(
            [
                [px, base_y, base_z],
                [px + sgn * 0.16, base_y - 0.02, base_z],
                [px + sgn * 0.05, base_y - 0.7, 0.75],
                [px - sgn * 0.1, base_y - 0.68, 0.75],
            ]
        )
        fill(poly, (22, 22, 24))
    if ck.top_band_m is not None:
        # roof lining: from the windscreen's upper edge up and back over the camera
        e = ck.top_band_m
        poly = np.array(
            [[-3.0, 0.6, e], [3.0, 0.6, e], [3.0, 0.26, e + 1.5], [-3.0, 0.26, e + 1.5]]
        )
        fill(poly, (18, 18, 20))


# --------------------------------------------------------------------------------------
# the renderer


@dataclass(frozen=True, slots=True)
class RenderOptions:
    """Renderer knobs: ``max_dist_m`` of drawn markings; ``texture`` strength of the
    asphalt/terrain blotches; ``grain`` high-frequency road grain (8-bit levels);
    ``sky_bgr`` (horizon, zenith) colours and ``clouds``; ``dirt`` and ``reflection``
    on the windscreen in [0, 1]. :meth:`from_look` takes them from a
    :class:`~model.synth.look.Look`."""

    max_dist_m: float = 150.0
    texture: float = 0.05
    grain: float = 0.0
    sky_bgr: tuple[tuple[int, int, int], tuple[int, int, int]] = ((235, 222, 205), (205, 150, 95))
    clouds: bool = True
    dirt: float = 0.0
    reflection: float = 0.0

    @classmethod
    def from_look(cls, look, **kw) -> RenderOptions:
        return cls(
            texture=look.texture,
            grain=look.grain,
            sky_bgr=look.sky_bgr,
            clouds=look.clouds,
            dirt=look.dirt,
            reflection=look.reflection,
            **kw,
        )


def render(
    scene: Scene,
    camera: Camera,
    rng: np.random.Generator,
    photometric: Photometric | None = None,
    *,
    cockpit: Cockpit | None = None,
    mount: str = "roof",
    orientation: str = "landscape",
    options: RenderOptions | None = None,
    dense: bool = False,
) -> tuple[np.ndarray, FrameLabels]:
    """Render ``scene`` seen by ``camera``: (HxWx3 uint8 BGR image, :class:`FrameLabels`).

    ``rng`` drives only appearance (wear pattern, noise, texture); geometry and labels
    are fully determined by ``scene`` and ``camera``. ``dense``: also draw the dense lane
    map into ``labels.lane_map``.
    """
    ph = photometric or Photometric()
    opt = options or RenderOptions()
    labels = frame_labels(scene, camera, mount=mount, orientation=orientation)
    w, h = camera.width_px, camera.height_px
    sky_h, sky_z = _sky_bgr(ph, opt)
    haze_color = tuple(float(v) for v in sky_h)
    img, low = _background(scene, ph, opt, np.asarray(labels.horizon), w, h, rng, sky_h, sky_z)

    # ground in layer order, then all paint
    light = ph.ambient + ph.sun_strength * max(0.0, float(ph.sun_dir[2]))
    label = np.full((h, w), LANE_OFF, np.uint8) if dense else None
    _draw_ground(img, camera, scene, light, opt.max_dist_m, label, labels.left)

    # distance along the road plane to each low-resolution pixel (1e6 above the horizon)
    f_px = np.float32(camera.K[0, 0])
    dist = np.where(
        low.road,
        np.float32(labels.camera_height_m) * f_px / np.maximum(low.s, 1e-3),
        np.float32(1e6),
    )
    img = _modulate_ground(img, camera, scene, ph, opt, low, dist, sky_h, haze_color, rng)

    _draw_solids(img, camera, scene.solids, ph, haze_color, label=label)
    if opt.dirt > 0 or opt.reflection > 0:
        img = _windscreen(img, rng, opt.dirt, opt.reflection)
    if cockpit is not None:
        _draw_cockpit(img, camera, cockpit, ph, tuple(float(v) for v in sky_h), label)

    img = _sensor(img, camera, ph, rng, low, dist)
    if camera.k1 != 0.0:
        img = distort(img, camera.K, camera.k1)
        if label is not None:
            label = distort(label, camera.K, camera.k1, nearest=True)
    if label is not None:
        labels = replace(labels, lane_map=label)
    return img, labels


def _sky_bgr(ph: Photometric, opt: RenderOptions) -> tuple[np.ndarray, np.ndarray]:
    """Sky colours (float32 BGR) at the horizon and at the zenith, for the light."""
    sky_h, sky_z = (np.asarray(c, np.float32) for c in opt.sky_bgr)
    if ph.condition == "night":
        sky_h, sky_z = sky_h * 0.12, sky_z * 0.06
    elif ph.condition == "overcast":
        g = np.float32(0.9) * sky_h.mean()
        sky_h = sky_z = np.array([g, g, g * 0.98], np.float32)
    elif ph.condition == "dusk":
        sky_h, sky_z = np.array([120, 160, 235], np.float32), np.array([140, 90, 70], np.float32)
    return sky_h, sky_z


@dataclass(frozen=True, slots=True)
class _LowRes:
    """The 1/4-resolution grid of the smooth per-pixel fields (they vary slowly and are
    upsampled): ``s`` the signed horizon distance (> 0 road side), ``road`` = ``s > 0``."""

    lw: int
    lh: int
    s: np.ndarray
    road: np.ndarray


def _background(
    scene: Scene,
    ph: Photometric,
    opt: RenderOptions,
    hz: np.ndarray,
    w: int,
    h: int,
    rng: np.random.Generator,
    sky_h: np.ndarray,
    sky_z: np.ndarray,
) -> tuple[np.ndarray, _LowRes]:
    """The sky gradient (with clouds) above the horizon ``hz`` and the far ground colour
    below it, as the full-size image; and the low-resolution grid."""
    lw, lh = max(2, w // 4), max(2, h // 4)
    fx = (w / lw, h / lh)
    xs = (np.arange(lw, dtype=np.float32)[None, :] + 0.5) * np.float32(fx[0]) - 0.5
    ys = (np.arange(lh, dtype=np.float32)[:, None] + 0.5) * np.float32(fx[1]) - 0.5
    s = np.float32(hz[0]) * xs + np.float32(hz[1]) * ys + np.float32(hz[2])  # > 0: road side
    road = s > 0
    t = _clip(-s / np.float32(0.7 * h), 0, 1)[..., None]
    bg = sky_h * (1 - t) + sky_z * t
    if ph.condition != "night" and opt.clouds:
        clouds = np.maximum(smooth_noise(rng, (lw, lh), (7, 5)), 0)[..., None]
        bg += (np.float32(250) - bg) * clouds * np.float32(0.4) * t
    ground_far = np.asarray(scene.ground_color_bgr, np.float32) * np.float32(
        ph.ambient + 0.3 * ph.sun_strength
    )
    bg[road] = ground_far * 0.55 + sky_h * 0.45
    img = cv2.resize(_clip(bg, 0, 255).astype(np.uint8), (w, h), interpolation=cv2.INTER_LINEAR)
    return img, _LowRes(lw, lh, s, road)


def _modulate_ground(
    img: np.ndarray,
    camera: Camera,
    scene: Scene,
    ph: Photometric,
    opt: RenderOptions,
    low: _LowRes,
    dist: np.ndarray,
    sky_h: np.ndarray,
    haze_color: tuple[float, ...],
    rng: np.random.Generator,
) -> np.ndarray:
    """Ground modulation: texture, haze, wet sheen (low-res), grain and shadows
    (full-res), applied as ``img * mul + add`` in one saturating pass."""
    w, h = camera.width_px, camera.height_px
    road, s, lw, lh = low.road, low.s, low.lw, low.lh
    haze = np.where(road, 1.0 - np.exp(-dist / np.float32(ph.haze_m)), 0.0).astype(np.float32)
    tex = smooth_noise(rng, (lw, lh), (max(2, w // 12), max(2, h // 12)))
    mul = np.where(road, (1.0 + np.float32(opt.texture) * tex) * (1 - haze), 1.0).astype(np.float32)
    add = haze[..., None] * np.asarray(haze_color, np.float32)
    if ph.wet > 0:
        sheen = np.where(
            road, np.exp(-np.maximum(s, 0) / np.float32(0.12 * h)) * np.float32(0.6 * ph.wet), 0.0
        )
        sheen = sheen.astype(np.float32)
        mul *= 1 - sheen
        add = add * (1 - sheen[..., None]) + sky_h * sheen[..., None]
    # 3-channel fields from the start: the full-resolution passes below are then plain
    # per-element OpenCV ops without broadcasting
    mul = cv2.resize(cv2.merge((mul, mul, mul)), (w, h), interpolation=cv2.INTER_LINEAR)
    add = cv2.resize(add.astype(np.float32), (w, h), interpolation=cv2.INTER_LINEAR)
    if opt.grain > 0:
        # road grain: a random window of the noise bank on the road side of the horizon
        nz = noise_window(rng, w, h)
        side = cv2.resize(road.astype(np.float32), (w, h), interpolation=cv2.INTER_LINEAR)
        add += nz * (side * np.float32(opt.grain))[..., None]
    if scene.shadows and ph.sun_strength > 0.05:
        sh = np.zeros((h, w), np.uint8)
        _fill_convex_batch(
            sh,
            camera,
            [x.points_m for x in scene.shadows],
            [int(255 * x.strength) for x in scene.shadows],
        )
        k = np.float32(min(1.0, ph.sun_strength * 1.6) / 255.0)
        lut = (1.0 - np.arange(256, dtype=np.float32) * k).astype(np.float32)
        shade = lut[sh]  # (H, W) float32 factor, 1 outside shadows
        mul *= shade[..., None]
    # img * mul + add, saturated to uint8 in one pass (OpenCV rounds to nearest)
    f = img.astype(np.float32)
    cv2.multiply(f, mul, dst=f)
    return cv2.add(f, add, dtype=cv2.CV_8U)


def _sensor(
    img: np.ndarray,
    camera: Camera,
    ph: Photometric,
    rng: np.random.Generator,
    low: _LowRes,
    dist: np.ndarray,
) -> np.ndarray:
    """The sensor model (``apply_sensor``) with the sun's pixel when it is in view and,
    at night, the headlights' light falling off along the road."""
    w, h = camera.width_px, camera.height_px
    sun_px = None
    if ph.sun_elevation_deg > 0:
        sc = camera.R @ ph.sun_dir
        if sc[2] > 0.1:
            u = camera.K @ sc
            sun_px = (float(u[0] / u[2]), float(u[1] / u[2]))
    light_field = None
    if ph.condition == "night":
        lf = np.where(low.road, 0.18 + 1.1 * np.exp(-dist / np.float32(28.0)), 0.18).astype(
            np.float32
        )
        light_field = cv2.resize(lf, (w, h), interpolation=cv2.INTER_LINEAR)
    return apply_sensor(img, ph, rng, light_field=light_field, sun_px=sun_px)


def _windscreen(img: np.ndarray, rng: np.random.Generator, dirt: float, reflection: float):
    """Dirt (dark blotches) and a reflection of the dashboard (a faint bright
    low-frequency veil, stronger low in the frame) on the windscreen."""
    h, w = img.shape[:2]
    lw, lh = max(2, w // 4), max(2, h // 4)
    f = img.astype(np.float32)
    if dirt > 0:
        blot = np.maximum(smooth_noise(rng, (lw, lh), (9, 6)) - 0.6, 0) * np.float32(dirt)
        a = cv2.resize(np.minimum(blot, 0.9), (w, h), interpolation=cv2.INTER_LINEAR)[..., None]
        f = f * (1 - a) + np.float32(40.0) * a
    if reflection > 0:
        veil = _clip(smooth_noise(rng, (lw, lh), (4, 3)) * 0.5 + 0.5, 0, 1)
        ramp = np.linspace(0.3, 1.0, lh, dtype=np.float32)[:, None]
        veil = cv2.resize(veil * ramp, (w, h), interpolation=cv2.INTER_LINEAR)[..., None]
        f += np.float32(255.0 * reflection * 0.6) * veil
    return _clip(f, 0, 255).astype(np.uint8)


def distort(img: np.ndarray, K: np.ndarray, k1: float, *, nearest: bool = False) -> np.ndarray:
    """Apply radial distortion ``r_d = r (1 + k1 r^2)`` (normalised coordinates).

    The inverse map is ``p_u = c + (p_d - c) * S`` with a smooth scale field ``S``; ``S``
    is solved on a 1/4-resolution grid and upsampled, the map itself is exact.
    """
    h, w = img.shape[:2]
    f, cx, cy = K[0, 0], K[0, 2], K[1, 2]
    lw, lh = max(2, w // 4), max(2, h // 4)
    xs = (np.arange(lw, dtype=np.float32)[None, :] + 0.5) * np.float32(w / lw) - 0.5
    ys = (np.arange(lh, dtype=np.float32)[:, None] + 0.5) * np.float32(h / lh) - 0.5
    xd, yd = (xs - cx) / f, (ys - cy) / f
    rd2 = xd * xd + yd * yd
    scale = np.ones_like(rd2)
    for _ in range(4):  # fixed point of S = 1 / (1 + k1 r_u^2), r_u = r_d S
        scale = 1.0 / (1.0 + k1 * rd2 * scale * scale)
    S = cv2.resize(scale.astype(np.float32), (w, h), interpolation=cv2.INTER_LINEAR)
    X = np.arange(w, dtype=np.float32)[None, :] - np.float32(cx)
    Y = np.arange(h, dtype=np.float32)[:, None] - np.float32(cy)
    mx = (np.float32(cx) + X * S).astype(np.float32)
    my = (np.float32(cy) + Y * S).astype(np.float32)
    interp = cv2.INTER_NEAREST if nearest else cv2.INTER_LINEAR
    return cv2.remap(img, mx, my, interp, borderMode=cv2.BORDER_REPLICATE)
