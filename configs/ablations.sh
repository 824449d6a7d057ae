#!/bin/bash
# The ablation arms of MODEL.md ("Ablations at equal budget"), as run on 2026-12-16.
# Every arm: warm start from the 2026.12.13 weights (runs/shipped_20261213.pt, see
# configs/generalise.toml), 100 steps x 32 frames, the same data seed unless the arm
# names another, then the same 1 000 test frames (100 per column, seed 20261217).
# Run from the repository root with the venv active; about 5 minutes an arm on the
# shared 2-core CPU. Print the table: python configs/ablation_table.py runs/eval/abl3_*.json
set -euo pipefail
EVAL="--splits all --count 100 --look plain --eval-maps --no-figures --seed 20261217"
ARM="lanenav train --config configs/generalise.toml --no-progress --set train.steps=100 --set train.warmup_steps=10 --set train.val_every=100 --set train.val_count=16 --set train.max_seconds=0"
mkdir -p runs/eval
arm() {
  name=$1; shift
  $ARM --out "runs/abl3_$name" "$@" > "runs/abl3_$name.log" 2>&1
  lanenav eval --weights "runs/abl3_$name/best.pt" $EVAL --out "runs/eval/abl3_$name.json" > "runs/eval/abl3_$name.log" 2>&1
}
CLASSIC=(--set 'train.looks={classic=1.0}' --set train.map_share=0.0 --set train.aux_dense_weight=0.0)
# data ablation: (a) today's recipe, (b) + randomised looks, (c) + map geometry, (d) + dense heads
arm a "${CLASSIC[@]}"
arm b --set train.map_share=0.0 --set train.aux_dense_weight=0.0
arm c --set train.aux_dense_weight=0.0
arm d
# the paper's Table I ablation on the full recipe: no attention; attention without VP guidance
arm noatt --set model.use_attention=false
arm novpl --set model.use_vpl=false
# input size at equal wall-clock time: 45 steps for an expected ~2.2x step time (measured
# afterwards: 1.74x, so this arm got 22 % less time; MODEL.md)
arm s288 --set model.input_width=288 --set model.input_height=192 --set train.steps=45 --set train.warmup_steps=5
# a second training seed for (a) and (d): the spread of one arm
arm a_seed1 "${CLASSIC[@]}" --set train.seed=1
arm d_seed1 --set train.seed=1
