#!/usr/bin/env bash
# Issue 50, item 2: the object-look augmentation and the hard negatives, each measured against a
# control on the synthetic validation before any training at scale (docs/networks.md, "The look
# of real objects").
#
#   bash scripts/look_variants.sh [STEPS=250]
#
# Each variant fine-tunes the bundled checkpoint's member for the ape, the can and the driller
# (checkpoints/lmo_groups.pt) for STEPS steps (batch 16, lr 4e-4, stage 9's augmentation) on the
# same 300 crops per object of stage 9's look (seed 8, the first shards the bundled member trained
# on): v0 control; v1 + the object look; v2 + hard negatives (9% of the batches: the driller's
# with the ape in its place, the can's with the ape or the cat); v3 both. Then scores each, and the
# bundled checkpoint, on the front/back set, on detect_synth and on the real frames' ground-truth
# crops (a report, not a choice). Measured on the 2-core development machine: 300 crops in 5 min
# per process, 2.4-3.4 s per training step with a second job on the cores (250 steps: 10-14 min).
set -euo pipefail
STEPS=${1:-250}
source scripts/stage9_look.sh        # LMO, DIS, BIN, LOOK, AUGMENT
PY=.venv/bin/python
for o in 1 5 8; do
  $BIN synth --models "$LMO/models" --obj-id $o --count 300 "${LOOK[@]}" --seed 8 -o data/groups/synth/obj$o --quiet
done
for o in 5 8; do          # the front/back set: 150 held-out crops (the first 50 are domain_gap's)
  $BIN synth --models "$LMO/models" --obj-id $o --count 150 "${LOOK[@]}" --seed 1008 -o data/groups/val/obj$o --quiet
done
$BIN synth --models "$LMO/models" --obj-id 1 --count 50 "${LOOK[@]}" --seed 1008 -o data/groups/val/obj1 --quiet
$BIN synth --models "$LMO/models" --obj-id 8 --count 100 "${LOOK[@]}" --negatives 1 --negative-objects 1 --seed 9 \
  -o data/groups/neg/obj8 --quiet
$BIN synth --models "$LMO/models" --obj-id 5 --count 100 "${LOOK[@]}" --negatives 1 --negative-objects 1 6 --seed 9 \
  -o data/groups/neg/obj5 --quiet
POS=(data/groups/synth/obj1 data/groups/synth/obj5 data/groups/synth/obj8)
NEG=(data/groups/neg/obj8 data/groups/neg/obj5)
LOOKAUG=(--object-hue 25 --object-saturation 1.0 --object-gain 0.25 --object-blur-prob 0.5 --object-highlights 2
         --object-patches 2)
common=(--init checkpoints/lmo_groups.pt --steps "$STEPS" --batch-size 16 --lr 4e-4 "${AUGMENT[@]}" --checkpoint-every 250
        --models "$LMO/models" --quiet)
RUNS=runs/look_variants_$STEPS
$BIN train --data "${POS[@]}" -o $RUNS/v0_control "${common[@]}"
$BIN train --data "${POS[@]}" "${LOOKAUG[@]}" -o $RUNS/v1_look "${common[@]}"
$BIN train --data "${POS[@]}" "${NEG[@]}" --weights 1 1 1 0.15 0.15 -o $RUNS/v2_negatives "${common[@]}"
$BIN train --data "${POS[@]}" "${NEG[@]}" --weights 1 1 1 0.15 0.15 "${LOOKAUG[@]}" -o $RUNS/v3_look_negatives "${common[@]}"
score() {  # NAME CHECKPOINT
  $PY -m benchmarks.front_back --checkpoint "$2" --val data/groups/val/obj1 data/groups/val/obj5 data/groups/val/obj8 \
    --limit 150 --out $RUNS/front_back_$1.json
  $PY -m benchmarks.detect_synth --checkpoint "$2" --objects 1 5 8 --scales 1 0.7 --cache data/detect_synth \
    --out $RUNS/detect_synth_$1.json
  $PY -m benchmarks.domain_gap --checkpoint "$2" --objects 1 5 8 --out $RUNS/domain_gap_$1.json
}
score bundled checkpoints/lmo_groups.pt
for v in v0_control v1_look v2_negatives v3_look_negatives; do score $v $RUNS/$v/model.pt; done
