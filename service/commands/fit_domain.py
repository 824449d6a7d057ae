"""``lanenav fit-domain``: fit the domain check of a checkpoint on rendered validation
frames, choose its threshold on rendered frames only, and store it beside the weights
(see ``model/domain.py``).

``--real-frames`` and ``--eval-maps`` only *report* the score on those frames (the real
photos and the maps reserved for evaluation never take part in the fit or the choice).
"""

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
        default=64,
        help="validation frames per split to fit on (half as many again per split in the "
        "training looks and in the held-out look to choose the threshold)",
    )
    p.add_argument(
        "--seed",
        type=int,
        default=2,
        help="stream seed within the validation partition (seed 0 chose the checkpoint, "
        "seed 1 fitted the calibration)",
    )
    p.add_argument("--components", type=int, default=None, help="PPCA components (default 16)")
    add_map_share(p)
    p.add_argument(
        "--real-frames",
        default=None,
        help="folder of real photos to report the score on (report only, never fitted on)",
    )
    p.add_argument(
        "--eval-maps",
        action="store_true",
        help="report the score on frames rendered on the three maps reserved for evaluation",
    )
    p.add_argument("--report", default=None, help="write the fit report (JSON) here")
    p.add_argument(
        "--dry-run", action="store_true", help="fit and report, but do not write the sidecar"
    )


def _real_scores(predictor, root: Path) -> list[dict]:
    import cv2

    from model.real_frames import collect_frames

    rows = []
    for path, _ in collect_frames(root):
        img = cv2.imread(str(path), cv2.IMREAD_COLOR)
        if img is None:
            continue
        p = predictor.predict(img)
        rows.append(
            {"file": str(path.relative_to(root)), "score": p.domain_score, "in_domain": p.in_domain}
        )
    return rows


def _map_scores(net, check, splits: list[str], count: int, seed: int) -> list[float]:
    """Scores of about ``count`` test frames on the reserved maps, spread over the
    splits' cameras as ``lanenav eval --eval-maps`` renders them."""
    import numpy as np

    from model import domain
    from model.synth import render_set
    from model.synth.stream import split_stretches
    from service.commands.evaluate import eval_stretches
    from service.datagen.maps import EVAL_MAPS

    if not EVAL_MAPS:
        return []
    stretches = eval_stretches([str(p) for p in EVAL_MAPS], count, seed)
    if not stretches:
        return []
    size = (net.cfg.input_width, net.cfg.input_height)
    per = max(1, count // len(splits))
    images = [
        render_set(
            sp, "test", seed + k, per, size, stretches=split_stretches(stretches, k, len(splits))
        )["image"]
        for k, sp in enumerate(splits)
    ]
    return [float(s) for s in check.score(domain.network_features(net, np.concatenate(images)))]


def run(args: argparse.Namespace) -> int:
    import numpy as np

    from model import domain
    from model.checkpoint import load_checkpoint
    from model.errors import ModelError
    from model.predictor import DEFAULT_WEIGHTS, EgoLanePredictor
    from model.synth import SPLITS

    weights = Path(args.weights) if args.weights else DEFAULT_WEIGHTS
    splits = split_names(args.splits, SPLITS)
    if args.count < 8:
        raise CommandError("--count must be at least 8")
    components = domain.DEFAULT_COMPONENTS if args.components is None else args.components
    if args.real_frames and not Path(args.real_frames).is_dir():
        raise CommandError(f"no folder {args.real_frames}")
    try:
        net, _cfg, meta = load_checkpoint(weights)
    except ModelError as e:
        raise CommandError(str(e)) from e
    map_share, stretches = map_share_of(args, meta)
    t0 = time.perf_counter()
    try:
        result = domain.fit_rendered(
            net, splits, args.count, args.seed, components, stretches=stretches, map_share=map_share
        )
    except ValueError as e:
        raise CommandError(str(e)) from e
    check = result.check
    report = {
        **check.info,
        "components": components,
        "threshold": check.threshold,
        "command": "lanenav fit-domain"
        + (f" --weights {args.weights}" if args.weights else "")
        + f" --count {args.count} --seed {args.seed}"
        + ("" if args.components is None else f" --components {args.components}")
        + ("" if args.map_share is None else f" --map-share {args.map_share}")
        + ("" if args.splits == "all" else f" --splits {args.splits}"),
    }
    check = check.with_threshold(check.threshold, {"command": report["command"]})
    choice = report["threshold_choice"]
    print(
        f"{weights.name}: domain threshold {check.threshold:.3f} on the score (about 1 in "
        f"domain): passes {100 * choice['in_domain_pass']:.1f} % of "
        f"{choice['in_domain_frames']} rendered reference frames, flags "
        f"{100 * choice['corrupted_flagged']:.1f} % of their heavy corruptions "
        f"({time.perf_counter() - t0:.0f} s)"
    )
    by_kind = ", ".join(
        f"{k} {100 * v:.0f} %" for k, v in choice["corrupted_flagged_by_kind"].items()
    )
    print(f"  corruptions flagged by kind: {by_kind}")
    for name, q in report["scores"].items():
        print(
            f"  {name:14s} n={q['n']:4d}  p05 {q['p05']:.2f}  median {q['median']:.2f}  "
            f"p95 {q['p95']:.2f}"
        )
    if args.eval_maps:
        s = _map_scores(net, check, splits, max(8, args.count // 2) * len(splits), args.seed)
        if s:
            arr = np.asarray(s)
            report["eval_maps"] = {
                **domain.quantiles(arr),
                "flagged_share": float(np.mean(arr > check.threshold)),
            }
            q = report["eval_maps"]
            print(
                f"  {'eval_maps':14s} n={q['n']:4d}  p05 {q['p05']:.2f}  median "
                f"{q['median']:.2f}  p95 {q['p95']:.2f}  flagged {100 * q['flagged_share']:.1f} %"
            )
        else:
            print("  eval_maps: the reserved maps are not there; skipped")
    if args.real_frames:
        predictor = EgoLanePredictor.from_network(net, {**meta, "domain": check.to_dict()})
        rows = _real_scores(predictor, Path(args.real_frames))
        if rows:
            arr = np.asarray([r["score"] for r in rows])
            report["real_frames"] = {
                **domain.quantiles(arr),
                "flagged_share": float(np.mean(arr > check.threshold)),
                "frames": rows,
            }
            q = report["real_frames"]
            print(
                f"  {'real_frames':14s} n={q['n']:4d}  p05 {q['p05']:.2f}  median "
                f"{q['median']:.2f}  p95 {q['p95']:.2f}  flagged {100 * q['flagged_share']:.1f} %"
            )
    if args.report:
        Path(args.report).parent.mkdir(parents=True, exist_ok=True)
        Path(args.report).write_text(json.dumps(report, indent=2) + "\n")
        print(f"wrote {args.report}")
    if not args.dry_run:
        print(f"wrote {domain.save(check, weights)}")
    return 0
