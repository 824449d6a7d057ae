"""``lanenav map-bank --out BANK.npz``: cut training stretches from real HD maps once.

The bank (see :mod:`service.datagen.bank`) holds, per map, up to ``--per-map`` carriageway
stretches at random poses where the lane count is well defined; training and ``synth
--map`` read it instead of loading and sampling every map again. ``--maps train`` (the
default) takes every training map under ``../shared/data/maps`` and never the maps
reserved for evaluation; ``--maps eval`` takes only those.
"""

from __future__ import annotations

import argparse
import sys
import time
from collections import Counter
from pathlib import Path

from service.commands.errors import CommandError


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--out", required=True, help="output .npz bank (overwritten)")
    parser.add_argument(
        "--maps",
        nargs="+",
        default=["train"],
        metavar="MAP",
        help="'train' (every training map), 'eval' (the reserved evaluation maps) or map files",
    )
    parser.add_argument("--per-map", type=int, default=60, help="stretches per map (>= 1)")
    parser.add_argument("--seed", type=int, default=0, help="random seed")
    parser.add_argument("--ahead", type=float, default=150.0, help="metres kept ahead of a pose")
    parser.add_argument("--behind", type=float, default=10.0, help="metres kept behind a pose")


def run(args: argparse.Namespace) -> int:
    from service.datagen import bank as stretch_bank
    from service.datagen import maps

    if args.per_map < 1 or args.ahead <= 0 or args.behind < 0:
        raise CommandError("--per-map must be >= 1, --ahead > 0, --behind >= 0")
    paths: list[Path] = []
    for m in args.maps:
        if m == "train":
            paths += maps.TRAINING_MAPS
        elif m == "eval":
            paths += maps.EVAL_MAPS
        elif Path(m).is_file():
            paths.append(Path(m))
        else:
            raise CommandError(f"no such map file {m!r}")
    if not paths:
        raise CommandError(f"no maps found under {maps.MAPS_ROOT}")
    t0 = time.perf_counter()
    timings: dict[str, float] = {}
    bank = stretch_bank.build_stretch_bank(
        paths, args.per_map, args.seed, ahead_m=args.ahead, behind_m=args.behind, timings=timings
    )
    built_s = time.perf_counter() - t0
    if not bank:
        print("lanenav map-bank: no usable stretch in any map", file=sys.stderr)
        return 1
    try:
        stretch_bank.save_bank(args.out, bank)
    except OSError as e:
        raise CommandError(f"cannot write {args.out}: {e.strerror}") from e
    per_map = Counter(s.map_name for s in bank)
    for name, n in per_map.items():
        print(f"{n:5d}  {name}")
    counts = Counter(s.lane_count for s in bank)
    print(
        f"wrote {args.out}: {len(bank)} stretches from {len(per_map)} of {len(paths)} maps "
        f"in {built_s:.1f} s ({timings['load_s']:.1f} s loading maps, "
        f"{timings['sample_s']:.1f} s sampling: "
        f"{1000 * timings['sample_s'] / len(bank):.1f} ms a stretch); lane counts "
        + ", ".join(f"{k}: {counts[k]}" for k in sorted(counts))
    )
    return 0
