"""``lanenav bench fusion``: lane accuracy of GNSS alone, the camera alone and the lane
model's fusion (single frame, online track, offline smoothing) at several fix noises.

Frames come from simulated drives (:func:`service.datagen.drive.simulate_drive`, the
path of ``lanenav simulate-drive``) on the maps reserved for evaluation
(:data:`service.datagen.maps.RESERVED_FOR_EVAL`), rendered once with error-free GNSS; the
network runs once per frame. Then, per fix noise ``sigma`` (per axis, metres), every
fix is displaced by a Gauss-Markov error of stationary sigma ``sigma`` (half its
variance correlated over ``--walk-tau`` seconds, half white, as
:func:`~service.datagen.drive.gnss_errors` draws it) and states the accuracy a phone
would: the 68 % radius, ``1.5096 sigma``. An answer is correct when the lane it names is
the lane the simulated vehicle drove in (by lane id); a fix the map cannot match counts
as wrong for every method.

Methods: ``gnss`` the lane the raw fix lies in (snapping the fix alone); ``camera`` the
maximum of the calibrated camera likelihood on the matched carriageway; ``fused`` the
Localizer's single-frame answer (camera x GNSS); ``track`` the Localizer chained through
its track (what ``/localize`` answers with the token); ``smoothed`` the offline decode of
the drive (``lanenav correct``: forward-backward over the same lane model). ``fused_uncal`` is the
single-frame fusion without the calibration (ablation).

``--lane-models`` names several lane models (:data:`service.batch.autolabel.LANE_MODELS`:
``settings``, ``independent``, ``offset``, ``camera``) to compare on the same frames,
fixes and error draws: ``fused``, ``track`` and ``smoothed`` are scored for each (the
first model under those names, the others as ``method@model``); the network runs once.

Reliability of ``confidence`` (what ``/localize`` answers as ``lane.confidence``): for the
``fused`` and ``track`` answers of every fix, its confidence and whether its lane was
right, pooled over maps, drives, noises and error modes into a reliability diagram
(``--reliability-plot``), also split by the frame's ``accepted``.
"""

from __future__ import annotations

import argparse
import itertools
import json
import math
import sys
import tempfile
import time
from pathlib import Path

from service.batch.autolabel import LANE_MODELS
from service.commands.args import add_look, add_mount, add_weights
from service.commands.errors import CommandError

METHODS = ("gnss", "camera", "fused", "track", "smoothed", "fused_uncal")
#: The methods whose answer is the lane model's: one of each a lane model (``--lane-models``)
LANE_MODEL_METHODS = ("fused", "track", "smoothed")
#: GNSS error modes: independent per frame (single-frame figures), or correlated along
#: the drive (Gauss-Markov, ``--walk-tau``: what a track meets in practice)
ERRORS = ("frame", "drive")
SINGLE = ("gnss", "camera", "fused", "fused_uncal")
LABELS = {
    "gnss": "GNSS only (snap the fix)",
    "camera": "camera only (calibrated)",
    "fused": "fused, single frame",
    "track": "fused + track (online, /localize)",
    "smoothed": "fused, drive smoothed (offline, `lanenav correct`)",
    "fused_uncal": "fused, single frame, uncalibrated camera",
}


def _size(text: str) -> tuple[int, int]:
    try:
        w, h = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"size must be WxH, got {text!r}") from None
    return w, h


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_weights(parser)
    parser.add_argument(
        "--map",
        action="append",
        default=None,
        help="HD map, repeatable (default: the three maps reserved for evaluation in "
        "../shared/data/maps)",
    )
    parser.add_argument("--seconds", type=float, default=30.0, help="length of one drive (s)")
    parser.add_argument("--drives", type=int, default=3, help="drives per map (own seeds)")
    parser.add_argument("--hz", type=float, default=5.0, help="frames and fixes per second")
    parser.add_argument("--seed", type=int, default=0, help="seed of drives and GNSS errors")
    parser.add_argument(
        "--sigmas", default="1,2.5,5", help="comma-separated per-axis fix noise sigmas (m)"
    )
    parser.add_argument(
        "--walk-tau", type=float, default=10.0, help="correlation time of the GNSS error (s)"
    )
    add_look(
        parser,
        "look family of the drives' frames (plain: the look held out of training); "
        "default: the drive renderer's plain grey road",
    )
    add_mount(parser, "camera mount of the simulated vehicle")
    parser.add_argument(
        "--size", type=_size, default=(288, 192), metavar="WxH", help="rendered frame size (px)"
    )
    parser.add_argument(
        "--lane-models",
        default="settings",
        help="comma-separated lane models to fuse with, on the same drives and draws "
        f"({', '.join(LANE_MODELS)}; the first is the one of the plain rows and the "
        "confidence tables; default: settings, the service's)",
    )
    parser.add_argument("--json", default=None, help="write the full report as JSON here")
    parser.add_argument(
        "--reliability-plot",
        default=None,
        help="write the reliability diagram of lane.confidence (PNG) here",
    )


def _simulate(hdmap, out: Path, args, seed: int) -> dict:
    from service.datagen.drive import GnssErrorModel, simulate_drive

    exact = GnssErrorModel(  # the truth: no error, no dropout
        lateral_bias_sigma_m=0.0, walk_sigma_m=0.0, white_sigma_m=0.0, dropout_rate_hz=0.0
    )
    return simulate_drive(
        hdmap,
        out,
        seconds=args.seconds,
        hz=args.hz,
        seed=seed,
        mount=args.mount,
        size_wh=args.size,
        gnss=exact,
        video=False,
        look=args.look,
    )


def _read_drive(hdmap, out: Path):
    """Per fix with a known true lane: (t_s, x_m, y_m, heading_deg, lane_id, image)."""
    from service.drive_files import read_drive

    rows = []
    for a, b in zip(*read_drive(out), strict=True):
        if b.lane_id is None or b.lane_from_left is None:
            continue
        x, y = hdmap.to_local(b.lat_deg, b.lon_deg)
        rows.append((a.t_s, x, y, a.heading_deg, b.lane_id, a.image))
    return rows


def method_key(method: str, model: str, first: str) -> str:
    """The report's key of a lane-model method (``fused``, ``track``, ``smoothed``) of
    lane model ``model``: the plain name for the first model of ``--lane-models``,
    ``method@model`` for the others."""
    return method if model == first else f"{method}@{model}"


def _evaluate_map(hdmap, localizers: dict, plain, rows, preds, sigmas, args, seed: int) -> dict:
    """Every method on one drive. ``localizers``: one ``Localizer`` a lane model (the
    first is the one of the plain ``fused``/``track``/``smoothed`` keys and of the
    confidence tables); the same frames, fixes and error draws for each."""
    import numpy as np

    from mapmatch import GnssFix
    from mapmatch.lanemodel import RADIUS68_PER_SIGMA
    from service.datagen.drive import GnssErrorModel, TruePose, gnss_errors

    poses = [TruePose(t, x, y, h, lane) for t, x, y, h, lane, _ in rows]
    first = next(iter(localizers))
    localizer = localizers[first]
    out: dict = {}
    for (si, sigma), mode in itertools.product(enumerate(sigmas), ERRORS):
        rng = np.random.default_rng([seed, si, ERRORS.index(mode)])
        # same per-axis sigma either way; "drive" correlates half its variance in time
        walk = sigma / math.sqrt(2.0) if mode == "drive" else 0.0
        model = GnssErrorModel(
            lateral_bias_sigma_m=0.0,
            walk_sigma_m=walk,
            walk_tau_s=args.walk_tau,
            white_sigma_m=math.sqrt(sigma**2 - walk**2),
            dropout_rate_hz=0.0,
        )
        dx, dy, _ = gnss_errors(poses, model, args.hz, rng)
        hits = {m: 0 for m in METHODS}
        hits.update(
            {method_key(m, name, first): 0 for name in localizers for m in LANE_MODEL_METHODS}
        )
        # (confidence, right, frame accepted) of the answers /localize gives
        answered: dict[str, list[tuple[float, bool, bool]]] = {"fused": [], "track": []}
        matched = 0
        prior = dict.fromkeys(localizers)
        chain: dict[str, list] = {name: [] for name in localizers}
        chain_truth = []
        for k, (t, x, y, h, lane_id, _img) in enumerate(rows):
            lat, lon = hdmap.to_wgs84(x + dx[k], y + dy[k])
            fix = GnssFix(lat, lon, heading_deg=h, accuracy_m=RADIUS68_PER_SIGMA * sigma, t_s=t)
            tracked = {}
            for name, loc in localizers.items():
                tracked[name] = loc.localize(preds[k], fix, prior=prior[name], t_s=t)
                prior[name] = tracked[name].track
            m = tracked[first].match  # the same map and fix: the same match for each model
            if m is None:
                continue
            matched += 1
            ids = [ln.id for ln in m.lanes]
            uncal = plain.localize(preds[k], fix, t_s=t)
            # the camera's own answer, used by the lane model or not (a rejected frame
            # contributes a flat term there)
            cam = localizer.camera_likelihood(preds[k], int(m.lane_count))
            answers = {
                "gnss": m.nearest_lane_index,
                "camera": int(np.argmax(cam)),
                "fused_uncal": uncal.lane.from_left,
            }
            for name, loc in localizers.items():
                single = loc.localize(preds[k], fix, t_s=t)
                answers[method_key("fused", name, first)] = single.lane.from_left
                answers[method_key("track", name, first)] = tracked[name].lane.from_left
                chain[name].append(tracked[name].observation)
                if name == first:
                    for key, res in (("fused", single), ("track", tracked[name])):
                        right = ids[res.lane.from_left] == lane_id
                        answered[key].append((res.lane.confidence, right, res.lane.accepted))
            for name, i in answers.items():
                hits[name] += int(ids[i] == lane_id)
            chain_truth.append((ids, lane_id))
        for name, loc in localizers.items():
            if chain[name]:
                path = loc.lane_model.decode(chain[name]).path
                hits[method_key("smoothed", name, first)] = sum(
                    int(ids[i] == lane) for i, (ids, lane) in zip(path, chain_truth, strict=True)
                )
        out[f"{mode}:{sigma}"] = {
            "frames": len(rows),
            "matched": matched,
            "correct": hits,
            "answers": answered,
        }
    return out


def _reliability(per_map: dict) -> dict:
    """Reliability tables of the ``fused`` / ``track`` confidences, pooled, and of each
    split by whether the frame was accepted."""
    import numpy as np

    from model.calibration import reliability_of

    pooled: dict[str, list[tuple[float, bool, bool]]] = {"fused": [], "track": []}
    for r in per_map.values():
        for v in r.values():
            for name, rows in v["answers"].items():
                pooled[name] += rows
    out = {}
    for name, rows in pooled.items():
        if not rows:
            continue
        a = np.array(rows, dtype=float)
        out[name] = reliability_of(a[:, 0], a[:, 1] > 0)
        for label, sel in (("accepted", a[:, 2] > 0), ("rejected", a[:, 2] == 0)):
            if sel.any():
                out[f"{name}, frame {label}"] = reliability_of(a[sel, 0], a[sel, 1] > 0)
    return out


def _print_reliability(reliability: dict, args, n_drives: int, n_maps: int) -> None:
    """The reliability table of lane.confidence and, with ``--reliability-plot``, its plot."""
    print("\nreliability of lane.confidence (all noises and modes pooled)\n")
    print("| answer | fixes | accuracy | mean confidence | ECE |")
    print("|---|---|---|---|---|")
    for key, r in reliability.items():
        n = sum(r["count"])
        mean_conf = sum(c * k for c, k in zip(r["confidence"], r["count"], strict=True) if k) / n
        print(
            f"| {key} | {n} | {100 * r['top_lane_accuracy']:.1f} % | {mean_conf:.3f} | "
            f"{r['ece']:.3f} |"
        )
    if args.reliability_plot:
        from model.calibration import plot_reliability

        Path(args.reliability_plot).parent.mkdir(parents=True, exist_ok=True)
        plot_reliability(
            {k: reliability[k] for k in ("fused", "track")},
            args.reliability_plot,
            title=f"lane.confidence on simulated drives: {n_drives} drives on "
            f"{n_maps} maps reserved for evaluation, look {args.look or 'default'}, "
            f"sigmas {args.sigmas} m",
            xlabel="lane.confidence",
            panel_title="{key}",
        )
        print(f"wrote {args.reliability_plot}")


class _BenchError(Exception):
    """A bad option or input: one line for stderr, exit status 2."""


def _sigmas(text: str) -> list[float]:
    try:
        sigmas = [float(s) for s in text.split(",") if s.strip()]
    except ValueError:
        raise _BenchError(f"bad --sigmas {text!r}") from None
    if not sigmas or any(not (s > 0) for s in sigmas):
        raise _BenchError("--sigmas must be positive numbers")
    return sigmas


def _lane_models(text: str) -> list[str]:
    names = [n.strip() for n in text.split(",") if n.strip()]
    bad = [n for n in names if n not in LANE_MODELS]
    if not names or bad or len(set(names)) != len(names):
        raise _BenchError(f"bad --lane-models {text!r}: distinct names of {', '.join(LANE_MODELS)}")
    return names


def _drives_on_map(
    path: Path, mi: int, predictor, sigmas: list[float], args, tmp: str, timing: dict
) -> dict[str, dict]:
    """Simulate ``args.drives`` drives on one map, run the network on their frames and
    score every method on them: ``{"<map>#<drive>": _evaluate_map(...)}``."""
    import cv2

    from mapmatch import HDMap
    from mapmatch.errors import MapMatchError
    from model.calibration import Calibration
    from service.datagen.errors import DatagenError
    from service.localize import Localizer

    try:
        hdmap = HDMap.load(path)
    except (MapMatchError, OSError) as e:
        raise _BenchError(f"{path}: {e}") from None
    from service.settings import default_lane_model_params

    base = default_lane_model_params()
    localizers = {
        name: Localizer(predictor, hdmap, params=LANE_MODELS[name](base))
        for name in _lane_models(args.lane_models)
    }
    plain = Localizer(predictor, hdmap, calibration=Calibration())
    out: dict[str, dict] = {}
    for di in range(args.drives):
        seed = args.seed + 1000 * mi + di
        drive_dir = Path(tmp) / f"map{mi}_drive{di}"
        ta = time.perf_counter()
        try:
            _simulate(hdmap, drive_dir, args, seed)
        except DatagenError as e:
            print(f"lanenav bench fusion: {path.name}: {e}", file=sys.stderr)
            continue
        rows = _read_drive(hdmap, drive_dir)
        tb = time.perf_counter()
        images = [cv2.imread(str(drive_dir / r[5])) for r in rows]
        preds = []
        for i in range(0, len(images), 32):
            preds += predictor.predict_batch(images[i : i + 32])
        tc = time.perf_counter()
        out[f"{path.name}#{di}"] = _evaluate_map(
            hdmap, localizers, plain, rows, preds, sigmas, args, seed
        )
        td = time.perf_counter()
        timing["render_s"] += tb - ta
        timing["network_s"] += tc - tb
        timing["fusion_s"] += td - tc
        print(
            f"{path.name} drive {di}: {len(rows)} frames with a known lane "
            f"({tb - ta:.0f} s render, {tc - tb:.0f} s network, {td - tc:.0f} s fusion)",
            file=sys.stderr,
        )
    return out


def _totals(per_map: dict[str, dict], sigmas: list[float]) -> dict[str, dict]:
    """Frames, matched frames and each method's accuracy over all drives, per
    ``"<error mode>:<sigma>"``."""
    total = {}
    for key in (f"{mode}:{s}" for mode in ERRORS for s in sigmas):
        frames = sum(r[key]["frames"] for r in per_map.values())
        methods = next(iter(per_map.values()))[key]["correct"]
        total[key] = {
            "frames": frames,
            "matched": sum(r[key]["matched"] for r in per_map.values()),
            "accuracy": {
                m: sum(r[key]["correct"][m] for r in per_map.values()) / max(frames, 1)
                for m in methods
            },
        }
    return total


def _print_report(report: dict, sigmas: list[float], args) -> None:
    """The two Markdown tables, the totals line and the fusion check."""
    total, cal = report["total"], report["calibration"]
    models = report["lane_models"]
    for mode, methods, title in (
        ("frame", SINGLE, "single frames (GNSS error independent per frame)"),
        ("drive", METHODS, f"simulated drives (GNSS error Gauss-Markov, tau {args.walk_tau:g} s)"),
    ):
        print(f"\n{title}\n")
        print("| method | " + " | ".join(f"σ = {s:g} m" for s in sigmas) + " |")
        print("|---|" + "---|" * len(sigmas))
        rows = []
        for m in methods:
            if m not in LANE_MODEL_METHODS or len(models) == 1:
                rows.append((m, LABELS[m]))
            else:  # one row a lane model
                rows += [(method_key(m, n, models[0]), f"{LABELS[m]} [{n}]") for n in models]
        for key, label in rows:
            cells = [f"{100 * total[f'{mode}:{s}']['accuracy'][key]:.1f} %" for s in sigmas]
            print(f"| {label} | " + " | ".join(cells) + " |")
    first = total[f"frame:{sigmas[0]}"]
    print(
        f"\nframes {first['frames']} in {len(report['per_map'])} drives on "
        f"{len(report['maps'])} maps; matched "
        f"{[total[k]['matched'] for k in total]}; calibration s={cal['evidence_scale']:.3f} "
        f"T={cal['temperature']:.3f}; look {args.look or 'default'}; "
        f"{report['timing']['total_s']:.0f} s"
    )
    for mode in ERRORS:
        acc = [total[f"{mode}:{s}"]["accuracy"] for s in sigmas]
        ok = all(a["fused"] >= max(a["gnss"], a["camera"]) for a in acc)
        print(f"{mode}: fused single frame >= the better source at every sigma: {ok}")


def run(args: argparse.Namespace) -> int:
    try:
        return _run(args)
    except _BenchError as e:
        raise CommandError(str(e)) from e


def _run(args: argparse.Namespace) -> int:
    import torch

    from model import EgoLanePredictor
    from model.calibration import Calibration
    from model.errors import ModelError
    from service.datagen.maps import eval_maps

    sigmas = _sigmas(args.sigmas)
    lane_models = _lane_models(args.lane_models)
    maps = [Path(m) for m in args.map] if args.map else list(eval_maps())
    if not maps:
        raise _BenchError("no maps (../shared/data absent); pass --map")
    torch.set_num_threads(1)
    try:
        predictor = EgoLanePredictor.from_pretrained(args.weights)
    except (ModelError, ValueError) as e:
        raise _BenchError(str(e)) from None
    t0 = time.perf_counter()
    per_map: dict = {}
    timing = {"render_s": 0.0, "network_s": 0.0, "fusion_s": 0.0}
    with tempfile.TemporaryDirectory(prefix="bench_fusion_") as tmp:
        for mi, path in enumerate(maps):
            per_map.update(_drives_on_map(path, mi, predictor, sigmas, args, tmp, timing))
    if not per_map:
        raise _BenchError("no drive could be planned")
    cal = Calibration.from_meta(getattr(predictor, "meta", None))  # as Localizer's
    totals = _totals(per_map, sigmas)
    reliability = _reliability(per_map)
    for r in per_map.values():  # the pooled tables keep what the per-fix lists said
        for v in r.values():
            v.pop("answers")
    report = {
        "weights": str(args.weights or "model/weights/default.pt"),
        "model": f"{predictor.name} {predictor.version}",
        "calibration": {"evidence_scale": cal.evidence_scale, "temperature": cal.temperature},
        "maps": [p.name for p in maps],
        "look": args.look,
        "seconds": args.seconds,
        "drives_per_map": args.drives,
        "hz": args.hz,
        "seed": args.seed,
        "mount": args.mount,
        "size": list(args.size),
        "walk_tau_s": args.walk_tau,
        "lane_models": lane_models,
        "per_map": per_map,
        "total": totals,
        "confidence_reliability": reliability,
        "timing": {**timing, "total_s": time.perf_counter() - t0},
    }
    _print_report(report, sigmas, args)
    _print_reliability(reliability, args, len(per_map), len(maps))
    if args.json:
        Path(args.json).write_text(json.dumps(report, indent=2, default=float) + "\n")
        print(f"wrote {args.json}")
    return 0
