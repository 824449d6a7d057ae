"""``lanenav score``: score a corrected drive against its truth."""

from __future__ import annotations

import argparse
import json
from dataclasses import asdict
from pathlib import Path

from service.commands.errors import CommandError


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--truth", type=Path, required=True, help="truth.csv written by lanenav simulate-drive"
    )
    parser.add_argument(
        "--corrected", type=Path, required=True, help="output CSV of lanenav correct"
    )
    parser.add_argument("--json", action="store_true", help="print the figures as JSON")


def run(args: argparse.Namespace) -> int:
    from service.batch.errors import BatchError
    from service.batch.score import score

    try:
        rep = score(args.truth, args.corrected)
    except BatchError as e:
        raise CommandError(str(e)) from e
    print(json.dumps(_rounded(asdict(rep))) if args.json else rep.as_text())
    return 0


def _rounded(figures: dict) -> dict:
    """ScoreReport's floats are metres (``*_m``) or shares in [0, 1] (its docstring)."""
    from service import rounding

    return {
        k: (rounding.metres(v) if k.endswith("_m") else rounding.probability(v))
        if isinstance(v, float)
        else v
        for k, v in figures.items()
    }
