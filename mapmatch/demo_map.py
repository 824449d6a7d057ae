"""A deterministic Lanelet2 map of a small city of our own (the service's default map).

Layout (local metres, x east, y north, origin ``DEMO_ORIGIN``): a rounded-rectangle ring
road 900 m x 500 m driven in both directions (right-hand traffic), with 1 to 5 lanes a side
changing at the corners (lanes that end, lanes that begin), a curved east side, and a
T-junction on the south side where a 2+2 cross street leaves northwards: a left-turn-only
lane for eastbound traffic, a straight-or-right lane for westbound traffic, and left/right
turns out of the cross street, all tagged with ``turn_direction``. Markings: dashed between
same-direction lanes, solid at the edges, solid_solid in the middle, virtual in the junction.

``generate_demo_map()`` returns the OSM text; the same call always returns the same bytes
(the committed ``mapmatch/data/demo_city.osm``).
"""

from __future__ import annotations

import math
from importlib import resources

import numpy as np

from mapmatch.frame import LocalFrame

DEMO_ORIGIN = (50.9375, 6.9603)  # (lat_deg, lon_deg)
LANE_W = 3.5
_MAX_LANELET_M = 60.0
_STEP_M = 4.0
_R = 80.0
_X0, _X1, _Y0, _Y1 = 0.0, 900.0, 0.0, 500.0
_CROSS_X = 450.0
_CROSS_LEN = 250.0


def demo_map_path() -> str:
    """Path of the committed demo map inside the installed package."""
    return str(resources.files("mapmatch") / "data" / "demo_city.osm")


def _ref_path() -> tuple[np.ndarray, list[float]]:
    """Dense CCW ring polyline (0.25 m) and the stations where its pieces start."""
    pts: list[np.ndarray] = []
    marks: list[float] = []

    def straight(a, b):
        n = max(2, int(math.dist(a, b) / 0.25))
        t = np.linspace(0, 1, n, endpoint=False)[:, None]
        return np.asarray(a) + (np.asarray(b) - np.asarray(a)) * t

    def arc(c, a0, a1):
        n = max(2, int(abs(a1 - a0) * _R / 0.25))
        t = np.linspace(a0, a1, n, endpoint=False)
        return np.column_stack([c[0] + _R * np.cos(t), c[1] + _R * np.sin(t)])

    def bulge():
        n = int((_Y1 - _Y0 - 2 * _R) / 0.25)
        t = np.linspace(0, 1, n, endpoint=False)
        return np.column_stack(
            [_X1 + 30.0 * np.sin(np.pi * t) ** 2, _Y0 + _R + t * (_Y1 - _Y0 - 2 * _R)]
        )

    pieces = [
        straight((_X0 + _R, _Y0), (_X1 - _R, _Y0)),  # south, eastwards
        arc((_X1 - _R, _Y0 + _R), -np.pi / 2, 0.0),
        bulge(),  # east, northwards, curved
        arc((_X1 - _R, _Y1 - _R), 0.0, np.pi / 2),
        straight((_X1 - _R, _Y1), (_X0 + _R, _Y1)),  # north, westwards
        arc((_X0 + _R, _Y1 - _R), np.pi / 2, np.pi),
        straight((_X0, _Y1 - _R), (_X0, _Y0 + _R)),  # west, southwards
        arc((_X0 + _R, _Y0 + _R), np.pi, 1.5 * np.pi),
    ]
    s = 0.0
    for p in pieces:
        marks.append(s)
        pts.append(p)
        s += float(np.linalg.norm(np.diff(np.vstack([p, p[-1:]]), axis=0), axis=1).sum())
    path = np.vstack(pts + [pts[0][:1]])
    return path, marks


class _Writer:
    def __init__(self, frame: LocalFrame) -> None:
        self.frame = frame
        self.nodes: dict[tuple[int, int], int] = {}
        self.node_xy: list[tuple[float, float]] = []
        self.ways: list[tuple[list[int], dict[str, str]]] = []
        self.rels: list[tuple[int, int, dict[str, str]]] = []
        self.next_id = 1

    def _id(self) -> int:
        i = self.next_id
        self.next_id += 1
        return i

    def node(self, x: float, y: float) -> int:
        key = (round(x * 1000), round(y * 1000))  # points at the same mm are one node
        if key not in self.nodes:
            self.nodes[key] = self._id()
            self.node_xy.append((key[0] / 1000, key[1] / 1000))
        return self.nodes[key]

    def way(self, pts: np.ndarray, type_: str, subtype: str | None) -> int:
        ids = [self.node(float(x), float(y)) for x, y in pts]
        tags = {"type": type_}
        if subtype:
            tags["subtype"] = subtype
        wid = self._id()
        self.ways.append((wid, ids, tags))
        return wid

    def lanelet(self, left: int, right: int, turn: str | None = None) -> int:
        tags = {"location": "urban", "one_way": "yes", "subtype": "road", "type": "lanelet"}
        if turn:
            tags["turn_direction"] = turn
        rid = self._id()
        self.rels.append((rid, left, right, tags))
        return rid

    def text(self) -> str:
        xs = np.array([p[0] for p in self.node_xy])
        ys = np.array([p[1] for p in self.node_xy])
        lat, lon = self.frame.to_wgs84(xs, ys)
        out = [
            "<?xml version='1.0' encoding='UTF-8'?>",
            "<osm version='0.6' generator='lanenav demo-map'>",
        ]
        ids = list(self.nodes.values())
        for i, nid in enumerate(ids):
            out.append(f"  <node id='{nid}' version='1' lat='{lat[i]:.10f}' lon='{lon[i]:.10f}' />")
        for wid, nds, tags in self.ways:
            out.append(f"  <way id='{wid}' version='1'>")
            out.extend(f"    <nd ref='{n}' />" for n in nds)
            out.extend(f"    <tag k='{k}' v='{v}' />" for k, v in tags.items())
            out.append("  </way>")
        for rid, left, right, tags in self.rels:
            out.append(f"  <relation id='{rid}' version='1'>")
            out.append(f"    <member type='way' ref='{left}' role='left' />")
            out.append(f"    <member type='way' ref='{right}' role='right' />")
            out.extend(f"    <tag k='{k}' v='{v}' />" for k, v in tags.items())
            out.append("  </relation>")
        out.append("</osm>")
        return "\n".join(out) + "\n"


def _hermite(p0, d0, p1, d1, n: int = 12) -> np.ndarray:
    """Cubic Hermite curve from p0 (direction d0) to p1 (direction d1), ``n`` points."""
    t = np.linspace(0, 1, n)[:, None]
    L = float(np.linalg.norm(np.asarray(p1) - np.asarray(p0)))
    h00, h10, h01, h11 = (
        2 * t**3 - 3 * t**2 + 1,
        t**3 - 2 * t**2 + t,
        -2 * t**3 + 3 * t**2,
        t**3 - t**2,
    )
    return h00 * p0 + h10 * L * np.asarray(d0) + h01 * p1 + h11 * L * np.asarray(d1)


class _Ring:
    """The ring's reference path by station: ``at(s, off)`` is the point ``off`` metres
    left of the ring direction (counter-clockwise) at stations ``s``."""

    def __init__(self) -> None:
        path, self.marks = _ref_path()
        seg = np.linalg.norm(np.diff(path, axis=0), axis=1)
        self._cum = np.r_[0.0, np.cumsum(seg)]
        self.total = float(self._cum[-1])
        tan = np.gradient(path, axis=0)
        tan /= np.linalg.norm(tan, axis=1, keepdims=True)
        self._path = path
        self._nrm = np.column_stack([-tan[:, 1], tan[:, 0]])  # left of the ring direction

    def at(self, s: np.ndarray, off: float) -> np.ndarray:
        s = np.asarray(s, float)
        cum, path, nrm = self._cum, self._path, self._nrm
        p = np.column_stack([np.interp(s, cum, path[:, 0]), np.interp(s, cum, path[:, 1])])
        n = np.column_stack([np.interp(s, cum, nrm[:, 0]), np.interp(s, cum, nrm[:, 1])])
        n /= np.linalg.norm(n, axis=1, keepdims=True)
        return p + off * n

    def sections(self) -> list[tuple[float, float, int, int, str]]:
        """``(start station, end station, forward lanes (ring direction), backward lanes,
        kind)`` around the ring; kind ``box`` is the south junction."""
        marks, total = self.marks, self.total
        # South side junction box: the cross street's width plus 4 m each side for the corners.
        box0 = _CROSS_X - _X0 - _R - 2 * LANE_W - 4.0
        box1 = box0 + 4 * LANE_W + 8.0
        return [
            (0.0, box0, 4, 5, "road"),
            (box0, box1, 4, 5, "box"),
            (box1, marks[1], 4, 5, "road"),
            (marks[1], marks[2], 3, 4, "road"),
            (marks[2], marks[3], 2, 3, "road"),
            (marks[3], marks[4], 2, 2, "road"),
            (marks[4], marks[5], 3, 3, "road"),
            (marks[5], marks[6], 2, 2, "road"),
            (marks[6], marks[7], 1, 1, "road"),
            (marks[7], total, 2, 3, "road"),
        ]


#: A lanelet end where a junction turn attaches: (relation id, left point, right point).
_End = tuple[int, np.ndarray, np.ndarray]


def _write_ring(wr: _Writer, ring: _Ring) -> dict[tuple[str, int], _End]:
    """The ring's boundaries and lanelets, in chunks of at most ``_MAX_LANELET_M``; returns
    the lanelet ends beside the junction box, keyed ``(side, lane)`` with side one of
    ``east_in``, ``east_out``, ``west_in``, ``west_out``."""
    ends: dict[tuple[str, int], _End] = {}
    at = ring.at
    for si, (s0, s1, nf, nb, kind) in enumerate(ring.sections()):
        n_chunks = max(1, math.ceil((s1 - s0) / _MAX_LANELET_M))
        edges = np.linspace(s0, s1, n_chunks + 1)
        for ci in range(n_chunks):
            a, b = edges[ci], edges[ci + 1]
            ss = np.linspace(a, b, max(2, math.ceil((b - a) / _STEP_M) + 1))
            virtual = kind == "box"

            def mark(j, n, centre="solid_solid", virtual=virtual):
                if virtual:
                    return ("virtual", None)
                if j == 0:
                    return ("line_thin", centre)
                return ("line_thin", "dashed" if j < n else "solid")

            centre = wr.way(at(ss, 0.0), *mark(0, 1))
            fwd = [centre] + [wr.way(at(ss, -j * LANE_W), *mark(j, nf)) for j in range(1, nf + 1)]
            # Backward boundaries are drawn in their own travel direction (against the ring).
            back = [centre] + [
                wr.way(at(ss[::-1], j * LANE_W), *mark(j, nb)) for j in range(1, nb + 1)
            ]
            before_box = si == 0 and ci == n_chunks - 1
            after_box = si == 2 and ci == 0
            for k in range(nf):
                if virtual and k == 0:
                    continue  # eastbound lane 0 is left-turn only: no straight path
                rid = wr.lanelet(fwd[k], fwd[k + 1], "straight" if virtual else None)
                if before_box:
                    ends[("east_in", k)] = (
                        rid,
                        at(ss[-1:], -k * LANE_W)[0],
                        at(ss[-1:], -(k + 1) * LANE_W)[0],
                    )
                if after_box:
                    ends[("east_out", k)] = (
                        rid,
                        at(ss[:1], -k * LANE_W)[0],
                        at(ss[:1], -(k + 1) * LANE_W)[0],
                    )
            for k in range(nb):
                rid = wr.lanelet(back[k], back[k + 1], "straight" if virtual else None)
                if after_box:
                    ends[("west_in", k)] = (
                        rid,
                        at(ss[:1], k * LANE_W)[0],
                        at(ss[:1], (k + 1) * LANE_W)[0],
                    )
                if before_box:
                    ends[("west_out", k)] = (
                        rid,
                        at(ss[-1:], k * LANE_W)[0],
                        at(ss[-1:], (k + 1) * LANE_W)[0],
                    )
    return ends


def _write_cross_street(wr: _Writer) -> tuple[dict[int, _End], dict[int, _End]]:
    """The 2+2 cross street northwards from the inner edge of the south side (y = 5
    lanes); returns the ends at the junction of its northbound lanes (their first
    lanelets) and of its southbound lanes (their last), keyed by lane."""
    y_start = 5 * LANE_W
    n_chunks = math.ceil(_CROSS_LEN / _MAX_LANELET_M)
    ys = np.linspace(y_start, y_start + _CROSS_LEN, n_chunks + 1)
    north_first: dict[int, _End] = {}
    south_last: dict[int, _End] = {}
    for ci in range(n_chunks):
        yy = np.linspace(ys[ci], ys[ci + 1], max(2, math.ceil((ys[ci + 1] - ys[ci]) / _STEP_M) + 1))

        def line(x, rev=False, yy=yy):
            p = np.column_stack([np.full_like(yy, x), yy])
            return p[::-1] if rev else p

        centre = wr.way(line(_CROSS_X), "line_thin", "solid")
        nb_ = [centre] + [
            wr.way(line(_CROSS_X + j * LANE_W), "line_thin", "dashed" if j < 2 else "solid")
            for j in (1, 2)
        ]
        sb_ = [centre] + [
            wr.way(
                line(_CROSS_X - j * LANE_W, rev=True), "line_thin", "dashed" if j < 2 else "solid"
            )
            for j in (1, 2)
        ]
        for k in range(2):
            rid = wr.lanelet(nb_[k], nb_[k + 1])
            if ci == 0:
                north_first[k] = (
                    rid,
                    np.array([_CROSS_X + k * LANE_W, y_start]),
                    np.array([_CROSS_X + (k + 1) * LANE_W, y_start]),
                )
            rid = wr.lanelet(sb_[k], sb_[k + 1])
            if ci == 0:
                south_last[k] = (
                    rid,
                    np.array([_CROSS_X - k * LANE_W, y_start]),
                    np.array([_CROSS_X - (k + 1) * LANE_W, y_start]),
                )
    return north_first, south_last


def _write_turns(
    wr: _Writer,
    ring_ends: dict[tuple[str, int], _End],
    north_first: dict[int, _End],
    south_last: dict[int, _End],
) -> None:
    """The four turning lanelets of the T-junction (virtual boundaries, Hermite curves)."""
    east, west, north, south = (1.0, 0.0), (-1.0, 0.0), (0.0, 1.0), (0.0, -1.0)

    def connector(src, d0, dst, d1, turn):
        _, l0, r0 = src
        _, l1, r1 = dst
        lw = wr.way(_hermite(l0, d0, l1, d1), "virtual", None)
        rw = wr.way(_hermite(r0, d0, r1, d1), "virtual", None)
        wr.lanelet(lw, rw, turn)

    connector(ring_ends[("east_in", 0)], east, north_first[0], north, "left")
    connector(ring_ends[("west_in", 4)], west, north_first[1], north, "right")
    connector(south_last[0], south, ring_ends[("east_out", 0)], east, "left")
    connector(south_last[1], south, ring_ends[("west_out", 4)], west, "right")


def generate_demo_map() -> str:
    """The demo city as Lanelet2 OSM text (deterministic: ids are handed out in the order
    the pieces are written, ring, cross street, turns)."""
    wr = _Writer(LocalFrame.tmerc(*DEMO_ORIGIN))
    ring_ends = _write_ring(wr, _Ring())
    north_first, south_last = _write_cross_street(wr)
    _write_turns(wr, ring_ends, north_first, south_last)
    return wr.text()
