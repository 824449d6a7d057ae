"""``lanenav calibrate``: fit the camera lane-likelihood calibration of a checkpoint on
validation frames and store it next to the weights (see ``model/calibration.py``)."""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

from service.commands.args import add_map_share, add_weights, map_share_of, split_names
from service.commands.errors import CommandError


def add_arguments(p: argparse.ArgumentParser) -> None:
    add_weights(p)
    p.add_argument("--splits", default="all", help="'all' or a comma-separated list of split names")
    p.add_argument(
        "--count",
        type=int,
        default=48,
        help="validation frames rendered per split (half fit, half report)",
    )
    p.add_argument(
        "--seed",
        type=int,
        default=1,
        help="stream seed within the validation partition (training chose its checkpoint "
        "on seed 0)",
    )
    add_map_share(p)
    p.add_argument("--plot", default=None, help="write the reliability diagram (PNG) here")
    p.add_argument("--report", default=None, help="write the fit report (JSON) here")
    p.add_argument(
        "--dry-run", action="store_true", help="fit and report, but do not write the sidecar"
    )


def run(args: argparse.Namespace) -> int:
    import torch

    from model import calibration
    from model.errors import ModelError
    from model.predictor import DEFAULT_WEIGHTS
    from model.synth import SPLITS
    from service.inference import load_network

    weights = Path(args.weights) if args.weights else DEFAULT_WEIGHTS
    splits = split_names(args.splits, SPLITS)
    if args.count < 4:
        raise CommandError("--count must be at least 4")
    try:
        net, cfg, meta = load_network(weights)
    except ModelError as e:
        raise CommandError(str(e)) from e
    map_share, stretches = map_share_of(args, meta)
    torch.set_num_threads(max(1, torch.get_num_threads()))
    t0 = time.perf_counter()
    vo = calibration.validation_outputs(
        net,
        splits,
        args.count,
        args.seed,
        (cfg.input_width, cfg.input_height),
        stretches=stretches,
        map_share=map_share,
    )
    t_render = time.perf_counter() - t0
    try:
        cal, tables = calibration.calibrate(vo)
    except ValueError as e:
        raise CommandError(str(e)) from e
    info = {
        **cal.info,
        "splits": splits,
        "count_per_split": args.count,
        "part": "val",
        "seed": args.seed,
        "map_share": map_share,
        "command": "lanenav calibrate"
        + (f" --weights {args.weights}" if args.weights else "")
        + f" --count {args.count} --seed {args.seed}"
        + ("" if args.map_share is None else f" --map-share {args.map_share}")
        + ("" if args.splits == "all" else f" --splits {args.splits}"),
    }
    cal = calibration.Calibration(cal.evidence_scale, cal.temperature, info)
    print(
        f"{weights.name}: evidence_scale {cal.evidence_scale:.3f}, temperature "
        f"{cal.temperature:.3f}\n"
        f"held-out {info['report_frames']} frames: NLL {info['nll_before']:.3f} -> "
        f"{info['nll_after']:.3f}, ECE {info['ece_before']:.3f} -> {info['ece_after']:.3f}, "
        f"top-lane accuracy {info['top_lane_accuracy']:.3f} "
        f"({t_render:.0f} s rendering + network, {time.perf_counter() - t0 - t_render:.1f} s fit)"
    )
    if args.plot:
        Path(args.plot).parent.mkdir(parents=True, exist_ok=True)
        calibration.plot_reliability(
            tables,
            args.plot,
            title=f"{weights.name}: camera lane likelihood on {info['report_frames']} held-out "
            f"validation frames ({len(splits)} splits, seed {args.seed})",
        )
        print(f"wrote {args.plot}")
    if args.report:
        Path(args.report).parent.mkdir(parents=True, exist_ok=True)
        Path(args.report).write_text(
            json.dumps({"calibration": cal.to_dict(), "reliability": tables}, indent=2) + "\n"
        )
        print(f"wrote {args.report}")
    if not args.dry_run:
        print(f"wrote {calibration.save(cal, weights)}")
    return 0
