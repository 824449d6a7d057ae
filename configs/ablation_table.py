"""Markdown rows of MODEL.md's ablation tables from `lanenav eval` reports.

    python configs/ablation_table.py runs/eval/abl3_a.json runs/eval/abl3_d.json ...

One row per report: F1 @ threshold (%) per column, the mean of the eight synthetic
splits, then F1 without rejection on the held-out look, the held-out maps and the mean
of the eight splits.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

from model.synth.splits import SPLITS  # the eight synthetic splits, in Table I order

EXTRA = ("look:plain", "maps")


def row(path: Path) -> str:
    s = json.loads(path.read_text())["splits"]
    f1 = [100 * s[c]["f1"] for c in SPLITS + EXTRA]
    nr = [100 * s[c]["f1_no_rejection"] for c in SPLITS + EXTRA]
    mean8 = sum(f1[:8]) / 8
    mean8_nr = sum(nr[:8]) / 8
    name = path.stem.removeprefix("abl3_")
    cells = [f"{v:.1f}" for v in f1] + [f"{mean8:.1f}", f"{nr[8]:.1f}", f"{nr[9]:.1f}"]
    cells.append(f"{mean8_nr:.1f}")
    return f"| {name} | " + " | ".join(cells) + " |"


def main(argv: list[str]) -> int:
    print(
        "| arm | " + " | ".join(SPLITS + EXTRA) + " | mean of 8 | no rej. look:plain "
        "| no rej. maps | no rej. mean of 8 |"
    )
    print("|---" * (len(SPLITS) + len(EXTRA) + 5) + "|")
    for p in argv:
        print(row(Path(p)))
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
