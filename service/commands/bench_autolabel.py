"""``lanenav bench autolabel``: label quality of ``lanenav autolabel`` on simulated drives.

Drives come from :func:`service.datagen.drive.simulate_drive` (the path of ``lanenav
simulate-drive``) on training maps only (the maps reserved for evaluation are refused),
with the simulator's usual GNSS error (a lateral bias per drive, a Gauss-Markov walk,
white noise, dropouts) scaled so that its lateral sigma is ``--sigma`` metres. Each
drive is decoded without the camera (:func:`service.batch.autolabel.label_drive`), once
per ``--lane-model`` (one curve each, on the same drives), and scored against the simulator's truth over a grid of posterior thresholds and
lane-change margins: the share of fixes kept, and the share of kept fixes whose label
(left and right) equals the truth. Frames play no part in the labels, so they are
rendered small.
"""

from __future__ import annotations

import argparse
import json
import math
import tempfile
from pathlib import Path

from service.commands.args import LOOK_CHOICES
from service.commands.errors import CommandError

#: Training maps with multi-lane carriageways (merges, highways, urban intersections).
DEFAULT_MAPS = (
    "lanelet2/interaction/maps/DR_CHN_Merging_ZS0.osm",
    "lanelet2/interaction/maps/DR_DEU_Merging_MT.osm",
    "lanelet2/interaction/maps/DR_Merging_TR0.osm",
    "lanelet2/interaction/maps/DR_USA_Intersection_MA.osm",
    "lanelet2/tactics2d_levelx/H_1_highD_DEU.osm",
    "lanelet2/tactics2d_levelx/I_0_inD_DEU.osm",
)


def _floats(text: str) -> list[float]:
    try:
        return [float(v) for v in text.split(",") if v.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"expected comma-separated numbers, got {text!r}"
        ) from None


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--map",
        action="append",
        default=None,
        help="training HD map, repeatable (default: six multi-lane training maps under "
        "../shared/data/maps); maps reserved for evaluation are refused",
    )
    parser.add_argument("--drives", type=int, default=2, help="drives per map (own seeds)")
    parser.add_argument("--seconds", type=float, default=60.0, help="length of one drive (s)")
    parser.add_argument("--hz", type=float, default=5.0, help="fixes per second")
    parser.add_argument("--seed", type=int, default=0, help="seed of the first drive")
    parser.add_argument(
        "--sigma", type=float, default=2.5, help="lateral GNSS error sigma per fix (m)"
    )
    parser.add_argument(
        "--thresholds",
        type=_floats,
        default=[0.5, 0.8, 0.9, 0.95, 0.98, 0.99, 0.995, 0.999],
        help="comma-separated posterior thresholds",
    )
    parser.add_argument(
        "--margins",
        type=_floats,
        default=[0.0, 1.0, 2.0, 3.0, 5.0],
        help="comma-separated lane-change margins (s)",
    )
    parser.add_argument(
        "--look", choices=LOOK_CHOICES, default="plain", help="look family of the frames"
    )
    parser.add_argument(
        "--lane-model",
        default="offset",
        help="comma-separated lane models to decode every drive with, one curve each on the "
        "same drives: offset (v2: the GNSS offset in the state, autolabel's default), "
        "independent (v1: every fix independent), settings (the settings' own, the service's)",
    )
    parser.add_argument("--json", type=Path, default=None, help="write the curve as JSON here")


def gnss_with_sigma(sigma_m: float):
    """The simulator's usual GNSS error model scaled to a lateral sigma of ``sigma_m``
    (bias, walk and white noise alike; dropouts unchanged)."""
    from dataclasses import replace

    from service.datagen.drive import GnssErrorModel

    base = GnssErrorModel()
    total = math.sqrt(base.lateral_bias_sigma_m**2 + base.walk_sigma_m**2 + base.white_sigma_m**2)
    k = sigma_m / total
    return replace(
        base,
        lateral_bias_sigma_m=k * base.lateral_bias_sigma_m,
        walk_sigma_m=k * base.walk_sigma_m,
        white_sigma_m=k * base.white_sigma_m,
    )


def run(args: argparse.Namespace) -> int:
    from mapmatch import load_map
    from mapmatch.errors import MapMatchError
    from service.batch.autolabel import (
        DEFAULT_MARGIN_S,
        DEFAULT_MIN_POSTERIOR,
        LANE_MODELS,
        AutolabelOptions,
        label_drive,
        label_quality,
        lane_model_for,
        read_truth,
    )
    from service.batch.errors import BatchError
    from service.batch.frames import plan_frames
    from service.batch.tracks import read_track
    from service.datagen.drive import simulate_drive
    from service.datagen.errors import DatagenError
    from service.datagen.maps import MAPS_ROOT, RESERVED_FOR_EVAL, eval_maps, map_name

    if args.drives < 1 or not args.seconds > 0 or not args.hz > 0 or not args.sigma > 0:
        msg = "--drives, --seconds, --hz and --sigma must be > 0"
        raise CommandError(f"{msg}")
    if not args.thresholds or not args.margins:
        raise CommandError("give at least one threshold and margin")
    kinds = [k.strip() for k in args.lane_model.split(",") if k.strip()]
    unknown = [k for k in kinds if k not in LANE_MODELS]
    if not kinds or unknown:
        raise CommandError(
            f"--lane-model: expected some of {', '.join(LANE_MODELS)}, got {args.lane_model!r}"
        )
    paths = [Path(p) for p in args.map] if args.map else [MAPS_ROOT / m for m in DEFAULT_MAPS]
    reserved = {p.resolve() for p in eval_maps()}
    for p in paths:
        if p.resolve() in reserved or map_name(p) in RESERVED_FOR_EVAL:
            raise CommandError(f"{p} is reserved for evaluation")
        if not p.is_file():
            raise CommandError(f"no map {p}")
    gnss = gnss_with_sigma(args.sigma)
    loose = AutolabelOptions(min_posterior=min(args.thresholds), margin_s=0.0)
    scored: dict[str, list] = {k: [] for k in kinds}  # lane model -> (drive, truth) pairs
    per_map = []
    try:
        with tempfile.TemporaryDirectory(prefix="lanenav-bench-autolabel-") as tmp:
            for m, path in enumerate(paths):
                hdmap = load_map(path)
                lane_models = {k: lane_model_for(hdmap, k) for k in kinds}
                for d in range(args.drives):
                    seed = args.seed + 1000 * m + d
                    out = Path(tmp) / f"{m:02d}_{d:02d}"
                    s = simulate_drive(
                        hdmap,
                        out,
                        seconds=args.seconds,
                        hz=args.hz,
                        seed=seed,
                        size_wh=(64, 48),
                        gnss=gnss,
                        video=False,
                        look=args.look,
                    )
                    track = read_track(out / "track.csv")
                    refs = plan_frames(track.fixes, track_path=out / "track.csv")
                    truth = read_truth(out / "truth.csv")
                    for k, lane_model in lane_models.items():
                        drive = label_drive(hdmap, lane_model, track, refs, loose)
                        scored[k].append((drive, truth))
                    per_map.append(
                        {
                            "map": map_name(path),
                            "seed": seed,
                            "fixes": len(track.fixes),
                            "lane_changes": s["lane_changes"],
                        }
                    )
    except (BatchError, DatagenError, MapMatchError, OSError, ValueError) as e:
        raise CommandError(str(e)) from e
    fixes = sum(r["fixes"] for r in per_map)
    changes = sum(r["lane_changes"] for r in per_map)
    print(
        f"{len(per_map)} drives on {len(paths)} training maps, {fixes} fixes, {changes} true "
        f"lane changes; GNSS lateral sigma {args.sigma:g} m, look {args.look}"
    )
    curves = {}
    for k in kinds:
        points = label_quality(scored[k], args.thresholds, args.margins)
        # per drive at the defaults: are wrong labels spread thinly, or whole drives?
        drives = []
        for record, pair in zip(per_map, scored[k], strict=True):
            (q,) = label_quality([pair], [DEFAULT_MIN_POSTERIOR], [DEFAULT_MARGIN_S])
            drives.append({**record, "kept_at_default": q.kept, "correct_at_default": q.correct})
        _print_curve(k, points, drives, DEFAULT_MIN_POSTERIOR, DEFAULT_MARGIN_S)
        curves[k] = {"drives": drives, "points": [_point_json(p) for p in points]}
    if args.json:
        doc = {"sigma_m": args.sigma, "look": args.look, "lane_models": curves}
        args.json.write_text(json.dumps(doc, indent=2) + "\n")
    return 0


def _print_curve(kind: str, points, drives: list[dict], min_posterior: float, margin_s: float):
    with_kept = [r for r in drives if r["kept_at_default"]]
    clean = sum(1 for r in with_kept if r["correct_at_default"] == r["kept_at_default"])
    bad = sum(1 for r in with_kept if r["correct_at_default"] < 0.5 * r["kept_at_default"])
    print(f"\nlane model: {kind}")
    print(
        f"at the defaults (posterior >= {min_posterior:g}, margin {margin_s:g} s) "
        f"{len(with_kept)} drives keep frames: every label right in {clean}, most labels "
        f"wrong in {bad}"
    )
    print(
        "| threshold | margin (s) | kept | correct labels | of which on 2+ lanes: kept, correct |"
    )
    print("|---|---|---|---|---|")

    def pct(v: float) -> str:
        return "-" if math.isnan(v) else f"{100 * v:.1f} %"

    for p in points:
        print(
            f"| {p.min_posterior:g} | {p.margin_s:g} | {pct(p.kept_share)} ({p.kept}) | "
            f"{pct(p.correct_share)} ({p.correct}/{p.kept}) | {p.kept_multi}, "
            f"{pct(p.correct_share_multi)} |"
        )


def _point_json(p) -> dict:
    return {
        "min_posterior": p.min_posterior,
        "margin_s": p.margin_s,
        "fixes": p.fixes,
        "kept": p.kept,
        "correct": p.correct,
        "kept_multi": p.kept_multi,
        "correct_multi": p.correct_multi,
    }
