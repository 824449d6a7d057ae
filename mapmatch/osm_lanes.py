"""OpenStreetMap roads with lane tags (``.osm`` XML, ``.osm.pbf``) as approximate lanes.

OSM is a standard-definition map: road centre lines (ways) with lane counts, no lane
geometry. Each drivable way (``highway`` in ``DRIVABLE_HIGHWAYS``) is split at the nodes it
shares with other drivable ways; every piece becomes one carriageway per travel direction
whose lanes are offsets of the way:

- lane counts: ``lanes``, ``lanes:forward``/``lanes:backward``, ``lanes:both_ways`` (a
  centre lane, not driven here), ``oneway`` (``yes``/``-1``; motorways and roundabouts are
  one-way); a two-way road with ``lanes`` and no split gives the extra lane to the forward
  side; without ``lanes`` one lane each way (``DEFAULT_ONEWAY_LANES`` when one-way);
- widths: ``width:lanes`` (and ``:forward``/``:backward``; ``lanes:width`` is read too),
  else ``width`` (the carriageway) shared equally, else ``DEFAULT_LANE_WIDTH_M`` per road
  class;
- position of the way: ``placement`` (``left_of:N``, ``middle_of:N``, ``right_of:N``, forward
  lanes counted from the left), else the middle of the carriageway; right-hand traffic (the
  backward lanes lie left of the forward ones);
- lane changes are allowed between the lanes of one carriageway (OSM has no markings:
  unknown = crossable);
- junctions (three or more way ends at a node) get short connector lanes from each
  incoming lane to the outgoing lanes it serves, each tagged ``left``/``right``/
  ``straight`` by its heading change; ``turn:lanes`` (``:forward``/``:backward``) on the way
  that ends at the junction say which lanes serve which turn (``left``, ``slight_left``,
  ``sharp_left`` -> left, likewise right, ``through``/none -> straight); without it the
  leftmost lane turns left, the rightmost turns right, every lane goes straight; the lanes
  of a road are trimmed back by ``JUNCTION_TRIM_M`` at junctions to leave room for them.
  The connectors of one turn are one carriageway that spans the road it joins: every lane
  of that road is reached (from the serving lane whose target is nearest), so a fix in the
  junction is answered among the lanes the car may be entering, with the lane model's
  doubt between them, not as a one-lane road;
- at a node where exactly two ways meet (a way split mid-road), lanes continue lane to
  lane: the same lane when the counts match; lanes added open on the side ``turn:lanes``
  of the wider way puts a turn pocket (leading left-only lanes), else on the right; lanes
  that end are those ``turn:lanes`` mark ``merge_to_right`` at the left edge, else the
  right edge; each joins its nearest lane (see ``_through_pairs``).

Lane ids are ``"w<way>.<piece>:<f|b><k>"`` (k from the left in travel direction, 0-based),
connectors ``"<from lane>><to lane>"``; carriageways ``"w<way>.<piece>:<f|b>"``. Every lane is
``approximate`` (``RawMap.precision``): lane-centred, not surveyed.
"""

from __future__ import annotations

import logging
import math
import os
import re
from collections import defaultdict
from dataclasses import dataclass

import numpy as np

from mapmatch.errors import MapLoadError
from mapmatch.formats import supported_formats_text
from mapmatch.frame import LocalFrame
from mapmatch.polyline import arc_length, clip_polyline, offset_polyline
from mapmatch.raw import RawLane, RawMap

log = logging.getLogger(__name__)

#: Lane width (m) when the way states none, by road class (link roads as their class).
DEFAULT_LANE_WIDTH_M: dict[str, float] = {
    "motorway": 3.5,
    "trunk": 3.5,
    "primary": 3.25,
    "secondary": 3.25,
    "tertiary": 3.0,
    "unclassified": 3.0,
    "residential": 3.0,
    "road": 3.0,
    "living_street": 2.75,
    "service": 2.75,
}
DRIVABLE_HIGHWAYS = frozenset(DEFAULT_LANE_WIDTH_M) | {
    f"{k}_link" for k in ("motorway", "trunk", "primary", "secondary", "tertiary")
}
DEFAULT_ONEWAY_LANES = {"motorway": 2, "trunk": 2}
JUNCTION_TRIM_M = 8.0  # lanes stop this far before a junction node (at most 40 % of a piece)
STRAIGHT_DEG = 40.0  # heading change below this through a junction is straight on
UTURN_DEG = 160.0  # and above this a U-turn (not connected)

_TURN = {
    "left": "left",
    "slight_left": "left",
    "sharp_left": "left",
    "right": "right",
    "slight_right": "right",
    "sharp_right": "right",
    "through": "straight",
    "none": "straight",
    "": "straight",
    "merge_to_left": "straight",
    "merge_to_right": "straight",
}


def _num(text: str | None) -> float | None:
    if text is None:
        return None
    m = re.match(r"\s*([0-9]+(?:\.[0-9]+)?)\s*(m)?\s*$", text.replace(",", "."))
    return float(m.group(1)) if m else None


def _int(text: str | None) -> int | None:
    v = _num(text)
    return int(v) if v is not None and v == int(v) and v >= 0 else None


def _heading(d: np.ndarray) -> float:
    return math.degrees(math.atan2(d[0], d[1])) % 360.0


@dataclass(slots=True)
class _Way:
    id: int
    tags: dict[str, str]
    nodes: list[int]
    xy: np.ndarray


@dataclass(slots=True)
class _Carriageway:
    """One travel direction of one piece: lanes left to right, their polylines."""

    name: str
    way: _Way
    forward: bool
    start_node: int
    end_node: int
    lanes: list[RawLane]
    turns: list[set[str]] | None  # per lane, from turn:lanes (only on the way's last piece)
    #: per lane, the raw ``turn:lanes`` tokens of the way's direction (on every piece): a
    #: split way's lanes that start or end there (pockets, merges) are told by them
    lane_tokens: list[set[str]] | None
    widths: list[float]
    center: np.ndarray  # way piece in travel direction (untrimmed), for headings


def _read(path: str, warnings: list[str]) -> tuple[list[_Way], np.ndarray, np.ndarray]:
    try:
        import osmium
    except ImportError as e:  # pragma: no cover - a dependency of the project
        raise MapLoadError("reading OpenStreetMap files needs the 'osmium' package", path) from e

    ways: list[_Way] = []
    missing = [0]

    class Handler(osmium.SimpleHandler):
        def way(self, w):  # noqa: D401 - osmium callback
            hw = w.tags.get("highway")
            if hw not in DRIVABLE_HIGHWAYS or w.tags.get("area") == "yes":
                return
            if w.tags.get("service") == "parking_aisle":
                return
            ids, ll = [], []
            for n in w.nodes:
                if not n.location.valid():
                    missing[0] += 1
                    continue
                ids.append(n.ref)
                ll.append((n.location.lat, n.location.lon))
            if len(ids) >= 2:
                ways.append(_Way(w.id, dict(w.tags), ids, np.array(ll, float)))

    try:
        Handler().apply_file(path, locations=True)
    except RuntimeError as e:
        raise MapLoadError(f"not a readable OpenStreetMap file ({e})", path) from e
    if missing[0]:
        warnings.append(f"{missing[0]} way node(s) without a location skipped")
    if not ways:
        raise MapLoadError(
            "no drivable highway=* ways (and no Lanelet2 lanelets); " + supported_formats_text(),
            path,
        )
    ll = np.vstack([w.xy for w in ways])
    return ways, ll[:, 0], ll[:, 1]


def _lane_layout(w: _Way, where: str, problems: list[str]):
    """(forward widths, backward widths, way offset to the carriageway's left edge)."""
    t = w.tags
    hw = t.get("highway", "road").removesuffix("_link")
    oneway = t.get("oneway", "")
    if t.get("junction") in ("roundabout", "circular") or hw == "motorway":
        oneway = oneway or "yes"
    is_oneway = oneway in ("yes", "1", "true", "-1")
    lanes = _int(t.get("lanes"))
    fwd, bwd = _int(t.get("lanes:forward")), _int(t.get("lanes:backward"))
    both = _int(t.get("lanes:both_ways")) or 0
    if t.get("lanes") is not None and lanes is None:
        problems.append(f"{where}: unreadable lanes={t['lanes']!r}; using the default")
    if is_oneway:
        nf, nb = (lanes or fwd or DEFAULT_ONEWAY_LANES.get(hw, 1)), 0
    else:
        if fwd is None and bwd is None:
            n = (lanes - both) if lanes else 2
            bwd = max(n // 2, 1 if n >= 2 else 0)
            fwd = max(n - bwd, 1)
        elif fwd is None:
            fwd = max((lanes - both - bwd) if lanes else 1, 0)
        elif bwd is None:
            bwd = max((lanes - both - fwd) if lanes else 1, 0)
        nf, nb = fwd, bwd
        if lanes is not None and nf + nb + both != lanes:
            problems.append(
                f"{where}: lanes={lanes} but lanes:forward + lanes:backward + both_ways = "
                f"{nf + nb + both}; using the forward/backward counts"
            )
    default = DEFAULT_LANE_WIDTH_M.get(hw, 3.0)
    total = _num(t.get("width"))
    if total is not None and nf + nb + both > 0:
        default = total / (nf + nb + both)

    def per_lane(keys: tuple[str, ...], n: int) -> list[float]:
        for k in keys:
            if k in t:
                vals = [_num(v) for v in t[k].split("|")]
                if len(vals) == n and all(v is not None and v > 0 for v in vals):
                    return [float(v) for v in vals]
                problems.append(f"{where}: {k}={t[k]!r} does not give {n} widths; ignored")
        return [default] * n

    if is_oneway:
        wf = per_lane(("width:lanes", "width:lanes:forward", "lanes:width"), nf)
        wb: list[float] = []
    else:
        wf = per_lane(("width:lanes:forward",), nf)
        wb = per_lane(("width:lanes:backward",), nb)
    w_both = default * both
    width = sum(wf) + sum(wb) + w_both
    left_edge = width / 2  # default: the way runs in the middle of the carriageway
    pl = t.get("placement", "")
    m = re.match(r"(left_of|middle_of|right_of):(\d+)$", pl)
    if m and 1 <= int(m.group(2)) <= nf:
        k = int(m.group(2))
        before = sum(wb) + w_both + sum(wf[: k - 1])
        left_edge = (
            before + {"left_of": 0.0, "middle_of": wf[k - 1] / 2, "right_of": wf[k - 1]}[m.group(1)]
        )
    elif pl and pl != "transition":
        problems.append(f"{where}: placement={pl!r} not understood; way taken as the middle")
    return wf, wb, w_both, left_edge, oneway == "-1"


def _turn_tokens(
    w: _Way, key: str, n: int, where: str, problems: list[str]
) -> list[set[str]] | None:
    """The raw tokens of ``turn:lanes``-style tag ``key`` per lane (``"none"`` for an empty
    lane), or None when the way has no such tag or it does not give ``n`` lanes."""
    v = w.tags.get(key)
    if v is None:
        return None
    parts = v.split("|")
    if len(parts) != n:
        problems.append(f"{where}: {key}={v!r} has {len(parts)} lanes, not {n}; ignored")
        return None
    return [{tok.strip() or "none" for tok in p.split(";")} for p in parts]


def _turn_classes(tokens: list[set[str]] | None) -> list[set[str]] | None:
    """Per lane, the turn classes (``left``/``straight``/``right``) its tokens serve."""
    if tokens is None:
        return None
    return [
        {_TURN.get(t, "straight") for t in ts if t != "reverse"} or {"straight"} for ts in tokens
    ]


def load_osm_lanes(path: str, strict: bool = False) -> RawMap:
    """Parse an OSM file's drivable ways into approximate lanes (see the module docstring)."""
    path = os.fspath(path)
    if not os.path.exists(path):
        raise MapLoadError("no such file", path)
    warnings: list[str] = []
    problems: list[str] = []
    ways, lat, lon = _read(path, warnings)
    frame = LocalFrame.tmerc(
        round(float(lat.min() + lat.max()) / 2, 6), round(float(lon.min() + lon.max()) / 2, 6)
    )
    _to_local(ways, frame)
    uses = _node_uses(ways)
    cws = [
        cw
        for w in ways
        if len(w.nodes) >= 2
        for cw in _way_carriageways(w, uses, f"way {w.id}", problems)
    ]
    if strict and problems:
        raise MapLoadError(problems, path)
    lanes = _connect(cws, warnings)
    if not lanes:
        raise MapLoadError(problems + ["no drivable lanes"], path)
    name = os.path.splitext(os.path.basename(path))[0].removesuffix(".osm")
    bounds = (float(lon.min()), float(lat.min()), float(lon.max()), float(lat.max()))
    return RawMap(
        name=name,
        frame=frame,
        lanes=lanes,
        warnings=warnings + problems,
        bounds_deg=bounds,
        precision="approximate",
    )


def _to_local(ways: list[_Way], frame: LocalFrame) -> None:
    """Each way's points in the map's metres, with repeated points (within 5 cm) dropped."""
    for w in ways:
        x, y = frame.to_local(w.xy[:, 0], w.xy[:, 1])
        xy = np.column_stack([x, y])
        keep = np.r_[True, np.linalg.norm(np.diff(xy, axis=0), axis=1) > 0.05]
        w.xy, w.nodes = xy[keep], [n for n, k in zip(w.nodes, keep, strict=True) if k]


def _node_uses(ways: list[_Way]) -> dict[int, int]:
    """How many ways pass through or end at each node: nodes where ways meet split them
    into pieces."""
    uses: dict[int, int] = defaultdict(int)
    for w in ways:
        for k, n in enumerate(w.nodes):
            uses[n] += 1 if 0 < k < len(w.nodes) - 1 else 1
    return uses


def _way_carriageways(
    w: _Way, uses: dict[int, int], where: str, problems: list[str]
) -> list[_Carriageway]:
    """The carriageways of one way: a piece between junction nodes, per direction with
    lanes; the turn lanes of a direction go on its last piece."""
    wf, wb, w_both, left_edge, reverse = _lane_layout(w, where, problems)
    if reverse:
        w.xy, w.nodes = w.xy[::-1].copy(), w.nodes[::-1]
    cuts = (
        [0] + [k for k in range(1, len(w.nodes) - 1) if uses[w.nodes[k]] > 1] + [len(w.nodes) - 1]
    )
    pieces = list(zip(cuts[:-1], cuts[1:], strict=True))
    tf = _turn_tokens(w, "turn:lanes:forward" if wb else "turn:lanes", len(wf), where, problems)
    if tf is None and not wb:
        tf = _turn_tokens(w, "turn:lanes:forward", len(wf), where, problems)
    tb = _turn_tokens(w, "turn:lanes:backward", len(wb), where, problems) if wb else None
    t_c = left_edge - sum(wb) - w_both  # the centre line between the two directions
    out: list[_Carriageway] = []
    for k_piece, (a, b) in enumerate(pieces):
        p = w.xy[a : b + 1]
        if np.linalg.norm(np.diff(p, axis=0), axis=1).sum() < 0.5:
            continue
        base = f"w{w.id}.{k_piece}"
        for forward, widths in ((True, wf), (False, wb)):
            if not widths:
                continue
            cw = _Carriageway(
                name=f"{base}:{'f' if forward else 'b'}",
                way=w,
                forward=forward,
                start_node=w.nodes[a] if forward else w.nodes[b],
                end_node=w.nodes[b] if forward else w.nodes[a],
                lanes=[],
                turns=_turn_classes(tf if forward else tb)
                if k_piece == (len(pieces) - 1 if forward else 0)
                else None,
                lane_tokens=tf if forward else tb,
                widths=widths,
                center=p if forward else p[::-1],
            )
            cw.lanes.extend(_piece_lanes(cw, p, t_c, w_both))
            out.append(cw)
    return out


def _piece_lanes(cw: _Carriageway, p: np.ndarray, t_c: float, w_both: float) -> list[RawLane]:
    """The lanes of carriageway ``cw`` on way piece ``p`` (in the way's direction), left
    to right in their travel direction; ``t_c`` is the centre line's offset from the way
    (+ left), ``w_both`` the width of the lanes shared by both directions."""
    w, widths, forward = cw.way, cw.widths, cw.forward
    edges = np.r_[0.0, np.cumsum(widths)]
    lanes = []
    for j, wid in enumerate(widths):
        if forward:
            tl, tr = t_c - edges[j], t_c - edges[j + 1]
            left, right = offset_polyline(p, tl), offset_polyline(p, tr)
            mid = offset_polyline(p, 0.5 * (tl + tr))
        else:
            tl, tr = t_c + w_both + edges[j], t_c + w_both + edges[j + 1]
            left = offset_polyline(p, tl)[::-1]
            right = offset_polyline(p, tr)[::-1]
            mid = offset_polyline(p, 0.5 * (tl + tr))[::-1]
        lanes.append(
            RawLane(
                id=f"{cw.name}{j}",
                left_m=left,
                right_m=right,
                left_marking="virtual" if j > 0 else "line_thin:solid",
                right_marking="virtual" if j < len(widths) - 1 else "road_border",
                change_left=True,
                change_right=True,
                subtype=w.tags.get("highway", "road"),
                road_hint=cw.name,
                index_hint=j,
                centerline_m=mid,
                width_m=np.full(len(mid), wid),
            )
        )
    return lanes


def _trim(lane: RawLane, start_m: float, end_m: float) -> None:
    c = lane.centerline_m
    s = float(arc_length(c)[-1])
    a, b = start_m, s - end_m
    if b - a < 1.0:
        return
    lane.centerline_m = clip_polyline(c, a, b)
    # Boundaries are cut at the same fractions (they run beside the centre line).
    for name in ("left_m", "right_m"):
        p = getattr(lane, name)
        sp = float(arc_length(p)[-1])
        setattr(lane, name, clip_polyline(p, a * sp / s, sp - end_m * sp / s))
    lane.width_m = np.full(len(lane.centerline_m), float(lane.width_m[0]))


def _connector(a: RawLane, b: RawLane, turn: str, name: str, hint: str, idx: int) -> RawLane:
    """A lane from the end of ``a`` to the start of ``b``: a cubic Hermite centre line."""
    p0, p1 = a.centerline_m[-1], b.centerline_m[0]
    d0 = a.centerline_m[-1] - a.centerline_m[-2]
    d1 = b.centerline_m[1] - b.centerline_m[0]
    d0 /= max(np.linalg.norm(d0), 1e-9)
    d1 /= max(np.linalg.norm(d1), 1e-9)
    L = float(np.linalg.norm(p1 - p0))
    k = max(2, math.ceil(L))
    t = np.linspace(0.0, 1.0, k + 1)[:, None]
    h00, h10, h01, h11 = (
        2 * t**3 - 3 * t**2 + 1,
        t**3 - 2 * t**2 + t,
        -2 * t**3 + 3 * t**2,
        t**3 - t**2,
    )
    c = h00 * p0 + h10 * L * d0 + h01 * p1 + h11 * L * d1
    w = 0.5 * (float(a.width_m[0]) + float(b.width_m[0]))
    return RawLane(
        id=name,
        left_m=offset_polyline(c, w / 2),
        right_m=offset_polyline(c, -w / 2),
        left_marking="virtual",
        right_marking="virtual",
        change_left=True,
        change_right=True,
        subtype="junction",
        turn_direction=turn,
        road_hint=hint,
        index_hint=idx,
        successors_hint=(b.id,),
        centerline_m=c,
        width_m=np.full(len(c), w),
    )


def _targets(n_from: int, lanes_out: int, side: str) -> list[int]:
    """Outgoing lane for each of ``n_from`` lanes: left turns fill from the left, right
    turns from the right, straight on spreads them over the outgoing lanes."""
    if side == "left":
        return [min(i, lanes_out - 1) for i in range(n_from)]
    if side == "right":
        return [max(lanes_out - n_from + i, 0) for i in range(n_from)]
    if n_from == 1:
        return [0] if lanes_out == 1 else [min(lanes_out - 1, 0)]
    return [
        round(i * (lanes_out - 1) / (n_from - 1)) if lanes_out > 1 else 0 for i in range(n_from)
    ]


def _connector_pairs(serve: list[int], n_out: int, side: str) -> list[tuple[int, int]]:
    """``(incoming lane, outgoing lane)`` of each connector of one turn, left to right.

    Each serving lane (sorted) goes to its target (:func:`_targets`), and every outgoing
    lane no serving lane targets is reached from the serving lane whose target is nearest:
    a turn's connectors span the carriageway they join, so a fix on them is answered
    among that carriageway's lanes (where the car may still end up) instead of among the
    few serving lanes (one, for a turn from the edge lane: a carriageway of one lane, so a
    lane answered with certainty inside a junction, where nothing has told it apart from
    the other lanes of the road ahead). The order (by outgoing, then incoming lane) keeps
    connectors from crossing."""
    if not serve:
        return []
    tgt = _targets(len(serve), n_out, side)
    pairs = set(zip(serve, tgt, strict=True))
    for j in set(range(n_out)) - set(tgt):
        q = min(range(len(serve)), key=lambda q: (abs(tgt[q] - j), q))
        pairs.add((serve[q], j))
    return sorted(pairs, key=lambda p: (p[1], p[0]))


def _edge_lanes(tokens: list[set[str]] | None, side: str, kinds: set[str]) -> int:
    """How many lanes at the ``side`` edge (``"left"``/``"right"``) have ``turn:lanes``
    tokens all among ``kinds``."""
    if not tokens:
        return 0
    seq = tokens if side == "left" else tokens[::-1]
    k = 0
    while k < len(seq) and seq[k] <= kinds:
        k += 1
    return k


_LEFT_ONLY = {"left", "slight_left", "sharp_left"}


def _through_pairs(a: _Carriageway, b: _Carriageway) -> list[tuple[int, int]]:
    """``(lane of a, lane of b)`` where a road goes on from ``a`` into ``b`` (a way
    split mid-road): lane to lane when the counts match. Where ``b`` has more lanes, the
    added ones open on the side its ``turn:lanes`` give turn-only lanes (a left pocket:
    leading ``left`` lanes without ``through``), else on the right (right-hand traffic: the
    lanes keep the road's centre line), and the edge lane of ``a`` beside them branches
    into them. Where ``b`` has fewer, the ending lanes are those ``a``'s ``turn:lanes``
    mark ``merge_to_right`` at the left edge (else at the right edge: ``merge_to_left`` or
    untagged), and each joins its nearest lane of ``b``. Every lane of each side has a
    partner, so the lane graph neither ends nor starts lanes out of nowhere."""
    na, nb = len(a.lanes), len(b.lanes)
    if na == nb:
        return [(i, i) for i in range(na)]
    if nb > na:
        extra = nb - na
        first = min(_edge_lanes(b.lane_tokens, "left", _LEFT_ONLY), extra)  # a left pocket
        pairs = [(i, i + first) for i in range(na)]
        pairs += [(0, j) for j in range(first)]
        pairs += [(na - 1, j) for j in range(first + na, nb)]
        return sorted(pairs, key=lambda p: (p[1], p[0]))
    extra = na - nb
    drop_left = min(_edge_lanes(a.lane_tokens, "left", {"merge_to_right"}), extra)
    return [(i, min(max(i - drop_left, 0), nb - 1)) for i in range(na)]


def _sides(ds: list[float], turns: list[set[str]] | None) -> list[str]:
    """Turn class of each outgoing road from its heading change ``ds`` (deg, > 0 right).

    By angle alone: straight within ``STRAIGHT_DEG``, else left or right. With ``turn:lanes``
    the tagged classes are what the junction offers: as many roads as classes are matched
    in angle order (a fork whose branches both bend less than 40 deg is "left" and
    "straight" when the lanes say so); a tagged class no road got takes the extreme road
    on its side (the straightest for "straight")."""
    by_angle = ["straight" if abs(d) < STRAIGHT_DEG else ("right" if d > 0 else "left") for d in ds]
    if not turns:
        return by_angle
    order = ["left", "straight", "right"]
    present = [c for c in order if any(c in t for t in turns)]
    idx = sorted(range(len(ds)), key=lambda i: ds[i])
    if len(present) == len(ds):
        out = [""] * len(ds)
        for rank, i in enumerate(idx):
            out[i] = present[rank]
        return out
    out = list(by_angle)
    for c in present:
        if c in out:
            continue
        i = (
            idx[0]
            if c == "left"
            else idx[-1]
            if c == "right"
            else min(idx, key=lambda q: abs(ds[q]))
        )
        if out.count(out[i]) > 1 or out[i] not in present:
            out[i] = c
    return out


def _junction_nodes(cws: list[_Carriageway]) -> set[int]:
    """Nodes where three or more way pieces meet (both directions share a piece)."""
    degree: dict[int, set[str]] = defaultdict(set)
    for cw in cws:
        piece = cw.name.rsplit(":", 1)[0]
        degree[cw.start_node].add(piece)
        degree[cw.end_node].add(piece)
    return {n for n, ps in degree.items() if len(ps) >= 3}


def _trim_at_junctions(cws: list[_Carriageway], junction: set[int]) -> None:
    """Shorten lanes by ``JUNCTION_TRIM_M`` at a junction end (at most 40 % of a short
    piece) to make room for the connectors."""
    for cw in cws:
        trim_a = JUNCTION_TRIM_M if cw.start_node in junction else 0.0
        trim_b = JUNCTION_TRIM_M if cw.end_node in junction else 0.0
        if trim_a or trim_b:
            length = float(np.linalg.norm(np.diff(cw.center, axis=0), axis=1).sum())
            scale = min(1.0, 0.4 * length / max(trim_a + trim_b, 1e-9))
            for ln in cw.lanes:
                _trim(ln, trim_a * scale, trim_b * scale)


def _turn_plan(
    a: _Carriageway, outs: list[_Carriageway], ds: list[float]
) -> list[tuple[_Carriageway, str, list[int]]]:
    """At a junction, ``(outgoing carriageway, turn class, lanes of a that serve it)``
    for each road ``a`` may take (heading changes ``ds``); every lane of ``a`` serves one."""
    n = len(a.lanes)
    sides = _sides(ds, a.turns)
    served: set[int] = set()
    plan = []
    for b, side in zip(outs, sides, strict=True):
        if len(outs) == 1:
            serve = list(range(n))
        elif a.turns is not None and any(side in t for t in a.turns):
            serve = [i for i in range(n) if side in a.turns[i]]
        else:
            # untagged (or a turn the tags do not name): the edge lane on its side
            serve = [0] if side == "left" else [n - 1] if side == "right" else list(range(n))
        served.update(serve)
        plan.append((b, side, serve))
    # A lane the tags send nowhere (e.g. "left" with no road to the left) takes the
    # road nearest in turn order rather than ending the lane graph.
    rank = {"left": 0, "straight": 1, "right": 2}
    for i in sorted(set(range(n)) - served):
        want = min((rank[c] for c in (a.turns[i] if a.turns else {"straight"})), default=1)
        k = min(range(len(plan)), key=lambda q: (abs(rank[plan[q][1]] - want), q))
        plan[k][2].append(i)
    return plan


def _connect(cws: list[_Carriageway], warnings: list[str]) -> list[RawLane]:
    """Successors at every node: direct at two-way meetings, connectors at junctions."""
    arriving: dict[int, list[_Carriageway]] = defaultdict(list)
    leaving: dict[int, list[_Carriageway]] = defaultdict(list)
    for cw in cws:
        arriving[cw.end_node].append(cw)
        leaving[cw.start_node].append(cw)
    junction = _junction_nodes(cws)
    _trim_at_junctions(cws, junction)
    out: list[RawLane] = [ln for cw in cws for ln in cw.lanes]
    succ: dict[str, list[str]] = defaultdict(list)
    connectors: list[RawLane] = []
    for node, ins in arriving.items():
        outs = leaving.get(node, [])
        for a in ins:
            same_piece = a.name.rsplit(":", 1)[0]
            cand = [b for b in outs if b.name.rsplit(":", 1)[0] != same_piece]
            if not cand:
                continue
            h_in = _heading(a.center[-1] - a.center[-2])
            # What ``a`` may reach; ``outs`` itself stays whole for the next arrival.
            reach, ds = [], []
            for b in cand:
                d = (_heading(b.center[1] - b.center[0]) - h_in + 180.0) % 360.0 - 180.0
                if abs(d) <= UTURN_DEG:
                    reach.append(b)
                    ds.append(d)
            if not reach:
                continue
            if node not in junction:
                # two ways meeting: lanes go on directly
                for b in reach:
                    for i, j in _through_pairs(a, b):
                        succ[a.lanes[i].id].append(b.lanes[j].id)
                continue
            for b, side, serve in _turn_plan(a, reach, ds):
                hint = f"{a.name}>{b.name}"
                for k, (i, j) in enumerate(
                    _connector_pairs(sorted(set(serve)), len(b.lanes), side)
                ):
                    c = _connector(
                        a.lanes[i], b.lanes[j], side, f"{a.lanes[i].id}>{b.lanes[j].id}", hint, k
                    )
                    connectors.append(c)
                    succ[a.lanes[i].id].append(c.id)
    for ln in out:
        ln.successors_hint = tuple(dict.fromkeys(succ.get(ln.id, ())))
    n_dup = len(connectors) - len({c.id for c in connectors})
    if n_dup:
        warnings.append(f"{n_dup} duplicate junction connectors dropped")
    seen: set[str] = set()
    for c in connectors:
        if c.id not in seen:
            seen.add(c.id)
            out.append(c)
    return out
