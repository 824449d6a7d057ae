"""``lanenav train``: train EgoLaneNet from a TOML config (see configs/)."""

from __future__ import annotations

import argparse

from service.commands.errors import CommandError


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--config", required=True, help="TOML file with [model] and [train] tables")
    p.add_argument(
        "--set",
        dest="overrides",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="override a config value, e.g. --set train.steps=500 (repeatable)",
    )
    p.add_argument("--resume", default=None, help="resume exactly from a last.pt checkpoint")
    p.add_argument("--out", default="runs/train", help="output folder (checkpoints, metrics.jsonl)")
    p.add_argument("--device", default=None, help="torch device (default: cuda if available)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")


def training_stretches(tc):
    """Map stretches for ``train.map_share`` from the bank at ``train.map_bank`` (built from
    :data:`service.datagen.maps.TRAINING_MAPS` when missing or stale); None without maps.
    A stretch from a map reserved for evaluation is refused, whatever the bank holds."""
    if tc.map_share <= 0:
        return None
    from service.datagen.bank import cached_bank
    from service.datagen.maps import EVAL_MAPS, map_name

    bank = cached_bank(tc.map_bank)
    if not bank:
        raise ValueError(
            f"train.map_share > 0 but the stretch bank {tc.map_bank} is empty "
            "(are the maps in ../shared/data/maps/lanelet2 there?)"
        )
    reserved = {map_name(p) for p in EVAL_MAPS}
    leaked = sorted({st.map_name for st in bank} & reserved)
    if leaked:
        raise ValueError(f"{tc.map_bank} holds stretches of evaluation maps: {', '.join(leaked)}")
    return bank


def run(args: argparse.Namespace) -> int:
    from model.errors import ModelError
    from model.train import train
    from model.train_config import ConfigError, load_run_config

    try:
        run_cfg = load_run_config(args.config, args.overrides)
    except ConfigError as e:
        raise CommandError(str(e)) from e
    try:
        stretches = training_stretches(run_cfg.train)
        summary = train(
            run_cfg,
            args.out,
            resume=args.resume,
            progress=not args.no_progress,
            device=args.device,
            stretches=stretches,
        )
    except (ModelError, ValueError, FileNotFoundError) as e:
        raise CommandError(str(e)) from e
    print(
        f"best validation F1 {summary['best_f1']:.4f} at {summary['out_dir']}/best.pt "
        f"({summary['step']} steps, {summary['wall_time_s']:.0f} s, stopped: {summary['stop_reason']})"
    )
    return 0
