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

from service.commands.synth import LOOK_CHOICES

METHODS = ("gnss", "camera", "fused", "track", "smoothed", "fused_uncal")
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
    parser.add_argument("--weights", default=None, help="checkpoint (default: the shipped model)")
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
    parser.add_argument(
        "--look",
        choices=LOOK_CHOICES,
        default=None,
        help="look family of the drives' frames (plain: the look held out of training); "
        "default: the drive renderer's plain grey road",
    )
    parser.add_argument(
        "--mount",
        choices=("roof", "dashboard", "windscreen"),
        default="roof",
        help="camera mount of the simulated vehicle",
    )
    parser.add_argument(
        "--size", type=_size, default=(288, 192), metavar="WxH", help="rendered frame size (px)"
    )
    parser.add_argument("--json", default=None, help="write the full report as JSON here")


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
    import csv

    with open(out / "track.csv") as f:
        track = list(csv.DictReader(f))
    with open(out / "truth.csv") as f:
        truth = list(csv.DictReader(f))
    rows = []
    for a, b in zip(track, truth, strict=True):
        if not b["lane_id"] or not b["lane_from_left"]:
            continue
        x, y = hdmap.to_local(float(b["lat"]), float(b["lon"]))
        rows.append((float(a["timestamp"]), x, y, float(a["heading"]), b["lane_id"], a["image"]))
    return rows


def _evaluate_map(hdmap, localizer, plain, rows, preds, sigmas, args, seed: int) -> dict:
    import numpy as np

    from mapmatch import GnssFix
    from mapmatch.lanemodel import RADIUS68_PER_SIGMA
    from service.datagen.drive import GnssErrorModel, TruePose, gnss_errors

    poses = [TruePose(t, x, y, h, lane) for t, x, y, h, lane, _ in rows]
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
        matched = 0
        prior = None
        chain, chain_truth = [], []
        for k, (t, x, y, h, lane_id, _img) in enumerate(rows):
            lat, lon = hdmap.to_wgs84(x + dx[k], y + dy[k])
            fix = GnssFix(lat, lon, heading_deg=h, accuracy_m=RADIUS68_PER_SIGMA * sigma, t_s=t)
            loc = localizer.localize(preds[k], fix, prior=prior, t_s=t)
            prior = loc.track
            m = loc.match
            if m is None:
                continue
            matched += 1
            ids = [ln.id for ln in m.lanes]
            single = localizer.localize(preds[k], fix, t_s=t)
            uncal = plain.localize(preds[k], fix, t_s=t)
            cam = loc.observation.camera_likelihood
            answers = {
                "gnss": m.nearest_lane_index,
                "camera": int(np.argmax(cam)),
                "fused": single.lane.from_left,
                "track": loc.lane.from_left,
                "fused_uncal": uncal.lane.from_left,
            }
            for name, i in answers.items():
                hits[name] += int(ids[i] == lane_id)
            chain.append(loc.observation)
            chain_truth.append((ids, lane_id))
        if chain:
            path = localizer.lane_model.decode(chain).path
            hits["smoothed"] = sum(
                int(ids[i] == lane) for i, (ids, lane) in zip(path, chain_truth, strict=True)
            )
        out[f"{mode}:{sigma}"] = {"frames": len(rows), "matched": matched, "correct": hits}
    return out


def run(args: argparse.Namespace) -> int:
    import cv2
    import torch

    from mapmatch import HDMap
    from mapmatch.errors import MapMatchError
    from model import EgoLanePredictor
    from model.calibration import Calibration
    from model.errors import ModelError
    from service.datagen.errors import DatagenError
    from service.datagen.maps import eval_maps
    from service.localize import Localizer

    try:
        sigmas = [float(s) for s in args.sigmas.split(",") if s.strip()]
    except ValueError:
        print(f"lanenav bench fusion: bad --sigmas {args.sigmas!r}", file=sys.stderr)
        return 2
    if not sigmas or any(not (s > 0) for s in sigmas):
        print("lanenav bench fusion: --sigmas must be positive numbers", file=sys.stderr)
        return 2
    maps = [Path(m) for m in args.map] if args.map else list(eval_maps())
    if not maps:
        print("lanenav bench fusion: no maps (../shared/data absent); pass --map", file=sys.stderr)
        return 2
    torch.set_num_threads(1)
    try:
        predictor = EgoLanePredictor.from_pretrained(args.weights)
    except (ModelError, ValueError) as e:
        print(f"lanenav bench fusion: {e}", file=sys.stderr)
        return 2
    t0 = time.perf_counter()
    per_map: dict = {}
    timing = {"render_s": 0.0, "network_s": 0.0, "fusion_s": 0.0}
    with tempfile.TemporaryDirectory(prefix="bench_fusion_") as tmp:
        for mi, path in enumerate(maps):
            try:
                hdmap = HDMap.load(path)
            except (MapMatchError, OSError) as e:
                print(f"lanenav bench fusion: {path}: {e}", file=sys.stderr)
                return 2
            localizer = Localizer(predictor, hdmap)
            plain = Localizer(predictor, hdmap, calibration=Calibration())
            for di in range(args.drives):
                seed = args.seed + 1000 * mi + di
                out = Path(tmp) / f"map{mi}_drive{di}"
                ta = time.perf_counter()
                try:
                    _simulate(hdmap, out, args, seed)
                except DatagenError as e:
                    print(f"lanenav bench fusion: {path.name}: {e}", file=sys.stderr)
                    continue
                rows = _read_drive(hdmap, out)
                tb = time.perf_counter()
                images = [cv2.imread(str(out / r[5])) for r in rows]
                preds = []
                for i in range(0, len(images), 32):
                    preds += predictor.predict_batch(images[i : i + 32])
                tc = time.perf_counter()
                per_map[f"{path.name}#{di}"] = _evaluate_map(
                    hdmap, localizer, plain, rows, preds, sigmas, args, seed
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
    if not per_map:
        print("lanenav bench fusion: no drive could be planned", file=sys.stderr)
        return 2
    total = {}
    for key in (f"{mode}:{s}" for mode in ERRORS for s in sigmas):
        frames = sum(r[key]["frames"] for r in per_map.values())
        total[key] = {
            "frames": frames,
            "matched": sum(r[key]["matched"] for r in per_map.values()),
            "accuracy": {
                m: sum(r[key]["correct"][m] for r in per_map.values()) / max(frames, 1)
                for m in METHODS
            },
        }
    cal = localizer.calibration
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
        "per_map": per_map,
        "total": total,
        "timing": {**timing, "total_s": time.perf_counter() - t0},
    }
    for mode, methods, title in (
        ("frame", SINGLE, "single frames (GNSS error independent per frame)"),
        ("drive", METHODS, f"simulated drives (GNSS error Gauss-Markov, tau {args.walk_tau:g} s)"),
    ):
        print(f"\n{title}\n")
        print("| method | " + " | ".join(f"σ = {s:g} m" for s in sigmas) + " |")
        print("|---|" + "---|" * len(sigmas))
        for m in methods:
            cells = [f"{100 * total[f'{mode}:{s}']['accuracy'][m]:.1f} %" for s in sigmas]
            print(f"| {LABELS[m]} | " + " | ".join(cells) + " |")
    first = total[f"frame:{sigmas[0]}"]
    print(
        f"\nframes {first['frames']} in {len(per_map)} drives on {len(maps)} maps; matched "
        f"{[total[k]['matched'] for k in total]}; calibration s={cal.evidence_scale:.3f} "
        f"T={cal.temperature:.3f}; look {args.look or 'default'}; "
        f"{report['timing']['total_s']:.0f} s"
    )
    for mode in ERRORS:
        acc = [total[f"{mode}:{s}"]["accuracy"] for s in sigmas]
        ok = all(a["fused"] >= max(a["gnss"], a["camera"]) for a in acc)
        print(f"{mode}: fused single frame >= the better source at every sigma: {ok}")
    if args.json:
        Path(args.json).write_text(json.dumps(report, indent=2, default=float) + "\n")
        print(f"wrote {args.json}")
    return 0
