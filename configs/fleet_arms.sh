#!/bin/bash
# Issue 23, MODEL.md "Fleet self-training / Adaptation" (session 4): simulate a team's
# drives (roof camera, held-out plain look, six multi-lane TRAINING maps), autolabel them,
# fine-tune the shipped weights three ways plus BN-only, evaluate every arm on the same
# test frames and reserved-map drives. Run from the repository root with the venv active.
#   configs/fleet_arms.sh drives | label | finetune | evaluate     (or: all)
set -euo pipefail
R=runs/fleet4; S=../shared/data/maps
MAPS=(lanelet2/interaction/maps/DR_CHN_Merging_ZS0.osm lanelet2/interaction/maps/DR_DEU_Merging_MT.osm
      lanelet2/interaction/maps/DR_Merging_TR0.osm lanelet2/interaction/maps/DR_USA_Intersection_MA.osm
      lanelet2/tactics2d_levelx/H_1_highD_DEU.osm lanelet2/tactics2d_levelx/I_0_inD_DEU.osm)
COMMON="--set train.steps=400 --set train.max_seconds=3000 --set train.threads=1 --set train.workers=1 --set train.val_every=200 --set train.seed=23"

drives() {  # = lanenav simulate-drive --map M --out D --seconds 60 --hz 5 --seed S --look plain --no-video, one process a map
  python - "${MAPS[@]}" <<'PY'
import sys
from pathlib import Path
from mapmatch import load_map
from service.datagen.drive import simulate_drive
for i, m in enumerate(sys.argv[1:], start=1):
    hdmap = load_map(Path("../shared/data/maps") / m)
    for s in range(200, 220):
        out = Path(f"runs/fleet4/drives/m{i}/s{s}")
        if not (out / "track.csv").is_file():
            simulate_drive(hdmap, out, seconds=60, hz=5, seed=s + 100 * i, video=False, look="plain")
PY
}
label() {
  for i in "${!MAPS[@]}"; do
    n=$((i + 1)); rm -rf $R/labelled/m$n
    lanenav autolabel $R/drives/m$n/s* --map $S/${MAPS[$i]} --out $R/labelled/m$n
  done
  rm -rf $R/oracle; python configs/oracle_labels.py $R/labelled/m* --out $R/oracle
}
folders() { ls -d $1/m* | sed 's/.*/"&"/' | paste -sd, -; }
finetune() {  # side by side, one thread each
  lanenav train --config configs/finetune.toml --out $R/ft_auto --no-progress $COMMON --set "train.real_data=[$(folders $R/labelled)]" > $R/ft_auto.log 2>&1 &
  lanenav train --config configs/finetune.toml --out $R/ft_synth --no-progress $COMMON --set "train.real_data=[]" --set train.real_ratio=0.0 > $R/ft_synth.log 2>&1 &
  wait
  lanenav train --config configs/finetune.toml --out $R/ft_oracle --no-progress $COMMON --set "train.real_data=[$(folders $R/oracle)]" > $R/ft_oracle.log 2>&1
}
evaluate() {  # no domain sidecar for any arm: the networks and their calibrations are compared
  E=$R/eval; mkdir -p $E
  lanenav adapt --frames $R/labelled --out $E/bn.pt
  for a in auto synth oracle; do cp $R/ft_$a/best.pt $E/$a.pt; done
  for a in bn auto synth oracle; do lanenav calibrate --weights $E/$a.pt --count 32 > $E/cal_$a.log 2>&1; done
  cp model/weights/default.pt $E/shipped.pt; cp model/weights/default.pt.calibration.json $E/shipped.pt.calibration.json
  for a in shipped bn synth auto oracle; do
    lanenav eval --weights $E/$a.pt --splits all --count 64 --look plain --eval-maps --no-figures --seed 20261218 --out $E/eval_$a.json > $E/eval_$a.log 2>&1
    lanenav bench fusion --weights $E/$a.pt --look plain --drives 5 --json $E/fusion5_$a.json > $E/fusion5_$a.txt 2>&1
  done
}
for step in "$@"; do
  case $step in
    drives|label|finetune|evaluate) $step ;;
    all) drives; label; finetune; evaluate ;;
    *) echo "configs/fleet_arms.sh: unknown step $step" >&2; exit 2 ;;
  esac
done
