"""Issue 23's control arm: the frames `lanenav autolabel` kept, with the simulator's true
lane as label instead of the autolabel (same files, same count), so a fine-tune on them
measures what the wrong autolabels cost. Simulated drives only (truth.csv beside the
track): a real team has no such file.

    python configs/oracle_labels.py runs/fleet4/labelled/m1 ... --out runs/fleet4/oracle
writes OUT/<name of each folder>/labels.jsonl whose `file` entries point back into the
labelled folders (relative paths), and prints how many autolabels the truth disagrees with.
"""

from __future__ import annotations

import argparse
import csv
import json
import os
from pathlib import Path


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("labelled", nargs="+", help="folders written by lanenav autolabel")
    ap.add_argument("--out", required=True)
    args = ap.parse_args()
    total = wrong = unknown = 0
    for folder in map(Path, args.labelled):
        manifest = json.loads((folder / "manifest.json").read_text())
        auto = {}
        with open(folder / "labels.jsonl") as f:
            for line in f:
                row = json.loads(line)
                auto[row["file"]] = row
        truths: dict[str, dict[float, dict]] = {}
        out_dir = Path(args.out) / folder.name
        out_dir.mkdir(parents=True, exist_ok=True)
        rel = os.path.relpath(folder, out_dir)
        rows = []
        for name, src in manifest["files"].items():
            track = Path(src["track"])
            if str(track) not in truths:
                with open(track.parent / "truth.csv") as f:
                    truths[str(track)] = {
                        round(float(r["timestamp"]), 3): r for r in csv.DictReader(f)
                    }
            t = truths[str(track)].get(round(float(src["timestamp"]), 3))
            total += 1
            if t is None or not t["lane_count"]:
                unknown += 1
                continue
            left, count = int(t["lane_from_left"]), int(t["lane_count"])
            label = {
                "file": f"{rel}/{name}",
                "left": left,
                "right": count - 1 - left,
                "lane_count": count,
            }
            a = auto[name]
            wrong += (a["left"], a["right"]) != (label["left"], label["right"])
            rows.append(label)
        with open(out_dir / "labels.jsonl", "w") as f:
            for r in rows:
                f.write(json.dumps(r) + "\n")
    print(f"{total} frames: {total - unknown} with a true lane, {wrong} autolabels differ from it")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
