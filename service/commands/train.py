"""``lanenav train``: train EgoLaneNet from a TOML config (see configs/)."""

from __future__ import annotations

import argparse
import sys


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


def run(args: argparse.Namespace) -> int:
    from model.errors import ModelError
    from model.train import train
    from model.train_config import ConfigError, load_run_config

    try:
        run_cfg = load_run_config(args.config, args.overrides)
    except ConfigError as e:
        print(f"lanenav train: {e}", file=sys.stderr)
        return 2
    try:
        summary = train(
            run_cfg, args.out, resume=args.resume, progress=not args.no_progress, device=args.device
        )
    except (ModelError, ValueError, FileNotFoundError) as e:
        print(f"lanenav train: {e}", file=sys.stderr)
        return 2
    print(
        f"best validation F1 {summary['best_f1']:.4f} at {summary['out_dir']}/best.pt "
        f"({summary['step']} steps, {summary['wall_time_s']:.0f} s, stopped: {summary['stop_reason']})"
    )
    return 0
