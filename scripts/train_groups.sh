#!/usr/bin/env bash
# Stage 10 (docs/networks.md, "Networks for groups of objects"): one network per group of LM-O
# objects, each fine-tuned from checkpoints/lmo.pt on stage 9's look, combined into one routed
# checkpoint (`mirefine route`) that sends each object to its group's network.
#
#   bash scripts/train_groups.sh [COUNT_PER_OBJECT=600]
#
# Groups: {ape, can, driller}, {cat, duck, holepuncher}, {eggbox, glue}. Each group trains for
# 0.5 steps per crop (batch 16, lr 4e-4, stage 9's augmentation), as benchmarks/data_scaling.py's
# 2x network did. Crops depend only on (seed, object, shard), so stage 9's shards
# (data/synth9/objN, the first 300 crops at seed 8) may be hard-linked into data/groups/synth/objN
# beforehand; every step resumes or is skipped when its output is there. Writes
# runs/groups/lmo_groups.pt. Measured on the 2-core development machine: about 80 s per 50 crops
# per process (two side by side), 1.4-2.0 s per training step.
set -euo pipefail
COUNT=${1:-600}
source scripts/stage9_look.sh        # LMO, DIS, BIN, LOOK, AUGMENT
render() {
  for o in "$@"; do
    $BIN synth --models "$LMO/models" --obj-id "$o" --count "$COUNT" "${LOOK[@]}" --seed 8 -o "data/groups/synth/obj$o" --quiet
    # held-out crops for the synthetic validation (python -m benchmarks.domain_gap --synth-val ...)
    $BIN synth --models "$LMO/models" --obj-id "$o" --count 50 "${LOOK[@]}" --seed 1008 -o "data/groups/val/obj$o" --quiet
  done
}
render 1 5 8 10 & A=$!
render 6 9 11 12 & B=$!
wait $A $B
group() {                     # group NAME OBJ...: one network for these objects
  local name=$1; shift
  local folders=() o
  for o in "$@"; do folders+=("data/groups/synth/obj$o"); done
  $BIN train --data "${folders[@]}" --init checkpoints/lmo.pt -o "runs/groups/$name" --steps $((COUNT * $# / 2)) \
    --batch-size 16 --lr 4e-4 "${AUGMENT[@]}" --checkpoint-every 250 --models "$LMO/models" --quiet
}
group ape_can_driller 1 5 8
group cat_duck_holepuncher 6 9 12
group eggbox_glue 10 11
# each network keeps lmo.pt's 8 object embeddings: --serves names the objects it answers for
$BIN route runs/groups/{ape_can_driller,cat_duck_holepuncher,eggbox_glue}/model.pt --serves 1,5,8 6,9,12 10,11 \
  -o runs/groups/routed.pt --overwrite
# the detection scales chosen on synthetic scenes at LM-O's pixel sizes (docs/networks.md), recorded in it
$BIN checkpoint-settings runs/groups/routed.pt --object-detect-scales 5=0.7 8=0.7 -o runs/groups/lmo_groups.pt \
  --overwrite
