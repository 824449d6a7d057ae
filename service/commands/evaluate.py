"""``lanenav eval``: the paper's Table I on fresh synthetic test seeds, plus its figures."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from service.commands.args import add_look, add_weights, split_names
from service.commands.errors import CommandError


def add_arguments(p: argparse.ArgumentParser) -> None:
    add_weights(p)
    p.add_argument(
        "--splits",
        default="all",
        help="'all' or a comma-separated list of split names (see `lanenav synth --help`)",
    )
    p.add_argument("--count", type=int, default=500, help="frames rendered per split")
    p.add_argument("--seed", type=int, default=1000, help="stream seed of the rendered frames")
    p.add_argument(
        "--threshold",
        type=float,
        default=None,
        help="uncertainty threshold in [0, 1] (default: the checkpoint's)",
    )
    p.add_argument("--out", default=None, help="write the report as JSON here")
    p.add_argument("--plots", default=None, help="write PNG figures into this folder")
    p.add_argument(
        "--no-figures", action="store_true", help="skip the occlusion and lane-change runs"
    )
    p.add_argument(
        "--part",
        choices=("test", "val"),
        default="test",
        help="seed partition to render (test: never seen in training; val: for choosing "
        "the threshold)",
    )
    add_look(
        p,
        "add a column of --count frames in this look family over the splits' cameras "
        "(plain is held out of training: the unseen-look test)",
    )
    p.add_argument(
        "--map",
        dest="maps",
        action="append",
        default=[],
        metavar="FILE",
        help="add a 'maps' column of --count frames on these HD maps (repeatable; for the "
        "unseen-road test use the three maps reserved for evaluation, see --eval-maps)",
    )
    p.add_argument(
        "--eval-maps",
        action="store_true",
        help="shorthand for --map with each of the three maps reserved for evaluation",
    )
    p.add_argument(
        "--choose-threshold",
        action="store_true",
        help="print mean F1 over the splits for each uncertainty threshold and the best one "
        "(run it on --part val)",
    )


def choose_threshold(report: dict) -> dict:
    """Mean F1 over the report's splits at each threshold of its uncertainty-precision
    curves, and the threshold that maximises it."""
    curves = [r["uncertainty_precision"] for r in report["splits"].values()]
    thresholds = curves[0]["threshold"]
    mean_f1 = [sum(c["f1"][i] for c in curves) / len(curves) for i in range(len(thresholds))]
    best = thresholds[max(range(len(thresholds)), key=lambda i: mean_f1[i])]
    return {"threshold": thresholds, "mean_f1": mean_f1, "best": best}


def eval_stretches(maps: list[str], count: int, seed: int) -> list:
    """About ``count`` road stretches spread over ``maps`` (deterministic for ``seed``),
    interleaved map by map so that any prefix mixes the maps."""
    import math

    import numpy as np

    from mapmatch import load_map
    from service.datagen.maps import map_name
    from service.datagen.stretches import sample_stretches

    per_map = max(1, math.ceil(count / len(maps)))
    by_map = []
    for path in maps:
        try:
            hdmap = load_map(path)
        except Exception as e:  # the loaders name the file and the problem
            raise ValueError(str(e)) from e
        rng = np.random.default_rng([seed, len(by_map)])
        got = sample_stretches(hdmap, per_map, rng, name=map_name(path))
        if not got:
            raise ValueError(f"{path}: no carriageway with a well-defined lane count")
        by_map.append(got)
    out = []
    for i in range(max(len(b) for b in by_map)):
        out += [b[i] for b in by_map if i < len(b)]
    return out


def run(args: argparse.Namespace) -> int:
    from model.errors import ModelError
    from model.evaluate import evaluate, plot_report, table_one
    from model.predictor import DEFAULT_THRESHOLD, DEFAULT_WEIGHTS
    from model.synth import SPLITS
    from service.inference import load_network

    if args.count < 1:
        raise CommandError("--count must be >= 1")
    splits = split_names(args.splits, SPLITS)
    weights = Path(args.weights) if args.weights else DEFAULT_WEIGHTS
    try:
        net, cfg, meta = load_network(weights)
    except ModelError as e:
        raise CommandError(str(e)) from e
    threshold = args.threshold
    if threshold is None:
        threshold = float(meta.get("threshold", DEFAULT_THRESHOLD))
    maps = list(args.maps)
    if args.eval_maps:
        from service.datagen.maps import EVAL_MAPS

        maps += [str(p) for p in EVAL_MAPS]
    stretches = None
    if maps:
        try:
            stretches = eval_stretches(maps, args.count, args.seed)
        except ValueError as e:
            raise CommandError(str(e)) from e
    report = evaluate(
        net,
        splits,
        args.count,
        args.seed,
        threshold,
        (cfg.input_width, cfg.input_height),
        figures=not args.no_figures,
        part=args.part,
        look=args.look,
        stretches=stretches,
    )
    if maps:
        report["maps"] = [Path(m).name for m in maps]
    report["weights"] = str(weights)
    report["model"] = {
        "name": meta.get("name"),
        "version": meta.get("version"),
        "config": cfg.to_dict(),
    }
    print(table_one(report))
    if args.choose_threshold:
        report["threshold_choice"] = choose_threshold(report)
        for t, f in zip(
            report["threshold_choice"]["threshold"],
            report["threshold_choice"]["mean_f1"],
            strict=True,
        ):
            print(f"threshold {t:.2f}: mean F1 over splits {100 * f:.1f}")
        print(f"best threshold by mean F1 on {args.part}: {report['threshold_choice']['best']:.2f}")
    if args.out:
        Path(args.out).parent.mkdir(parents=True, exist_ok=True)
        Path(args.out).write_text(json.dumps(report, indent=2) + "\n")
        print(f"report written to {args.out}")
    if args.plots:
        for p in plot_report(report, Path(args.plots)):
            print(f"figure {p}")
    return 0
