# Sourced by scripts/train_stage9.sh and scripts/train_groups.sh: the LM-O folder, the LM distractors,
# stage 9's look of `mirefine synth` (LOOK) and its augmentation of `mirefine train` (AUGMENT), as
# benchmarks/common.py's STAGE9_LOOK and STAGE9_AUGMENT (which scripts/gpu_train.py and
# benchmarks/data_scaling.py use); fetches the background bank when it is missing.
LMO=${MIREFINE_LMO:-../shared/data/lmo}
DIS=${MIREFINE_LM_DISTRACTORS:-../shared/data/lm_distractors/models}
BIN=.venv/bin/mirefine
[ -f data/backgrounds.npz ] || bash scripts/get_backgrounds.sh data/backgrounds.npz
LOOK=(--clutter 7 --distractors 2 --spp 32 --smooth-shading 4 --auto-exposure 0.7 1.0 --table-uv-scale 15
      --marker-board 0.5 --clutter-spread 0.3 --distractor-models "$DIS" --centre-piece 2 --backgrounds data/backgrounds.npz)
AUGMENT=(--blur-prob 0.5 --blur-sigma 0.5 1.5 --noise-std 0.02 --noise-prob 0.5 --gamma 0.3)
