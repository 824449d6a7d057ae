"""Loader for ASAM OpenDRIVE 1.4-1.8 maps (``.xodr``) into the loaders' ``RawMap``.

No maintained Python reader passed review (``pyxodr`` 0.1.3 pulls in lxml, rich and scipy,
prints and writes ``spiral_error.pdf`` into the working directory on a bad spiral, and maps
poly3 by its ``u`` parameter; ``pyopendrive`` is not on PyPI), so the geometry is evaluated
here, with a closed-form test per geometry type (``tests/mapmatch/test_opendrive.py``):

- reference line (``planView``): ``line``, ``arc`` (closed form), ``spiral`` (curvature
  linear in s; positions by 8-point Gauss-Legendre quadrature of (cos, sin) of the heading
  on steps of at most ``STEP_M``, which matches the Fresnel integrals to about 1e-12 m),
  ``poly3`` (v(u) cubic; s mapped to u through the curve's own arc length, since the
  geometry's ``length`` is an arc length) and ``paramPoly3`` (``pRange`` ``arcLength`` or
  ``normalized``: p grows linearly with s, as esmini and CARLA read it);
- ``laneOffset`` shifts the centre lane; ``laneSection``s with ``width`` polynomials (or
  ``border`` polynomials, the outer edge measured from the centre lane) stack lanes outward;
  elevation, superelevation and lane heights are ignored (the map is planar);
- lanes of the types in ``DRIVING_TYPES`` become lanes; the others (shoulder, border,
  sidewalk, median, parking, ...) only take up width, so they bound the carriageway and
  break adjacency (a driving lane beyond a median is not a neighbour);
- road marks decide whether a boundary may be crossed (``RawLane.change_left/right``):
  an explicit ``laneChange`` wins (``increase``: towards higher lane ids); otherwise
  ``solid``/``solid solid``/``curb``/``grass``/``edge`` are not crossable, ``broken``, ``botts
  dots`` and no mark are; of a double line the half nearer the driver counts (OpenDRIVE names
  double lines from the inside out; on the centre lane from left to right). Lanes are split
  where a road mark changes, so each lane has one marking per side;
- travel direction: right-hand traffic drives the right (negative id) lanes along s and the
  left lanes against it; ``rule="LHT"`` on the road swaps that, a lane's
  ``direction="reversed"`` (1.7+) flips it;
- successors and predecessors from lane links, road links (``contactPoint``) and junction
  ``connection``/``laneLink`` elements, turned into the travel direction.

Lane ids are ``"<road>:<piece>:<lane>"`` (``piece`` counts lane sections, further split at
road-mark changes, from 0 along s); carriageways are ``"<road>:<piece>:<L|R>"``.

Georeferencing: the header's ``geoReference`` PROJ string when it is a real projection; when
it is missing, unusable or a placeholder (CARLA's ``+proj=tmerc +lat_0=0 +lon_0=0``, or a UTM
string whose coordinates are not UTM eastings), the file's origin is placed at
``origin_latlon`` (x east, y north) and a warning says the placement is assumed.
"""

from __future__ import annotations

import logging
import math
import os
import re
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field

import numpy as np

from mapmatch.errors import MapLoadError
from mapmatch.frame import LocalFrame
from mapmatch.raw import RawLane, RawMap

log = logging.getLogger(__name__)

#: Lane types that are driven (OpenDRIVE 1.4-1.8 names; ``mwyEntry``/``mwyExit`` are 1.4's).
DRIVING_TYPES = frozenset(
    {
        "driving",
        "entry",
        "exit",
        "onRamp",
        "offRamp",
        "connectingRamp",
        "slipLane",
        "mwyEntry",
        "mwyExit",
        "bidirectional",
    }
)
STEP_M = 1.0  # sampling step along s (chord error 1.25 mm on a 100 m radius)
MIN_LANE_WIDTH_M = 0.5  # a driving lane never wider than this is a modelling artefact
_GL_X, _GL_W = np.polynomial.legendre.leggauss(8)
_NOT_CROSSABLE = frozenset({"solid", "solid solid", "curb", "grass", "edge"})


def _f(el: ET.Element, name: str, default: float | None = None) -> float:
    v = el.get(name)
    if v is None or not v.strip():
        if default is None:
            raise ValueError(f"<{el.tag}> lacks '{name}'")
        return default
    x = float(v)
    if not math.isfinite(x):
        raise ValueError(f"<{el.tag}> {name}={v!r} is not finite")
    return x


# ---------------------------------------------------------------------------------------
# Reference line
# ---------------------------------------------------------------------------------------


def _gauss_cumulative(f, a: float, b_pts: np.ndarray) -> np.ndarray:
    """Integral of ``f`` (vectorised, may return ``(2, K)``) from ``a`` to each of the sorted
    points ``b_pts``, by 8-point Gauss-Legendre on every interval between them."""
    edges = np.r_[a, b_pts]
    lo, hi = edges[:-1], edges[1:]
    half = 0.5 * (hi - lo)
    mid = 0.5 * (hi + lo)
    nodes = mid[:, None] + half[:, None] * _GL_X[None, :]  # (K, 8)
    vals = np.asarray(f(nodes))  # (..., K, 8)
    parts = (vals * _GL_W).sum(axis=-1) * half  # (..., K)
    return np.cumsum(parts, axis=-1)


def _fine(ds: np.ndarray, length: float) -> tuple[np.ndarray, np.ndarray]:
    """A grid over [0, max(ds)] with steps <= STEP_M that contains every ``ds``, and the
    index of each ``ds`` in it (for quadratures that must not take long steps)."""
    top = float(ds.max()) if len(ds) else 0.0
    n = max(1, math.ceil(top / STEP_M))
    grid = np.unique(np.r_[np.linspace(0.0, top, n + 1), ds])
    return grid, np.searchsorted(grid, ds)


@dataclass(frozen=True, slots=True)
class Geometry:
    """One ``<geometry>`` of a plan view: start (``s0``, ``x``, ``y``, ``hdg`` rad, counter-
    clockwise from x east), ``length`` m, ``kind`` and its parameters."""

    s0: float
    x: float
    y: float
    hdg: float
    length: float
    kind: str
    p: dict[str, float] = field(default_factory=dict)

    def evaluate(self, ds: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(x, y, hdg)`` at distances ``ds`` (m, sorted, in [0, length]) from the start."""
        ds = np.asarray(ds, float)
        h0, k = self.hdg, self.kind
        if k == "line" or (k == "arc" and abs(self.p["curvature"]) < 1e-12):
            return self.x + ds * math.cos(h0), self.y + ds * math.sin(h0), np.full_like(ds, h0)
        if k == "arc":
            c = self.p["curvature"]
            h = h0 + c * ds
            return (
                self.x + (np.sin(h) - math.sin(h0)) / c,
                self.y - (np.cos(h) - math.cos(h0)) / c,
                h,
            )
        if k == "spiral":
            k0, k1 = self.p["curvStart"], self.p["curvEnd"]
            rate = (k1 - k0) / self.length if self.length > 0 else 0.0

            def theta(s):
                return h0 + k0 * s + 0.5 * rate * s * s

            grid, idx = _fine(ds, self.length)
            xy = _gauss_cumulative(lambda s: (np.cos(theta(s)), np.sin(theta(s))), 0.0, grid[1:])
            xs = np.r_[0.0, xy[0]][idx]
            ys = np.r_[0.0, xy[1]][idx]
            return self.x + xs, self.y + ys, theta(ds)
        if k == "poly3":
            a, b, c, d = (self.p[n] for n in "abcd")

            def dv(u):
                return b + 2 * c * u + 3 * d * u * u

            # Arc length is at least u, so u never exceeds the length: tabulate s(u) on
            # [0, length] and invert it.
            n = max(2, math.ceil(self.length / (0.25 * STEP_M)))
            ug = np.linspace(0.0, self.length, n + 1)
            sg = np.r_[0.0, _gauss_cumulative(lambda u: np.sqrt(1.0 + dv(u) ** 2), 0.0, ug[1:])]
            u = np.interp(ds, sg, ug)
            v = a + b * u + c * u * u + d * u**3
            ch, sh = math.cos(h0), math.sin(h0)
            return self.x + u * ch - v * sh, self.y + u * sh + v * ch, h0 + np.arctan(dv(u))
        if k == "paramPoly3":
            p = self.p
            t = ds / self.length if p.get("normalized") and self.length > 0 else ds
            u = p["aU"] + p["bU"] * t + p["cU"] * t * t + p["dU"] * t**3
            v = p["aV"] + p["bV"] * t + p["cV"] * t * t + p["dV"] * t**3
            du = p["bU"] + 2 * p["cU"] * t + 3 * p["dU"] * t * t
            dv_ = p["bV"] + 2 * p["cV"] * t + 3 * p["dV"] * t * t
            ch, sh = math.cos(h0), math.sin(h0)
            return self.x + u * ch - v * sh, self.y + u * sh + v * ch, h0 + np.arctan2(dv_, du)
        raise ValueError(f"unknown geometry {k!r}")


def parse_geometry(el: ET.Element) -> Geometry:
    """A ``<geometry>`` element; raises ``ValueError`` naming what is wrong."""
    base = dict(
        s0=_f(el, "s"), x=_f(el, "x"), y=_f(el, "y"), hdg=_f(el, "hdg"), length=_f(el, "length")
    )
    if base["length"] < 0:
        raise ValueError(f"negative length {base['length']}")
    child = next(iter(el), None)
    if child is None:
        raise ValueError("no shape element (line, arc, spiral, poly3, paramPoly3)")
    kind = child.tag
    if kind == "line":
        p = {}
    elif kind == "arc":
        p = {"curvature": _f(child, "curvature")}
    elif kind == "spiral":
        p = {"curvStart": _f(child, "curvStart"), "curvEnd": _f(child, "curvEnd")}
    elif kind == "poly3":
        p = {n: _f(child, n, 0.0) for n in "abcd"}
    elif kind == "paramPoly3":
        p = {f"{c}{ax}": _f(child, f"{c}{ax}", 0.0) for c in "abcd" for ax in "UV"}
        rng = child.get("pRange", "normalized")
        if rng not in ("normalized", "arcLength"):
            raise ValueError(f"paramPoly3 pRange {rng!r} (expected normalized or arcLength)")
        p["normalized"] = 1.0 if rng == "normalized" else 0.0
    else:
        raise ValueError(f"unknown geometry <{kind}>")
    return Geometry(kind=kind, p=p, **base)


class ReferenceLine:
    """A road's plan view: its geometries in s order."""

    def __init__(self, geoms: list[Geometry], length: float) -> None:
        self.geoms = sorted(geoms, key=lambda g: g.s0)
        self.length = length
        self.starts = np.array([g.s0 for g in self.geoms])

    def evaluate(self, s: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(x, y, hdg)`` at stations ``s`` (sorted); each s belongs to the last geometry
        starting at or before it."""
        s = np.asarray(s, float)
        k = np.clip(np.searchsorted(self.starts, s, side="right") - 1, 0, len(self.geoms) - 1)
        x, y, h = np.empty_like(s), np.empty_like(s), np.empty_like(s)
        for j in np.unique(k):
            m = k == j
            g = self.geoms[int(j)]
            ds = np.clip(s[m] - g.s0, 0.0, max(g.length, 0.0))
            x[m], y[m], h[m] = g.evaluate(ds)
        return x, y, h


@dataclass(frozen=True, slots=True)
class Cubic:
    """Piecewise cubic records ``a + b ds + c ds^2 + d ds^3`` (``ds`` from each record's
    start ``s``), the last record starting at or before s applies; 0 before the first."""

    starts: np.ndarray
    coef: np.ndarray  # (K, 4)

    @classmethod
    def parse(cls, els: list[ET.Element], s_attr: str, base: float = 0.0) -> Cubic:
        rows = sorted((base + _f(e, s_attr, 0.0), *(_f(e, n, 0.0) for n in "abcd")) for e in els)
        if not rows:
            return cls(np.zeros(0), np.zeros((0, 4)))
        arr = np.array(rows, float)
        return cls(arr[:, 0], arr[:, 1:])

    def __call__(self, s: np.ndarray) -> np.ndarray:
        s = np.asarray(s, float)
        if len(self.starts) == 0:
            return np.zeros_like(s)
        k = np.searchsorted(self.starts, s, side="right") - 1
        ok = k >= 0
        kk = np.maximum(k, 0)
        ds = s - self.starts[kk]
        a, b, c, d = self.coef[kk].T
        return np.where(ok, a + ds * (b + ds * (c + ds * d)), 0.0)


# ---------------------------------------------------------------------------------------
# Road marks and crossing rules
# ---------------------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class Mark:
    """A road mark record: ``type`` (OpenDRIVE keyword) and ``lane_change`` (or None)."""

    s: float
    type: str
    lane_change: str | None

    def halves(self, first_side: str) -> tuple[str, str]:
        """The mark's line type on the (+t side, -t side) of the border, ``"solid"``/
        ``"broken"``/``"none"``/``"curb"``/...; ``first_side`` is where the first named line
        of a double type lies (``"+t"`` or ``"-t"``)."""
        parts = self.type.split()
        if len(parts) == 2 and all(p in ("solid", "broken") for p in parts):
            a, b = parts
            return (a, b) if first_side == "+t" else (b, a)
        return self.type, self.type

    def crossable_from(self, side: str, first_side: str) -> bool:
        """Whether a vehicle on ``side`` (``"+t"``/``"-t"``) of the border may cross it."""
        if self.lane_change is not None:
            # Lane ids grow with t: from the -t side a change goes to higher ids.
            want = "increase" if side == "-t" else "decrease"
            return self.lane_change in ("both", want)
        plus, minus = self.halves(first_side)
        near = plus if side == "+t" else minus
        return near not in _NOT_CROSSABLE

    def lanelet2_string(self, left_side: str, first_side: str) -> str:
        """The mark as a Lanelet2 ``type:subtype`` for a boundary whose left (in travel
        direction) is ``left_side``, so the renderer and the rules read one vocabulary."""
        t = self.type
        if t in ("none", "") or t.startswith("custom"):
            return "virtual"
        if t == "curb":
            return "curbstone:high"
        if t in ("grass", "edge"):
            return "road_border"
        plus, minus = self.halves(first_side)
        left, right = (plus, minus) if left_side == "+t" else (minus, plus)
        name = {"solid": "solid", "broken": "dashed", "botts dots": "dashed"}
        lft, rgt = name.get(left, "solid"), name.get(right, "solid")
        if len(t.split()) == 2 and t != "botts dots":
            if lft == rgt:
                return f"line_thin:{lft}_{lft}" if lft == "solid" else "line_thin:dashed"
            return f"line_thin:{lft}_{rgt}"
        return f"line_thin:{lft}"


_NO_MARK = Mark(0.0, "none", None)


def _marks(lane: ET.Element, base: float) -> list[Mark]:
    out = []
    for rm in lane.findall("roadMark"):
        lc = rm.get("laneChange")
        out.append(
            Mark(base + _f(rm, "sOffset", 0.0), (rm.get("type") or "none").strip(), lc or None)
        )
    return sorted(out, key=lambda m: m.s)


def _mark_at(marks: list[Mark], s: float) -> Mark:
    cur = _NO_MARK
    for m in marks:
        if m.s <= s + 1e-6:
            cur = m
    return cur


# ---------------------------------------------------------------------------------------
# Roads
# ---------------------------------------------------------------------------------------


@dataclass(slots=True)
class _Lane:
    id: int
    type: str
    widths: Cubic
    borders: Cubic | None
    marks: list[Mark]
    succ: int | None
    pred: int | None
    reversed: bool


@dataclass(slots=True)
class _Section:
    s0: float
    s1: float
    lanes: dict[int, _Lane]
    center_marks: list[Mark]


@dataclass(slots=True)
class _Road:
    id: str
    junction: str
    length: float
    ref: ReferenceLine
    offset: Cubic
    sections: list[_Section]
    lht: bool
    links: dict[str, tuple[str, str, str | None]]  # successor/predecessor -> (type, id, cp)


def _link_id(lane: ET.Element, which: str) -> int | None:
    el = lane.find(f"link/{which}")
    if el is None or el.get("id") is None:
        return None
    try:
        return int(el.get("id"))
    except ValueError:
        return None


def _parse_road(el: ET.Element) -> _Road:
    rid = el.get("id", "")
    length = _f(el, "length")
    geoms = []
    for g in el.findall("planView/geometry"):
        try:
            geoms.append(parse_geometry(g))
        except ValueError as e:
            raise ValueError(f"geometry at s={g.get('s')}: {e}") from None
    if not geoms:
        raise ValueError("no planView geometry")
    ref = ReferenceLine(geoms, length)
    offset = Cubic.parse(el.findall("lanes/laneOffset"), "s")
    secs_el = el.findall("lanes/laneSection")
    if not secs_el:
        raise ValueError("no laneSection")
    starts = sorted((_f(s, "s", 0.0), i) for i, s in enumerate(secs_el))
    sections = []
    for k, (s0, i) in enumerate(starts):
        s1 = starts[k + 1][0] if k + 1 < len(starts) else length
        sec = secs_el[i]
        lanes = {}
        center_marks: list[Mark] = []
        for side in ("left", "center", "right"):
            for ln in sec.findall(f"{side}/lane"):
                lid = int(ln.get("id", "0"))
                if side == "center" or lid == 0:
                    center_marks = _marks(ln, s0)
                    continue
                w_els, b_els = ln.findall("width"), ln.findall("border")
                lanes[lid] = _Lane(
                    id=lid,
                    type=ln.get("type", "none"),
                    widths=Cubic.parse(w_els, "sOffset", s0),
                    borders=Cubic.parse(b_els, "sOffset", s0) if b_els and not w_els else None,
                    marks=_marks(ln, s0),
                    succ=_link_id(ln, "successor"),
                    pred=_link_id(ln, "predecessor"),
                    reversed=ln.get("direction") == "reversed",
                )
        if s1 - s0 > 1e-6:
            sections.append(_Section(s0, s1, lanes, center_marks))
    links = {}
    for which in ("successor", "predecessor"):
        ln = el.find(f"link/{which}")
        if ln is not None and ln.get("elementId") is not None:
            links[which] = (
                ln.get("elementType", "road"),
                ln.get("elementId"),
                ln.get("contactPoint"),
            )
    return _Road(
        id=rid,
        junction=el.get("junction", "-1"),
        length=length,
        ref=ref,
        offset=offset,
        sections=sections,
        lht=el.get("rule", "RHT").upper() == "LHT",
        links=links,
    )


def _borders_t(
    road: _Road, sec: _Section, s: np.ndarray
) -> dict[int, tuple[np.ndarray, np.ndarray]]:
    """(inner t, outer t) of every lane of a section at stations ``s`` (t > 0 left)."""
    base = road.offset(s)
    out: dict[int, tuple[np.ndarray, np.ndarray]] = {}
    for sign in (1, -1):
        t = base.copy()
        k = sign
        while k in sec.lanes:
            ln = sec.lanes[k]
            if ln.borders is not None:
                outer = base + sign * np.abs(ln.borders(s))
            else:
                outer = t + sign * np.maximum(ln.widths(s), 0.0)
            out[k] = (t, outer)
            t = outer
            k += sign
    return out


# ---------------------------------------------------------------------------------------
# Georeference
# ---------------------------------------------------------------------------------------

_PARAM = re.compile(r"\+(\w+)(?:=(\S+))?")


def _frame(
    geo: str | None, xy_sample: np.ndarray, origin_latlon, warnings: list[str]
) -> tuple[LocalFrame, np.ndarray]:
    """The map's frame and the shift applied to the file's coordinates (local = file - shift).

    A real PROJ geoReference is used as is (the file's coordinates are that projection's
    metres); otherwise the file origin is put at ``origin_latlon`` (default: the string's
    lat_0/lon_0 if any, else 0, 0) with a warning.
    """
    geo = (geo or "").strip()
    params = {m.group(1): m.group(2) for m in _PARAM.finditer(geo)}
    reason = None
    if not geo:
        reason = "the header has no geoReference"
    elif origin_latlon is not None:
        reason = "an origin was given, which overrides the file's geoReference"
    else:
        proj = params.get("proj")

        def num(k):
            try:
                return float(params.get(k, "0"))
            except ValueError:
                return float("nan")

        if (
            proj in ("tmerc", "tm")
            and num("lat_0") == 0
            and num("lon_0") == 0
            and num("x_0") == 0
            and num("y_0") == 0
        ):
            reason = "its geoReference is a placeholder (tmerc at lat 0, lon 0)"
        elif (
            proj == "utm"
            and len(xy_sample)
            and not (100_000 <= float(np.median(xy_sample[:, 0])) <= 900_000)
        ):
            reason = "its geoReference is UTM but the coordinates are not UTM eastings"
        else:
            try:
                # Keep only what defines the horizontal projection; grid files need downloads.
                clean = " ".join(
                    f"+{k}" + (f"={v}" if v is not None else "")
                    for k, v in params.items()
                    if k not in ("geoidgrids", "vunits", "nadgrids")
                )
                return LocalFrame.from_proj(clean), np.zeros(2)
            except Exception as e:  # pyproj raises CRSError / ProjError
                reason = f"its geoReference cannot be used ({' '.join(str(e).split())[:120]})"
    if origin_latlon is None:
        try:
            lat0, lon0 = float(params.get("lat_0", 0.0)), float(params.get("lon_0", 0.0))
        except ValueError:
            lat0, lon0 = 0.0, 0.0
        if not (-90 <= lat0 <= 90 and -180 <= lon0 <= 180):
            lat0, lon0 = 0.0, 0.0
        hint = "; pass origin=(lat, lon) (--map-origin LAT,LON) to place it"
    else:
        lat0, lon0 = float(origin_latlon[0]), float(origin_latlon[1])
        hint = ""
    warnings.append(
        f"placement assumed: {reason}; the file's origin is put at lat {lat0:.7f}, "
        f"lon {lon0:.7f} with x east, y north{hint}"
    )
    # not logged here: HDMap.load shows the map's warnings, this one among them, once
    log.debug("%s", warnings[-1])
    return LocalFrame.tmerc(lat0, lon0), np.zeros(2)


# ---------------------------------------------------------------------------------------
# Loader
# ---------------------------------------------------------------------------------------


def _stations(s0: float, s1: float, breaks: list[float]) -> np.ndarray:
    n = max(1, math.ceil((s1 - s0) / STEP_M))
    s = np.r_[np.linspace(s0, s1, n + 1), [b for b in breaks if s0 < b < s1]]
    return np.unique(s)


def _pieces(sec: _Section) -> list[tuple[float, float]]:
    """Split a section where any road mark changes (pieces shorter than 1 m are merged)."""
    cuts = {m.s for ln in sec.lanes.values() for m in ln.marks} | {m.s for m in sec.center_marks}
    pts = [sec.s0] + sorted(c for c in cuts if sec.s0 + 1.0 < c < sec.s1 - 1.0) + [sec.s1]
    keep = [pts[0]]
    for p in pts[1:-1]:
        if p - keep[-1] >= 1.0:
            keep.append(p)
    keep.append(pts[-1])
    return list(zip(keep[:-1], keep[1:], strict=True))


def _piece_lane(road, sec, ln, lid, piece_no, mid, x, y, nx, ny, t_in, t_out) -> RawLane:
    """One driving lane over one piece of a section, oriented in its travel direction."""
    plus_s = (lid < 0) ^ road.lht ^ ln.reversed
    inner = np.column_stack([x + nx * t_in, y + ny * t_in])
    outer = np.column_stack([x + nx * t_out, y + ny * t_out])
    t_mid = 0.5 * (t_in + t_out)
    center = np.column_stack([x + nx * t_mid, y + ny * t_mid])
    # Right lanes have their inner border on the +t side, left lanes on the -t side.
    inner_side, outer_side = ("+t", "-t") if lid < 0 else ("-t", "+t")
    left_side = "+t" if plus_s else "-t"
    inner_on_left = inner_side == left_side
    inner_owner = lid - 1 if lid > 0 else lid + 1
    if inner_owner == 0:
        inner_mark, inner_first = _mark_at(sec.center_marks, mid), "+t"
    else:
        inner_mark = _mark_at(sec.lanes[inner_owner].marks, mid)
        inner_first = "-t" if inner_owner > 0 else "+t"
    outer_mark = _mark_at(ln.marks, mid)
    outer_first = "-t" if lid > 0 else "+t"
    # The driver is on the lane's side of each border: the outer side of its inner border,
    # the inner side of its outer border.
    cross_in = inner_mark.crossable_from(outer_side, inner_first)
    cross_out = outer_mark.crossable_from(inner_side, outer_first)
    in_str = inner_mark.lanelet2_string(left_side, inner_first)
    out_str = outer_mark.lanelet2_string(left_side, outer_first)
    if inner_on_left:
        left, right, lm, rm, cl, cr = inner, outer, in_str, out_str, cross_in, cross_out
    else:
        left, right, lm, rm, cl, cr = outer, inner, out_str, in_str, cross_out, cross_in
    if not plus_s:
        left, right, center = left[::-1], right[::-1], center[::-1]
    return RawLane(
        id=f"{road.id}:{piece_no}:{lid}",
        left_m=np.ascontiguousarray(left),
        right_m=np.ascontiguousarray(right),
        left_marking=lm,
        right_marking=rm,
        change_left=bool(cl),
        change_right=bool(cr),
        subtype=ln.type,
        road_hint=f"{road.id}:{piece_no}:{'L' if lid > 0 else 'R'}",
        # position from the left in travel direction: inner lanes first when the inner
        # border is on the left
        index_hint=abs(lid) if inner_on_left else -abs(lid),
        centerline_m=np.ascontiguousarray(center),
        width_m=np.abs(t_out - t_in)[:: 1 if plus_s else -1].copy(),
    )


def opendrive_from_root(
    root: ET.Element, path: str, origin_latlon=None, strict: bool = False
) -> RawMap:
    """Parse an ``<OpenDRIVE>`` document (``path`` names it in messages) into a
    ``RawMap``; see the module docstring. Files are read by ``mapmatch.loading``."""
    problems: list[str] = []
    warnings: list[str] = []
    hdr = root.find("header")
    if hdr is not None:
        major, minor = hdr.get("revMajor", "1"), hdr.get("revMinor", "4")
        if (major, minor) not in {("1", str(m)) for m in range(1, 9)}:
            warnings.append(f"OpenDRIVE {major}.{minor}: only 1.4-1.8 were tested")
    roads: dict[str, _Road] = {}
    for el in root.findall("road"):
        rid = el.get("id", "")
        try:
            roads[rid] = _parse_road(el)
        except (ValueError, KeyError) as e:
            problems.append(f"road {rid}: {e}")
    if not roads:
        raise MapLoadError(problems or ["no <road> elements"], path)

    # Sample every lane piece in the file's coordinates first; the frame needs them.
    lanes: list[RawLane] = []
    plus_s_of: dict[str, bool] = {}
    ends: dict[tuple[str, int, int], tuple[str, str]] = {}  # (road, section, lane) -> ids
    piece_joins: list[tuple[str, str]] = []  # consecutive pieces of one section's lane
    narrow = 0
    samples = []
    for road in roads.values():
        breaks = [g.s0 for g in road.ref.geoms] + list(road.offset.starts)
        piece_no = -1
        for k_sec, sec in enumerate(road.sections):
            wbreaks = breaks + [s for ln in sec.lanes.values() for s in ln.widths.starts]
            for a, b in _pieces(sec):
                piece_no += 1
                s = _stations(a, b, wbreaks)
                x, y, h = road.ref.evaluate(s)
                nx, ny = -np.sin(h), np.cos(h)  # unit normal to the left (+t)
                tb = _borders_t(road, sec, s)
                mid = 0.5 * (a + b)
                for lid, ln in sorted(sec.lanes.items()):
                    if ln.type not in DRIVING_TYPES:
                        continue
                    t_in, t_out = tb[lid]
                    if float(np.max(np.abs(t_out - t_in))) < MIN_LANE_WIDTH_M:
                        narrow += 1
                        continue
                    lane = _piece_lane(road, sec, ln, lid, piece_no, mid, x, y, nx, ny, t_in, t_out)
                    plus_s_of[lane.id] = (lid < 0) ^ road.lht ^ ln.reversed
                    lanes.append(lane)
                    samples.append(lane.centerline_m[:: max(1, len(s) // 4)])
                    key = (road.id, k_sec, lid)
                    if key in ends:
                        piece_joins.append((ends[key][1], lane.id))
                        ends[key] = (ends[key][0], lane.id)
                    else:
                        ends[key] = (lane.id, lane.id)
    if narrow:
        warnings.append(
            f"{narrow} driving lane piece(s) never wider than {MIN_LANE_WIDTH_M} m skipped"
        )
    if not lanes:
        raise MapLoadError(problems + ["no driving lanes"], path)
    if strict and problems:
        raise MapLoadError(problems, path)

    frame, shift = _frame(
        root.findtext("header/geoReference"), np.vstack(samples), origin_latlon, warnings
    )
    _link(roads, root, lanes, plus_s_of, ends, piece_joins, problems)

    all_xy = np.vstack([np.vstack([ln.left_m, ln.right_m]) for ln in lanes])
    lat, lon = frame.to_wgs84(all_xy[:, 0], all_xy[:, 1])
    bounds = (float(np.min(lon)), float(np.min(lat)), float(np.max(lon)), float(np.max(lat)))
    if problems:
        log.debug("%s: %d problems, first: %s", path, len(problems), problems[0])
    name = os.path.splitext(os.path.basename(path))[0]
    return RawMap(
        name=name, frame=frame, lanes=lanes, warnings=warnings + problems, bounds_deg=bounds
    )


class _Joins:
    """Undirected joins between lane ends in s: ``(lane id, "s0"|"s1", lane id, "s0"|"s1")``
    with the smaller id first, so each join is held once."""

    def __init__(self, ends: dict[tuple[str, int, int], tuple[str, str]]) -> None:
        self._ends = ends
        self.joins: set[tuple[str, str, str, str]] = set()

    def end_of(self, road: _Road, k_sec: int, lid: int, at: str) -> str | None:
        """The id of the lane piece at end ``at`` of lane ``lid`` of section ``k_sec``."""
        got = self._ends.get((road.id, k_sec, lid))
        if got is None:
            return None
        return got[0] if at == "s0" else got[1]

    def join(self, a: str | None, ea: str, b: str | None, eb: str) -> None:
        if a and b and a != b:
            self.joins.add((a, ea, b, eb) if a < b else (b, eb, a, ea))


def _link(
    roads: dict[str, _Road],
    root: ET.Element,
    lanes: list[RawLane],
    plus_s_of: dict[str, bool],
    ends: dict[tuple[str, int, int], tuple[str, str]],
    piece_joins: list[tuple[str, str]],
    problems: list[str],
) -> None:
    """Fill ``successors_hint`` from lane, road and junction links.

    Links are undirected joins between lane ends in s (``(road, section, lane, "s0"|"s1")``);
    each lane enters at one end and leaves at the other by its travel direction, which turns
    a join into a successor.
    """
    joins = _Joins(ends)
    # Pieces of one section follow each other along s.
    for a_id, b_id in piece_joins:
        joins.join(a_id, "s1", b_id, "s0")
    for road in roads.values():
        _join_road(road, roads, joins)
    for jn in root.findall("junction"):
        _join_junction(jn, roads, joins, problems)

    by_id = {ln.id: ln for ln in lanes}

    def enters_at(ln: RawLane) -> str:
        return "s0" if plus_s_of[ln.id] else "s1"

    succ: dict[str, list[str]] = {}
    for a, ea, b, eb in joins.joins:
        la, lb = by_id[a], by_id[b]
        # a leaves at ea and b enters at eb -> b follows a; and the other way round.
        if ea != enters_at(la) and eb == enters_at(lb):
            succ.setdefault(a, []).append(b)
        if eb != enters_at(lb) and ea == enters_at(la):
            succ.setdefault(b, []).append(a)
    for ln in lanes:
        got = succ.get(ln.id)
        ln.successors_hint = tuple(sorted(set(got))) if got else None


def _join_road(road: _Road, roads: dict[str, _Road], joins: _Joins) -> None:
    """Joins from ``road``'s lane links between its sections and its road links to the
    roads before and after it."""
    n = len(road.sections)
    for k, sec in enumerate(road.sections):
        for lid, ln in sec.lanes.items():
            if k + 1 < n and ln.succ is not None:
                joins.join(
                    joins.end_of(road, k, lid, "s1"),
                    "s1",
                    joins.end_of(road, k + 1, ln.succ, "s0"),
                    "s0",
                )
            if k > 0 and ln.pred is not None:
                joins.join(
                    joins.end_of(road, k, lid, "s0"),
                    "s0",
                    joins.end_of(road, k - 1, ln.pred, "s1"),
                    "s1",
                )
    for which, k, at in (("successor", n - 1, "s1"), ("predecessor", 0, "s0")):
        if which not in road.links or not road.sections:
            continue
        etype, oid, cp = road.links[which]
        if etype != "road" or oid not in roads:
            continue
        other = roads[oid]
        if not other.sections:
            continue
        ok, oat = (0, "s0") if (cp or "start") == "start" else (len(other.sections) - 1, "s1")
        for lid, ln in road.sections[k].lanes.items():
            tgt = ln.succ if which == "successor" else ln.pred
            if tgt is not None:
                joins.join(
                    joins.end_of(road, k, lid, at), at, joins.end_of(other, ok, tgt, oat), oat
                )


def _join_junction(
    jn: ET.Element, roads: dict[str, _Road], joins: _Joins, problems: list[str]
) -> None:
    """Joins from a junction's connections: the incoming road's end at the junction to
    the connecting road's contact end, lane by lane (``laneLink``)."""
    jid = jn.get("id")
    for c in jn.findall("connection"):
        inc, con = roads.get(c.get("incomingRoad", "")), roads.get(c.get("connectingRoad", ""))
        if inc is None or con is None or not inc.sections or not con.sections:
            continue
        # Which end of the incoming road touches the junction.
        if inc.links.get("successor", (None, None))[:2] == ("junction", jid):
            ik, iat = len(inc.sections) - 1, "s1"
        elif inc.links.get("predecessor", (None, None))[:2] == ("junction", jid):
            ik, iat = 0, "s0"
        else:
            continue
        cp = c.get("contactPoint", "start")
        ck, cat = (0, "s0") if cp == "start" else (len(con.sections) - 1, "s1")
        for ll in c.findall("laneLink"):
            try:
                fr, to = int(ll.get("from", "")), int(ll.get("to", ""))
            except ValueError:
                problems.append(f"junction {jid}: bad laneLink {ll.attrib}")
                continue
            joins.join(joins.end_of(inc, ik, fr, iat), iat, joins.end_of(con, ck, to, cat), cat)
