#!/bin/bash
# The backbone arms of MODEL.md ("Camera v3: backbone comparison"), issue 25.
# Every arm: configs/backbone.toml (EfficientNet-Lite0 from ImageNet, map share 0.5, no
# dense heads, lr 5e-4, backbone at 0.2x), the same data seed, one thread each, run two
# at a time side by side for the same wall-clock budget (train.max_seconds), then the
# same test frames. Run from the repository root with the venv active and the training
# extra installed (pip install -e '.[train]'); the stretch bank first:
#   lanenav map-bank --out runs/bank_train.npz
# Print the table: python configs/ablation_table.py runs/eval/v3_*.json
set -euo pipefail
TRAIN="lanenav train --config configs/backbone.toml --no-progress"
EVAL="--splits all --count ${COUNT:-150} --look plain --eval-maps --no-figures --seed 20261217"
mkdir -p runs/eval
arm() {
  name=$1; shift
  $TRAIN --out "runs/v3_$name" "$@" > "runs/v3_$name.log" 2>&1
  [ -z "${SKIP_EVAL:-}" ] || return 0
  lanenav eval --weights "runs/v3_$name/best.pt" $EVAL --out "runs/eval/v3_$name.json" > "runs/eval/v3_$name.log" 2>&1
}
run() {
  case $1 in
    # (c) full fine-tune, backbone at 0.2x the heads' rate
    c) arm c ;;
    # session 2 (a quiet CPU, 6 000 s each, side by side, one thread each):
    # (a) ResNet18-lite from scratch, same recipe otherwise
    a) arm a --set model.backbone=resnet18 --set train.backbone_init= --set train.steps=3000 --set train.max_seconds=6000 ;;
    # (c1) as (c) with the whole network at lr 5e-4 (the probe recipe)
    c1) arm c1 --set train.backbone_lr_scale=1.0 --set train.steps=3000 --set train.max_seconds=6000 ;;
    # (c2) c1 continued: warm start from its last checkpoint (float16, in git history:
    # git show 0c726f0:model/weights/warmstart/effnet_c1_20261217.pt > runs/effnet_c1_20261217.pt),
    # lr 3e-4, 2 100 s on the then quiet machine (two threads). c2's own last checkpoint was
    # model/weights/warmstart/effnet_c2_20261217.pt (in the history, see c3).
    c2) arm c2 --set train.backbone_init= --set train.init_weights=runs/effnet_c1_20261217.pt --set train.backbone_lr_scale=1.0 --set train.lr=3e-4 --set train.warmup_steps=50 --set train.steps=1500 --set train.max_seconds=2100 --set train.threads=2 ;;
    # (c3) c2 continued from its float16 checkpoint (model/weights/warmstart/effnet_c2_20261217.pt),
    # same recipe as c2 but a fresh training stream and validation set (train.seed 7: c1
    # and c2 both read seed 0's stream from its start), 7 000 s, two threads (session 3).
    # c2's checkpoint left the tree when c3 shipped: git show 2953361:model/weights/warmstart/effnet_c2_20261217.pt
    # > runs/effnet_c2_20261217.pt. c3's last checkpoint (float16) was model/weights/warmstart/effnet_c3_20261217.pt (in the history at e96da97, see c4):
    # (c4) continued from it.
    c3) arm c3 --set train.backbone_init= --set train.init_weights=runs/effnet_c2_20261217.pt --set train.backbone_lr_scale=1.0 --set train.lr=3e-4 --set train.warmup_steps=50 --set train.steps=4000 --set train.max_seconds=7000 --set train.threads=2 --set train.seed=7 ;;
    # (c4) c3 continued from its float16 checkpoint (in the history since c4 replaced it:
    # git show e96da97:model/weights/warmstart/effnet_c3_20261217.pt > runs/effnet_c3_20261217.pt),
    # a warm restart at lr 2e-4 (cosine to the floor at the time budget), a fresh stream and
    # validation set (train.seed 11), 6 000 s, two threads (session 4). Its last checkpoint,
    # float16, is model/weights/warmstart/effnet_c4_20261217.pt: the next run continues from it.
    c4) arm c4 --set train.backbone_init= --set train.init_weights=runs/effnet_c3_20261217.pt --set train.backbone_lr_scale=1.0 --set train.lr=2e-4 --set train.warmup_steps=50 --set train.steps=4000 --set train.max_seconds=6000 --set train.threads=2 --set train.seed=11 ;;
    # (d) as (c) with the stem and stages 1-3 frozen (weights and BN statistics)
    d) arm d --set train.freeze_stages=3 ;;
    # the backbone's learning rate, at a short equal budget (1 100 s each, side by side,
    # validation at the end only; run with SKIP_EVAL=1): 0.2x (as c) against 1x
    short_lr02) arm short_lr02 --set train.max_seconds=1100 --set train.val_every=100000 ;;
    short_lr1) arm short_lr1 --set train.max_seconds=1100 --set train.val_every=100000 --set train.backbone_lr_scale=1.0 ;;
    *) echo "configs/backbone_arms.sh: unknown arm $1" >&2; exit 2 ;;
  esac
}
# usage: configs/backbone_arms.sh ARM [ARM ...]   (each in its own process to run side by side)
for name in "$@"; do run "$name"; done
