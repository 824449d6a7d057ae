"""Lane-change guidance: which lanes serve the next manoeuvre and how many changes to get there.

The look-ahead follows the driver's lane forward through its successors. At each step the
cross-section of the reference lane is taken (same-direction lanes side by side); for every
lane in it, its *exits* are the manoeuvres its successors offer: one untagged successor is
the road going on (``straight``); with several successors each is classified by its
``turn_direction`` tag, else by its heading change (> 30 deg clockwise = ``right``); no
successor = the lane ends. The first cross-section where some lane's exits are not just
``straight`` is a decision point; if some lane there offers the manoeuvre, those lanes are
the targets (mapped back to the current cross-section, clipped to its edge lanes where a
turn pocket opens beside the road), and ``distance_m`` is the distance along the road to
its end. ``maneuver=None`` means follow the road: every lane that does not end is a target.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import shapely

from mapmatch.lanegraph import Lane, LaneGraph
from mapmatch.types import Guidance, RoadMatch

MANEUVERS = ("straight", "left", "right")
LOOKAHEAD_M = 2000.0


def _exits(g: LaneGraph, ln: Lane) -> set[str]:
    succ = [g.by_id[s] for s in ln.successors]
    if not succ:
        return set()
    if len(succ) == 1 and succ[0].turn_direction not in ("left", "right"):
        return {"straight"}
    return {s.turn for s in succ}  # classify_turn, computed at load


def _message(action: str, lanes: int) -> str:
    if action == "keep":
        return "Keep your lane"
    side = "left" if action == "change_left" else "right"
    return f"Move {lanes} lane{'s' if lanes != 1 else ''} to the {side}"


def compute_guidance(
    g: LaneGraph,
    match: RoadMatch,
    lane_from_left: int,
    target_lanes: Sequence[int] | None = None,
    maneuver: str | None = None,
    lookahead_m: float = LOOKAHEAD_M,
) -> Guidance:
    """Guidance for a driver in lane ``lane_from_left`` (0 = leftmost) of ``match``.

    ``target_lanes`` (lanes from the left in ``match``) wins over ``maneuver``
    (``"straight"``, ``"left"``, ``"right"``). ``distance_m`` is metres along the driver's
    lane to the end of the decision point's lanes, or None if none is within ``lookahead_m``.
    """
    n0 = match.lane_count
    _check_request(n0, lane_from_left, target_lanes, maneuver)
    found, decision_dist = _decision_point(
        g, match, lane_from_left, target_lanes, maneuver, lookahead_m
    )
    if target_lanes is not None:
        found = tuple(sorted(set(target_lanes)))
    if found is None:
        if maneuver is None:
            found = tuple(range(n0))
        else:
            return Guidance(
                action="keep",
                lanes=0,
                target_lanes=(),
                distance_m=None,
                message=f"No {maneuver} turn within {lookahead_m:.0f} m; keep your lane",
            )
    if lane_from_left in found:
        action, lanes = "keep", 0
    else:
        t = min(found, key=lambda i: (abs(i - lane_from_left), i))
        lanes = abs(t - lane_from_left)
        action = "change_left" if t < lane_from_left else "change_right"
    return Guidance(
        action=action,
        lanes=lanes,
        target_lanes=found,
        distance_m=None if decision_dist is None else float(decision_dist),
        message=_message(action, lanes),
    )


def _check_request(
    n0: int, lane_from_left: int, target_lanes: Sequence[int] | None, maneuver: str | None
) -> None:
    """``ValueError`` for a lane, target or manoeuvre that a road of ``n0`` lanes lacks."""
    if (
        isinstance(lane_from_left, bool)
        or not isinstance(lane_from_left, int)
        or not 0 <= lane_from_left < n0
    ):
        raise ValueError(f"lane_from_left must be an int in [0, {n0}), got {lane_from_left!r}")
    if maneuver is not None and maneuver not in MANEUVERS:
        raise ValueError(f"maneuver must be one of {', '.join(MANEUVERS)}, got {maneuver!r}")
    if target_lanes is not None:
        bad = [t for t in target_lanes if not isinstance(t, int) or not 0 <= t < n0]
        if bad or not target_lanes:
            raise ValueError(
                f"target_lanes must be non-empty lanes in [0, {n0}), got {list(target_lanes)!r}"
            )


@dataclass(frozen=True, slots=True)
class _Step:
    """What the look-ahead reads at one reference lane: its cross-section ``xs``, where
    the reference lane sits in it (``r_k``), the lanes that offer any exit (``ok_any``)
    or each manoeuvre (``ok_by``), whether the map ends (``ends``) or a decision point is
    here (``decision``), and where the walk goes on: lane ``k`` of ``xs`` into ``nxt``
    (None: nowhere)."""

    r_k: int
    ends: bool
    decision: bool
    ok_any: tuple[int, ...]
    ok_by: dict[str, tuple[int, ...]]
    k: int | None
    nxt: Lane | None


def _step(g: LaneGraph, ref: Lane, x: float, y: float) -> _Step:
    xs = g.cross_section(ref, x, y)
    exits = [_exits(g, ln) for ln in xs]
    # Go on along the reference lane's straight successor; if it ends, along the nearest
    # lane beside it that continues.
    r_k = xs.index(ref)
    cont = [i for i, e in enumerate(exits) if "straight" in e or len(e) == 1]
    k = nxt = None
    if cont:
        k = min(cont, key=lambda i: (abs(i - r_k), i))
        succ = [g.by_id[s] for s in xs[k].successors]
        nxt = next((s for s in succ if s.turn == "straight" or len(succ) == 1), succ[0])
    return _Step(
        r_k=r_k,
        ends=all(not e for e in exits),
        decision=any(e != {"straight"} for e in exits),
        ok_any=tuple(i for i, e in enumerate(exits) if e),
        ok_by={m: tuple(i for i, e in enumerate(exits) if m in e) for m in MANEUVERS},
        k=k,
        nxt=nxt,
    )


def _step_at_mid(g: LaneGraph, ref: Lane) -> _Step:
    """The step of a lane the walk enters (read at its middle point): the same for every
    request, so computed once per lane (``LaneGraph.lookahead_steps``)."""
    hit = g.lookahead_steps.get(ref.index)
    if hit is None:
        x, y = (float(v) for v in ref.centerline[len(ref.centerline) // 2])
        hit = g.lookahead_steps[ref.index] = _step(g, ref, x, y)
    return hit


def _decision_point(
    g: LaneGraph,
    match: RoadMatch,
    lane_from_left: int,
    target_lanes: Sequence[int] | None,
    maneuver: str | None,
    lookahead_m: float,
) -> tuple[tuple[int, ...] | None, float | None]:
    """The look-ahead of the module docstring: the lanes (from the left in ``match``) that
    offer the manoeuvre at the first decision point, None when none does (or the caller
    gave ``target_lanes``), and the distance to that point (None: none within
    ``lookahead_m``)."""
    n0 = match.lane_count
    ref = g.by_id[match.lanes[lane_from_left].id]
    ref_cur = lane_from_left  # index of the reference lane in the current cross-section
    p = shapely.Point(match.fix_x_m, match.fix_y_m)
    dist = ref.length_m - ref.line.project(p)
    seen: set[str] = set()
    # the first cross-section is the one at the fix, unless it is the same all along
    if g.cross_section_is_fixed(ref):
        st = _step_at_mid(g, ref)
    else:
        st = _step(g, ref, match.fix_x_m, match.fix_y_m)
    while dist <= lookahead_m and ref.id not in seen:
        seen.add(ref.id)
        shift = st.r_k - ref_cur
        if st.ends:
            break  # the map ends here
        if st.decision:
            if maneuver is not None and target_lanes is None:
                ok = st.ok_by[maneuver]
            else:
                ok = st.ok_any
            if ok or target_lanes is not None:
                if target_lanes is not None:
                    return None, dist
                return tuple(sorted({min(max(i - shift, 0), n0 - 1) for i in ok})), dist
        if st.k is None or st.nxt is None:
            break
        ref_cur = st.k - shift
        ref = st.nxt
        st = _step_at_mid(g, ref)
        dist += ref.length_m
    return None, None
