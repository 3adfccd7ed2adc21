#!/usr/bin/env bash
# Stage 9 (an experiment on top of the bundled checkpoint; docs/networks.md, docs/history/):
# LM-O-like scenes with the real LM distractor objects, the benchvise standing against the
# target in every layout, and 800 steps of fine-tuning of checkpoints/lmo.pt on them.
#
#   bash scripts/train_stage9.sh [COUNT_PER_OBJECT=300] [STEPS=800]
#
# Measured on the 2-core development machine: 2,400 crops + 200 held-out in about 35 min (two
# processes), the fine-tuning in runs/lmo_s9.
set -euo pipefail
COUNT=${1:-300}
STEPS=${2:-800}
LMO=${MIREFINE_LMO:-../shared/data/lmo}
DIS=${MIREFINE_LM_DISTRACTORS:-../shared/data/lm_distractors/models}
BIN=.venv/bin/mirefine
[ -f data/backgrounds.npz ] || bash scripts/get_backgrounds.sh data/backgrounds.npz
# the look is benchmarks/common.py's STAGE9_LOOK (and its augmentation STAGE9_AUGMENT below), which
# scripts/gpu_train.py and benchmarks/data_scaling.py use
LOOK=(--clutter 7 --distractors 2 --spp 32 --smooth-shading 4 --auto-exposure 0.7 1.0 --table-uv-scale 15
      --marker-board 0.5 --clutter-spread 0.3 --distractor-models "$DIS" --centre-piece 2 --backgrounds data/backgrounds.npz)
synth9() {
  for o in "$@"; do
    $BIN synth --models "$LMO/models" --obj-id "$o" --count "$COUNT" "${LOOK[@]}" --seed 8 -o "data/synth9/obj$o" --quiet
    $BIN synth --models "$LMO/models" --obj-id "$o" --count 25 --shard-size 25 "${LOOK[@]}" --seed 108 \
      -o "data/synth9_val/obj$o" --quiet
  done
}
synth9 1 5 8 10 & A=$!
synth9 6 9 11 12 & B=$!
wait $A $B
$BIN train --data data/synth9/obj{1,5,6,8,9,10,11,12} --init checkpoints/lmo.pt -o runs/lmo_s9 --steps "$STEPS" \
  --lr 4e-4 --blur-prob 0.5 --blur-sigma 0.5 1.5 --noise-std 0.02 --noise-prob 0.5 --gamma 0.3 \
  --checkpoint-every 200 --models "$LMO/models" --quiet
echo "wrote runs/lmo_s9/model.pt"
