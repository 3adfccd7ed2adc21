#!/usr/bin/env bash
# Reproduces the bundled checkpoint checkpoints/lmo.pt: background bank, synthetic crops for the
# 8 LM-O objects (two processes), training on the CPU (or a CUDA GPU when present).
#
#   bash scripts/train_lmo.sh [COUNT_PER_OBJECT=1000] [STEPS=2800] [EXTEND_TO=6000]
#
# Training runs in five stages, as the bundled checkpoint was made (numbered as in checkpoints/README.md and docs/networks.md):
#   1. STEPS steps from the ImageNet encoder (runs/lmo);
#   2. the same run resumed and extended to EXTEND_TO steps (its cosine schedule re-stretched to
#      the new length, so the learning rate steps back up once; EXTEND_TO=0 skips it);
#   3. 1,000 steps of fine-tuning with blur on 90% of the crops (sigma 0.7-2 px) at lr 3e-4
#      (runs/lmo_blur): the path-traced crops' speckle is a cue camera images lack
#      (python -m benchmarks.domain_gap measures it);
#   5. new data closer to the camera's look (600 crops per object, seed 2: 48 spp, smoothed shading,
#      auto-exposure, finer table photographs) and 2,000 steps of fine-tuning on it from stage 3 at
#      lr 5e-4, half the crops clean (runs/lmo_s5). (Stage 4 was an experiment, not shipped.)
#   6. new data closer to the capture setup (seed 6: ArUco marker-board tables on half the layouts,
#      all 7 other objects packed around the target; 500 crops of each of the can, driller, eggbox
#      and glue, 150 of the others) and 1,000 steps of fine-tuning from stage 5 at lr 4e-4 on it
#      mixed with the stage-5 data, the symmetry-aware NOCS loss on (runs/lmo_s6).
# Measured on the 2-core development machine: 24 + 33.5 + 25 min of data, 55 + 56 + 17 + 56 + 29 min
# of training.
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
synth5() {
  for o in "$@"; do
    $BIN synth --models "$LMO/models" --obj-id "$o" --count 600 --clutter 4 --distractors 4 --spp 48 \
      --smooth-shading 4 --auto-exposure 0.7 1.0 --table-uv-scale 15 \
      --backgrounds data/backgrounds.npz --seed 2 -o "data/synth5/obj$o" --quiet
  done
}
synth5 1 5 8 10 & A=$!
synth5 6 9 11 12 & B=$!
wait $A $B
$BIN train --data data/synth/obj{1,5,6,8,9,10,11,12} -o runs/lmo --steps "$STEPS" --checkpoint-every 400 --no-symmetry-aware --quiet
if [ "$EXTEND_TO" -gt "$STEPS" ]; then
  $BIN train --data data/synth/obj{1,5,6,8,9,10,11,12} -o runs/lmo --steps "$EXTEND_TO" --checkpoint-every 400 --no-symmetry-aware --quiet
fi
$BIN train --data data/synth/obj{1,5,6,8,9,10,11,12} --init runs/lmo/model.pt -o runs/lmo_blur --steps 1000 \
  --lr 3e-4 --blur-prob 0.9 --blur-sigma 0.7 2.0 --checkpoint-every 250 --no-symmetry-aware --quiet
$BIN train --data data/synth5/obj{1,5,6,8,9,10,11,12} --init runs/lmo_blur/model.pt -o runs/lmo_s5 --steps 2000 \
  --lr 5e-4 --blur-prob 0.5 --blur-sigma 0.5 1.5 --noise-std 0.02 --noise-prob 0.5 --gamma 0.3 \
  --checkpoint-every 250 --no-symmetry-aware --quiet
synth6() {
  for spec in "$@"; do
    $BIN synth --models "$LMO/models" --obj-id "${spec%:*}" --count "${spec#*:}" --clutter 7 --distractors 4 --spp 48 \
      --smooth-shading 4 --auto-exposure 0.7 1.0 --table-uv-scale 15 --marker-board 0.5 --clutter-spread 0.3 \
      --backgrounds data/backgrounds.npz --seed 6 -o "data/synth6/obj${spec%:*}" --quiet
  done
}
synth6 8:500 5:500 1:150 6:150 & A=$!
synth6 10:500 11:500 9:150 12:150 & B=$!
wait $A $B
# the new look weighs 1.5 per weak object (60% of the batches), 0.5 per other folder
$BIN train --data data/synth6/obj{5,8,10,11,1,6,9,12} data/synth5/obj{1,5,6,8,9,10,11,12} \
  --weights 1.5 1.5 1.5 1.5 0.5 0.5 0.5 0.5 0.5 0.5 0.5 0.5 0.5 0.5 0.5 0.5 \
  --init runs/lmo_s5/model.pt -o runs/lmo_s6 --steps 1000 --lr 4e-4 --blur-prob 0.5 --blur-sigma 0.5 1.5 \
  --noise-std 0.02 --noise-prob 0.5 --gamma 0.3 --checkpoint-every 250 --models "$LMO/models" --quiet
mkdir -p checkpoints
cp runs/lmo_s6/model.pt checkpoints/lmo.pt
cp runs/lmo_s6/train.json checkpoints/lmo.train.json
cp runs/lmo_s6/loss.png checkpoints/lmo.loss.png
echo "wrote checkpoints/lmo.pt"
