#!/bin/bash
# Evaluate a camera candidate as MODEL.md "Session 4: (c4)" did, from the last checkpoint of
# a run: float16 candidate, calibration and domain check (the checkpoint's map share),
# threshold on validation, the test frames of the tables, the real photos (measured only),
# bench fusion on the training merges; then, once and only after the decision rule is
# written down, the reserved maps for the candidate and the shipped weights.
#   configs/candidate_eval.sh RUN_DIR OUT_DIR VERSION            (e.g. runs/v3_c4 runs/ship4 2026.12.17.4)
#   configs/candidate_eval.sh --reserved OUT_DIR
set -euo pipefail
if [ "$1" = --reserved ]; then
  S=$2
  lanenav bench fusion --weights $S/candidate.pt --json $S/fusion_reserved_candidate.json > $S/fusion_reserved_candidate.txt 2>&1
  lanenav bench fusion --json $S/fusion_reserved_shipped.json > $S/fusion_reserved_shipped.txt 2>&1
  exit 0
fi
RUN=$1; S=$2; VERSION=$3; C=$S/candidate.pt
mkdir -p $S
python - "$RUN/last.pt" "$C" "$VERSION" <<'PY'
import sys
from model.checkpoint import load_checkpoint, save_checkpoint
net, cfg, meta = load_checkpoint(sys.argv[1])
meta = dict(meta, name="egolane-effnet-lite0", version=sys.argv[3])
save_checkpoint(sys.argv[2], net, cfg, meta, half=True)
PY
(
  lanenav eval --weights $C --part val --seed 1 --count 160 --no-figures --choose-threshold > $S/val_threshold.txt
  T=$(grep "best threshold" $S/val_threshold.txt | awk '{print $NF}')
  lanenav eval --weights $C --splits all --count 150 --look plain --eval-maps --no-figures --seed 20261217 --threshold $T --out $S/test.json > $S/test.log
) &
(
  lanenav calibrate --weights $C --count 64 --seed 1 --report $S/calibration.json > $S/calibrate.txt
  lanenav fit-domain --weights $C --real-frames ../shared/data/frames --eval-maps --report $S/domain.json > $S/fit_domain.txt
  lanenav eval-real --frames ../shared/data/frames --weights $C --out $S/real.json > $S/real.txt
  M=../shared/data/maps/lanelet2/interaction/maps
  lanenav bench fusion --map $M/DR_CHN_Merging_ZS0.osm --map $M/DR_DEU_Merging_MT.osm --map $M/DR_Merging_TR0.osm \
    --drives 6 --weights $C --json $S/fusion_train.json > $S/fusion_train.txt
) &
wait
