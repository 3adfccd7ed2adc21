#!/usr/bin/env bash
# Reproduces the bundled checkpoint checkpoints/lmo.pt: background bank, synthetic crops for the
# 8 LM-O objects (two processes), training on the CPU (or a CUDA GPU when present).
#
#   bash scripts/train_lmo.sh [COUNT_PER_OBJECT=1000] [STEPS=2800] [EXTEND_TO=6000]
#
# Training runs in two stages, as the bundled checkpoint was made: STEPS steps, then the same run
# resumed and extended to EXTEND_TO steps (its cosine schedule re-stretched to the new length,
# so the learning rate steps back up once). EXTEND_TO=0 skips the second stage.
# Measured on the 2-core development machine: 24 min of data, 55 + 50 min of training.
set -euo pipefail
COUNT=${1:-1000}
STEPS=${2:-2800}
EXTEND_TO=${3:-6000}
LMO=${MIREFINE_LMO:-../shared/data/lmo}
BIN=.venv/bin/mirefine
[ -f data/backgrounds.npz ] || bash scripts/get_backgrounds.sh data/backgrounds.npz
synth() {
  for o in "$@"; do
    $BIN synth --models "$LMO/models" --obj-id "$o" --count "$COUNT" --clutter 4 --distractors 4 \
      --backgrounds data/backgrounds.npz --seed 0 -o "data/synth/obj$o" --quiet
  done
}
synth 1 5 8 10 & A=$!
synth 6 9 11 12 & B=$!
wait $A $B
$BIN train --data data/synth/obj{1,5,6,8,9,10,11,12} -o runs/lmo --steps "$STEPS" --checkpoint-every 400 --quiet
if [ "$EXTEND_TO" -gt "$STEPS" ]; then
  $BIN train --data data/synth/obj{1,5,6,8,9,10,11,12} -o runs/lmo --steps "$EXTEND_TO" --checkpoint-every 400 --quiet
fi
mkdir -p checkpoints
cp runs/lmo/model.pt checkpoints/lmo.pt
cp runs/lmo/train.json checkpoints/lmo.train.json
cp runs/lmo/loss.png checkpoints/lmo.loss.png
echo "wrote checkpoints/lmo.pt"
