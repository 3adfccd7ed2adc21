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
source scripts/stage9_look.sh        # LMO, DIS, BIN, LOOK, AUGMENT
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
  --lr 4e-4 "${AUGMENT[@]}" --checkpoint-every 200 --models "$LMO/models" --quiet
echo "wrote runs/lmo_s9/model.pt"
