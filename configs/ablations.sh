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
run() {
  case $1 in
    # data ablation: (a) today's recipe, (b) + randomised looks, (c) + map geometry, (d) + dense heads
    a) arm a "${CLASSIC[@]}" ;;
    b) arm b --set train.map_share=0.0 --set train.aux_dense_weight=0.0 ;;
    c) arm c --set train.aux_dense_weight=0.0 ;;
    d) arm d ;;
    # the paper's Table I ablation on the full recipe: no attention; attention without VP guidance
    noatt) arm noatt --set model.use_attention=false ;;
    novpl) arm novpl --set model.use_vpl=false ;;
    # input size at equal wall-clock time: 45 steps for an expected ~2.2x step time (measured
    # afterwards: 1.74x, so this arm got 22 % less time; MODEL.md)
    s288) arm s288 --set model.input_width=288 --set model.input_height=192 --set train.steps=45 --set train.warmup_steps=5 ;;
    # a second training seed: the spread of one arm
    a_seed1) arm a_seed1 "${CLASSIC[@]}" --set train.seed=1 ;;
    b_seed1) arm b_seed1 --set train.map_share=0.0 --set train.aux_dense_weight=0.0 --set train.seed=1 ;;
    c_seed1) arm c_seed1 --set train.aux_dense_weight=0.0 --set train.seed=1 ;;
    d_seed1) arm d_seed1 --set train.seed=1 ;;
    novpl_seed1) arm novpl_seed1 --set model.use_vpl=false --set train.seed=1 ;;
    # the lever the data ablation singled out: twice the share of map-geometry frames
    map06) arm map06 --set train.map_share=0.6 ;;
    map06_seed1) arm map06_seed1 --set train.map_share=0.6 --set train.seed=1 ;;
    *) echo "configs/ablations.sh: unknown arm $1" >&2; exit 2 ;;
  esac
}
# usage: configs/ablations.sh [ARM ...]   (default: every arm, in this order)
ARMS=("$@")
[ ${#ARMS[@]} -gt 0 ] || ARMS=(a b c d noatt novpl s288 a_seed1 b_seed1 c_seed1 d_seed1 novpl_seed1 map06 map06_seed1)
for name in "${ARMS[@]}"; do run "$name"; done
