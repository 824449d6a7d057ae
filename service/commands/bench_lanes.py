"""``lanenav bench lanes``: share of GNSS fixes answered in the true lane, without frames.

Real vehicle trajectories (INTERACTION drone recordings, cm-level truth, in the local
metres of their own Lanelet2 map) are sampled at ``--hz`` and given simulated phone GNSS
error of three kinds, each at several per-axis sigmas ``sigma`` (metres):

* ``white``: independent per fix, ``N(0, sigma^2)`` per axis;
* ``constant``: one offset per trajectory, ``N(0, share * sigma^2)`` per axis, plus white
  noise of variance ``(1 - share) * sigma^2``;
* ``drift``: the offset is a first-order Gauss-Markov process of time constant
  ``--drift-tau`` seconds and the same stationary variance, plus the same white noise.

``share`` is ``--offset-share``. Every fix states the accuracy a phone would, the 68 %
radius ``1.5096 sigma``, times ``--stated`` (0.5: an optimistic receiver, 2: a
pessimistic one). Each trajectory is then corrected the way ``lanenav correct`` corrects
a track without frames: carriageway match, then the lane model's offline decode
(forward-backward over the whole trajectory, each fix's lane the maximum of its smoothed
posterior).

Truth: the lanelets whose polygon holds the true position and whose direction is within
45 degrees of the vehicle's yaw; within ``END_SLACK_M`` of a lanelet's end (start) its
direct successors (predecessors) also count. Fixes with no such lanelet (unmapped
ground) are left out. An answer is the lane id the method names (a fix the map cannot
match counts as wrong).

Methods: ``nearest`` the lane the raw fix lies in on its matched carriageway (snapping
each fix alone), then one row per lane model variant (:data:`VARIANTS`).

The ``*_train.csv`` recordings are for development; ``DR_USA_Intersection_EP0_vehicle_
tracks_000.csv`` is reserved for evaluation (``--reserved``).
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import functools
import itertools
import json
import math
import sys
import time
from collections import defaultdict
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from service.batch.autolabel import LANE_MODELS
from service.commands.errors import CommandError

KINDS = ("white", "constant", "drift")
RESERVED_TRACK = "DR_USA_Intersection_EP0_vehicle_tracks_000.csv"
#: Near a lanelet's end, its successors hold the true position too (metres).
END_SLACK_M = 3.0
#: Most heading difference between the vehicle and a lanelet that holds it (degrees).
DIRECTION_TOLERANCE_DEG = 45.0


def _shared() -> Path:
    return Path(__file__).resolve().parents[2].parent / "shared" / "data"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--tracks",
        default=str(_shared() / "gnss" / "interaction_tracks"),
        help="folder of INTERACTION track CSVs",
    )
    parser.add_argument(
        "--maps",
        default=str(_shared() / "maps" / "lanelet2" / "interaction" / "maps"),
        help="folder of the INTERACTION Lanelet2 maps",
    )
    parser.add_argument(
        "--reserved",
        action="store_true",
        help=f"evaluate on the reserved recording {RESERVED_TRACK} instead of the "
        "*_train.csv development recordings (once, for the final report)",
    )
    parser.add_argument("--hz", type=float, default=1.0, help="fixes per second")
    parser.add_argument("--sigmas", default="1,1.7,3", help="per-axis GNSS sigmas (m)")
    parser.add_argument(
        "--stated", default="0.5,1,2", help="stated accuracy as multiples of the truth"
    )
    parser.add_argument("--kinds", default=",".join(KINDS), help="error kinds")
    parser.add_argument(
        "--offset-share",
        type=float,
        default=0.75,
        help="share of the error variance in the offset (constant and drift kinds)",
    )
    parser.add_argument(
        "--drift-tau", type=float, default=30.0, help="time constant of the drift (s)"
    )
    parser.add_argument("--seeds", type=int, default=3, help="error draws per trajectory")
    parser.add_argument("--seed", type=int, default=0, help="first seed")
    parser.add_argument(
        "--timing-hours",
        type=float,
        default=1.0,
        help="length of the drive whose lane-model decode is timed (h at --hz)",
    )
    parser.add_argument(
        "--timing-only",
        action="store_true",
        help="skip the accuracy table: only the decode timings of the --timing-hours drive",
    )
    parser.add_argument(
        "--timing-against",
        default=None,
        metavar="FILE.py",
        help="another copy of mapmatch/lanemodel.py (an older commit's, e.g. "
        "tests/mapmatch/reference_lanemodel_e96da97.py): its decode is timed on the same "
        "drive, alternating with this one's",
    )
    parser.add_argument(
        "--timing-repeats",
        type=int,
        default=1,
        help="decodes of the timed drive per model (medians reported)",
    )
    parser.add_argument("--json", default=None, help="write the full report as JSON here")


# ------------------------------------------------------------------ data


@dataclass(frozen=True, slots=True)
class Trajectory:
    """One vehicle: times (s), true local positions (m), yaw headings (deg clockwise from
    north), true speeds (m/s), and per sample the set of true lane ids (may be empty)."""

    name: str
    t_s: np.ndarray
    xy_m: np.ndarray
    heading_deg: np.ndarray
    speed_mps: np.ndarray
    truth: tuple[frozenset[str], ...]


def map_for(track_file: Path, maps_dir: Path) -> Path:
    stem = track_file.name.split("_train")[0].split("_vehicle_tracks")[0]
    return maps_dir / f"{stem}.osm"


def _read_vehicles(
    path: Path, hz: float
) -> dict[str, list[tuple[float, float, float, float, float]]]:
    """Per vehicle ``(t_s, x, y, heading_deg, speed)`` rows sampled at ``hz``."""
    step_ms = round(1000.0 / hz)
    out: dict[str, list] = defaultdict(list)
    with open(path, newline="") as f:
        for r in csv.DictReader(f):
            if r.get("agent_type", "car") != "car":
                continue
            key = f"{r.get('case_id', '')}/{r['track_id']}"
            t_ms = int(float(r["timestamp_ms"]))
            out[key].append((t_ms, r))
    sampled = {}
    for key, rows in out.items():
        rows.sort(key=lambda x: x[0])
        t0 = rows[0][0]
        keep = []
        for t_ms, r in rows:
            if (t_ms - t0) % step_ms:
                continue
            heading = (90.0 - math.degrees(float(r["psi_rad"]))) % 360.0
            speed = math.hypot(float(r["vx"]), float(r["vy"]))
            keep.append((t_ms / 1e3, float(r["x"]), float(r["y"]), heading, speed))
        if len(keep) >= 2:
            sampled[key] = keep
    return sampled


class TruthLanes:
    """Lanelet polygons of one map, for the lanes that hold a true position."""

    def __init__(self, hdmap) -> None:
        import shapely

        self.hdmap = hdmap
        self._poly: dict[str, object] = {}
        self._geom = {}
        self._shapely = shapely

    def _lane(self, lane_id: str):
        if lane_id not in self._geom:
            g = self.hdmap.lane_geometry(lane_id)
            poly = self._shapely.Polygon(np.vstack([g.left_m, g.right_m[::-1]])).buffer(0)
            self._geom[lane_id] = (g, poly)
        return self._geom[lane_id]

    def lanes_at(self, x: float, y: float, heading_deg: float) -> frozenset[str]:
        point = self._shapely.Point(x, y)
        hits: set[str] = set()
        for lane_id in self.hdmap.lanes_near(x, y, 15.0):
            g, poly = self._lane(lane_id)
            if not poly.covers(point):
                continue
            c = g.centerline_m
            d = np.hypot(c[:, 0] - x, c[:, 1] - y)
            i = int(np.argmin(d))
            a, b = c[max(i - 1, 0)], c[min(i + 1, len(c) - 1)]
            lane_heading = math.degrees(math.atan2(b[0] - a[0], b[1] - a[1])) % 360.0
            diff = abs((lane_heading - heading_deg + 180.0) % 360.0 - 180.0)
            if diff > DIRECTION_TOLERANCE_DEG:
                continue
            hits.add(lane_id)
            info = self.hdmap.lane_info(lane_id)
            s = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(c, axis=0).T))])
            if s[-1] - s[i] <= END_SLACK_M:
                hits.update(info.successors)
            if s[i] <= END_SLACK_M:
                hits.update(info.predecessors)
        return frozenset(hits)


def load_trajectories(path: Path, hdmap, hz: float) -> list[Trajectory]:
    truth = TruthLanes(hdmap)
    out = []
    for key, rows in sorted(_read_vehicles(path, hz).items()):
        a = np.asarray(rows, dtype=np.float64)
        lanes = tuple(truth.lanes_at(x, y, h) for _, x, y, h, _ in rows)
        out.append(Trajectory(f"{path.stem}:{key}", a[:, 0], a[:, 1:3], a[:, 3], a[:, 4], lanes))
    return out


# ------------------------------------------------------------------ simulated GNSS error


def gnss_error(
    t_s: np.ndarray, kind: str, sigma_m: float, share: float, tau_s: float, rng
) -> np.ndarray:
    """``(T, 2)`` error in the local frame (east, north), metres, per-axis sigma
    ``sigma_m``: white; a constant offset plus white; a Gauss-Markov drift plus white."""
    n = len(t_s)
    if kind == "white":
        return rng.normal(0.0, sigma_m, (n, 2))
    s_off = sigma_m * math.sqrt(share)
    s_white = sigma_m * math.sqrt(1.0 - share)
    offset = np.empty((n, 2))
    offset[0] = rng.normal(0.0, s_off, 2)
    for k in range(1, n):
        if kind == "constant":
            offset[k] = offset[k - 1]
        else:
            a = math.exp(-(t_s[k] - t_s[k - 1]) / tau_s)
            offset[k] = a * offset[k - 1] + rng.normal(0.0, s_off * math.sqrt(1 - a * a), 2)
    return offset + rng.normal(0.0, s_white, (n, 2))


# ------------------------------------------------------------------ methods


#: Lane model variants compared: name -> parameters from the settings' ones (autolabel's
#: sets, one definition): ``independent`` (v1), ``offset`` (v2: the GNSS offset in the
#: state) and ``camera`` (v2 with the camera modes, opt-in). Without frames
#: ``camera`` answers what ``offset`` does (the camera mode sums out); the rows show it.
VARIANTS: dict[str, Callable] = {
    name: LANE_MODELS[name] for name in ("independent", "offset", "camera")
}


def _run_condition(trajs, hdmap, models, kind, sigma, stated, args, timing):
    from mapmatch import GnssFix
    from mapmatch.lanemodel import RADIUS68_PER_SIGMA, LaneObservation

    names = ["nearest", *models]
    hits = dict.fromkeys(names, 0)
    total = 0
    accuracy = stated * RADIUS68_PER_SIGMA * sigma
    for ti, tr in enumerate(trajs):
        for seed in range(args.seed, args.seed + args.seeds):
            rng = np.random.default_rng([seed, ti, KINDS.index(kind), round(sigma * 100)])
            err = gnss_error(tr.t_s, kind, sigma, args.offset_share, args.drift_tau, rng)
            fixes = []
            for k in range(len(tr.t_s)):
                lat, lon = hdmap.to_wgs84(*(tr.xy_m[k] + err[k]))
                fixes.append(
                    GnssFix(
                        lat,
                        lon,
                        heading_deg=float(tr.heading_deg[k]),
                        accuracy_m=accuracy,
                        t_s=float(tr.t_s[k]),
                    )  # fmt: skip
                )
            matches = hdmap.match_batch(fixes)
            keep = [k for k, tl in enumerate(tr.truth) if tl]
            total += len(keep)
            chain_k = [k for k, m in enumerate(matches) if m is not None]
            for k in keep:
                m = matches[k]
                hits["nearest"] += int(
                    m is not None and m.lanes[m.nearest_lane_index].id in tr.truth[k]
                )
            if not chain_k:
                continue
            obs = [
                LaneObservation.from_match(matches[k], accuracy, float(tr.t_s[k])) for k in chain_k
            ]
            for name, model in models.items():
                t0 = time.perf_counter()
                path = model.decode(obs).path
                timing[name] = timing.get(name, 0.0) + time.perf_counter() - t0
                answer = {k: matches[k].lanes[i].id for k, i in zip(chain_k, path, strict=True)}
                hits[name] += sum(int(answer.get(k) in tr.truth[k]) for k in keep)
    return {"fixes": total, "correct": hits}


def _time_long_drive(trajs, hdmap, models, args, against=None) -> dict[str, float]:
    """Seconds of lane-model decode for a ``--timing-hours`` drive at ``--hz``: the
    trajectories' observations (drift error at 1.7 m) laid end to end in time, without
    and with a frame at every step. Each figure is the median of ``--timing-repeats``
    decodes, wall clock (``NAME_s``) and this process's CPU time (``NAME_cpu_s``: the
    machine is shared, and the CPU time is what load does not inflate). With
    ``against`` (a module with a ``LaneModel``), its models (``NAME@against``) are timed
    too, each decode alternating with this code's on the same drive."""
    from mapmatch import GnssFix
    from mapmatch.lanemodel import RADIUS68_PER_SIGMA, LaneObservation

    n_target = int(args.timing_hours * 3600 * args.hz)
    rng = np.random.default_rng(99)
    obs: list = []
    t = 0.0
    acc = RADIUS68_PER_SIGMA * 1.7
    for tr in itertools.cycle(trajs):
        err = gnss_error(tr.t_s, "drift", 1.7, args.offset_share, args.drift_tau, rng)
        for k in range(len(tr.t_s)):
            lat, lon = hdmap.to_wgs84(*(tr.xy_m[k] + err[k]))
            m = hdmap.match(GnssFix(lat, lon, float(tr.heading_deg[k]), acc))
            t += 1.0 / args.hz
            if m is not None:
                obs.append(LaneObservation.from_match(m, acc, t))
        if len(obs) >= n_target or not trajs:
            break
    obs = obs[:n_target]
    # the same drive with a frame at every step (``lanenav correct --video``): a camera
    # likelihood that favours the lane the fix lies in, so the camera modes are not
    # summed out
    framed = [
        dataclasses.replace(o, camera_likelihood=_camera_guess(len(o.lanes), o.nearest_lane_index))
        for o in obs
    ]
    from service.localize import lane_model_on, successors_lookup

    # a fresh model for every decode: its transition cache is part of the work
    contenders: dict[str, Callable] = {
        name: functools.partial(lane_model_on, hdmap, model.params)
        for name, model in models.items()
    }
    if against is not None:  # an older LaneModel takes the successors only
        contenders.update(
            {
                f"{name}@against": functools.partial(
                    against.LaneModel, model.params, successors_lookup(hdmap)
                )
                for name, model in models.items()
            }
        )
    out = {"steps": float(len(obs))}
    for suffix, drive in (("", obs), ("_frames", framed)):
        for name in models:
            pair = [name, f"{name}@against"] if against is not None else [name]
            runs: dict[str, list[tuple[float, float]]] = {n: [] for n in pair}
            for _ in range(max(1, args.timing_repeats)):
                for n in pair:
                    model = contenders[n]()
                    w0, c0 = time.perf_counter(), time.process_time()
                    model.decode(drive)
                    runs[n].append((time.perf_counter() - w0, time.process_time() - c0))
            for n, r in runs.items():
                out[f"{n}{suffix}_s"] = float(np.median([w for w, _ in r]))
                out[f"{n}{suffix}_cpu_s"] = float(np.median([c for _, c in r]))
    return out


def _load_against(path: str | None):
    """The module of ``--timing-against`` (None without it)."""
    if path is None:
        return None
    import importlib.util

    file = Path(path)
    spec = importlib.util.spec_from_file_location("lanemodel_against", file)
    if not file.is_file() or spec is None or spec.loader is None:
        raise CommandError(f"--timing-against: no Python file {path}")
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # dataclasses look their module up there
    try:
        spec.loader.exec_module(module)
    except Exception as e:  # any failure to import it is the user's file, one line
        del sys.modules[spec.name]
        raise CommandError(f"--timing-against {path}: {type(e).__name__}: {e}") from e
    if not hasattr(module, "LaneModel"):
        raise CommandError(f"--timing-against {path}: defines no LaneModel")
    return module


def _camera_guess(n: int, lane: int) -> tuple[float, ...]:
    """A camera likelihood over ``n`` lanes that puts 0.7 on ``lane`` (timing only)."""
    rest = 0.3 / max(n - 1, 1)
    return tuple(0.7 if j == lane else rest for j in range(n)) if n > 1 else (1.0,)


def _time_map_stage(trajs, hdmap, args) -> dict[str, float]:
    """Median ``/localize`` map stage (ms) of each variant, chained through its track the
    way a client sends the token back: ``Localizer.localize`` on a fixed camera
    prediction, the variants interleaved fix by fix so that both meet the same load."""
    from mapmatch import GnssFix
    from mapmatch.lanemodel import RADIUS68_PER_SIGMA
    from model import LanePrediction
    from service.localize import Localizer
    from service.settings import default_lane_model_params

    class _Fixed:  # the camera is not what is timed: a predictor that is never called
        threshold = 0.5
        meta = None

    flat = (1 / 3, 1 / 3, 1 / 3)
    pred = LanePrediction("left", 0, {"left": flat, "right": flat}, {"left": 0.9, "right": 0.9}, False, (0.0, 0.0), (0.0, 1.0, -100.0))  # fmt: skip
    base = default_lane_model_params()
    locs = {n: Localizer(_Fixed(), hdmap, params=fn(base)) for n, fn in VARIANTS.items()}
    times: dict[str, list[float]] = {n: [] for n in VARIANTS}
    rng = np.random.default_rng(7)
    acc = RADIUS68_PER_SIGMA * 1.7
    for tr in trajs:
        err = gnss_error(tr.t_s, "drift", 1.7, args.offset_share, args.drift_tau, rng)
        prior = dict.fromkeys(VARIANTS)
        for k in range(len(tr.t_s)):
            lat, lon = hdmap.to_wgs84(*(tr.xy_m[k] + err[k]))
            fix = GnssFix(lat, lon, float(tr.heading_deg[k]), acc, t_s=float(tr.t_s[k]))
            for name, loc in locs.items():
                r = loc.localize(pred, fix, prior=prior[name], t_s=float(tr.t_s[k]))
                prior[name] = r.track
                if r.match is not None:
                    times[name].append(r.timings.map_ms)
    return {f"{n}_map_ms": float(np.median(v)) for n, v in times.items() if v}


def _floats(text: str, what: str) -> list[float]:
    try:
        vals = [float(s) for s in text.split(",") if s.strip()]
    except ValueError:
        raise CommandError(f"bad {what} {text!r}") from None
    if not vals or any(not (v > 0) for v in vals):
        raise CommandError(f"{what} must be positive numbers")
    return vals


def run(args: argparse.Namespace) -> int:
    from mapmatch import HDMap
    from mapmatch.errors import MapMatchError
    from service.localize import lane_model_on
    from service.settings import default_lane_model_params

    sigmas = _floats(args.sigmas, "--sigmas")
    stated = _floats(args.stated, "--stated")
    kinds = [k.strip() for k in args.kinds.split(",") if k.strip()]
    if not kinds or any(k not in KINDS for k in kinds):
        raise CommandError(f"--kinds must be among {', '.join(KINDS)}")
    if not (args.hz > 0 and args.seeds >= 1 and 0 <= args.offset_share < 1):
        raise CommandError("--hz > 0, --seeds >= 1, 0 <= --offset-share < 1")
    if not (args.timing_repeats >= 1 and args.timing_hours > 0):
        raise CommandError("--timing-repeats >= 1, --timing-hours > 0")
    against = _load_against(args.timing_against)
    tracks_dir, maps_dir = Path(args.tracks), Path(args.maps)
    files = (
        [tracks_dir / RESERVED_TRACK] if args.reserved else sorted(tracks_dir.glob("*_train.csv"))
    )
    files = [f for f in files if f.is_file() and map_for(f, maps_dir).is_file()]
    if not files:
        raise CommandError(f"no INTERACTION tracks with maps in {tracks_dir}")
    base = default_lane_model_params()
    t_start = time.perf_counter()
    per_file: dict = {}
    totals: dict = {}
    timing: dict[str, float] = {}
    long_drive: dict = {}
    for path in files:
        try:
            hdmap = HDMap.load(map_for(path, maps_dir))
        except (MapMatchError, OSError) as e:
            raise CommandError(f"{path.name}: {e}") from e
        models = {name: lane_model_on(hdmap, fn(base)) for name, fn in VARIANTS.items()}
        trajs = load_trajectories(path, hdmap, args.hz)
        n_truth = sum(sum(1 for x in t.truth if x) for t in trajs)
        print(f"{path.name}: {len(trajs)} vehicles, {n_truth} fixes with a true lane", file=sys.stderr)  # fmt: skip
        per_file[path.name] = {}
        conditions = [] if args.timing_only else itertools.product(kinds, sigmas, stated)
        for kind, sigma, st in conditions:
            key = f"{kind}:{sigma:g}:{st:g}"
            r = _run_condition(trajs, hdmap, models, kind, sigma, st, args, timing)
            per_file[path.name][key] = r
            agg = totals.setdefault(key, {"fixes": 0, "correct": defaultdict(int)})
            agg["fixes"] += r["fixes"]
            for m, v in r["correct"].items():
                agg["correct"][m] += v
        if not long_drive and trajs:
            long_drive = _time_long_drive(trajs, hdmap, models, args, against)
            if not args.timing_only:
                long_drive.update(_time_map_stage(trajs, hdmap, args))
        if args.timing_only and long_drive:
            break
    names = ["nearest", *VARIANTS]
    if totals:
        print(f"\nshare of fixes in the true lane ({sum(t['fixes'] for t in list(totals.values())[:1])} fixes a row, "
              f"{args.hz:g} Hz, {args.seeds} error draws, offset share {args.offset_share:g}, "
              f"drift tau {args.drift_tau:g} s; {'reserved EP0' if args.reserved else 'train recordings'})\n")  # fmt: skip
        print("| error | sigma (m) | stated | " + " | ".join(names) + " |")
        print("|---|---|---|" + "---|" * len(names))
        for key, agg in totals.items():
            kind, sigma, st = key.split(":")
            cells = [f"{100 * agg['correct'][m] / max(agg['fixes'], 1):.1f} %" for m in names]
            print(f"| {kind} | {sigma} | {st}x | " + " | ".join(cells) + " |")
    if long_drive:
        steps = int(long_drive["steps"])
        timed = [*VARIANTS] + ([f"{n}@against" for n in VARIANTS] if against else [])

        def timings(suffix: str) -> str:
            return ", ".join(
                f"{n} {long_drive[f'{n}{suffix}_s']:.2f} s ({long_drive[f'{n}{suffix}_cpu_s']:.2f} s CPU)"
                for n in timed
            )

        print(f"\nlane-model decode of one {steps}-step drive: {timings('')}")
        print(f"the same drive with a frame at every step: {timings('_frames')}")
        if against:
            print(f"(@against: {args.timing_against}, alternating with this code)")
        stage = ", ".join(
            f"{n} {long_drive[f'{n}_map_ms']:.2f} ms"
            for n in VARIANTS
            if f"{n}_map_ms" in long_drive
        )
        if stage:
            print(
                f"/localize map stage with the track token (median, Localizer in process): {stage}"
            )
    report = {
        "files": [f.name for f in files],
        "hz": args.hz,
        "seeds": args.seeds,
        "offset_share": args.offset_share,
        "drift_tau_s": args.drift_tau,
        "total": {
            k: {"fixes": v["fixes"], "correct": dict(v["correct"])} for k, v in totals.items()
        },
        "per_file": per_file,
        "decode_s": timing,
        "long_drive": long_drive,
        "total_s": time.perf_counter() - t_start,
    }
    print(f"{report['total_s']:.0f} s")
    if args.json:
        Path(args.json).write_text(json.dumps(report, indent=2) + "\n")
        print(f"wrote {args.json}")
    return 0


__all__ = ["gnss_error", "load_trajectories", "map_for"]
