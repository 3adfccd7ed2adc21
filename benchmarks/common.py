"""What the benchmarks share: where the LM-O data is, their common arguments and their JSON output.

Every benchmark runs from the repository root as ``python -m benchmarks.NAME`` (``--help`` lists its
options), prints a table and writes its JSON atomically; docs/benchmarks.md has each one's command,
today's table and what it shows.
"""
from __future__ import annotations

import json
import os
from pathlib import Path

from mirefine.eval.tables import LMO_NAMES as NAMES  # noqa: F401  (the benchmarks' object names)

REPO = Path(__file__).resolve().parent.parent
RESULTS = REPO / "benchmarks" / "results"


#: Stage 9's synthetic look (docs/networks.md, scripts/train_stage9.sh): stage 6's scenes with the
#: LM distractors, the benchvise as centre piece; ``mirefine synth`` flags (the distractor folder
#: and the background bank are added by the caller).
STAGE9_LOOK = ("--clutter 7 --distractors 2 --spp 32 --smooth-shading 4 --auto-exposure 0.7 1.0 --table-uv-scale 15 "
               "--marker-board 0.5 --clutter-spread 0.3 --centre-piece 2")
#: The augmentation of the fine-tuning stages 5, 6 and 9 (``mirefine train`` flags).
STAGE9_AUGMENT = "--blur-prob 0.5 --blur-sigma 0.5 1.5 --noise-std 0.02 --noise-prob 0.5 --gamma 0.3"


def default_lmo() -> Path:
    """``$MIREFINE_LMO`` or ``../shared/data/lmo`` beside the repository."""
    return Path(os.environ.get("MIREFINE_LMO", REPO.parent / "shared" / "data" / "lmo"))


def add_lmo_arguments(ap) -> None:
    """The arguments every real-LM-O benchmark takes: ``--lmo``, ``--checkpoint``, ``--objects``."""
    from mirefine.cli.options import CheckpointPaths

    ap.add_argument("--lmo", type=Path, default=default_lmo(), help="the LM-O folder (BOP format)")
    ap.add_argument("--checkpoint", required=True, type=Path, nargs="+", action=CheckpointPaths,
                    help="network model.pt (several: their ensemble, mirefine.nets.ensemble)")
    ap.add_argument("--objects", type=int, nargs="+", default=sorted(NAMES))


def add_cached_group_arguments(ap) -> None:
    """The arguments of the benchmarks that work on cached real predictions in view groups:
    ``--lmo``, ``--pred-cache``, ``--objects``, ``--views``, ``--seeds``."""
    ap.add_argument("--lmo", type=Path, default=default_lmo(), help="the LM-O folder (BOP format)")
    ap.add_argument("--pred-cache", type=Path, required=True, help="predictions kept by real_lmo --pred-cache")
    ap.add_argument("--objects", type=int, nargs="+", default=sorted(NAMES))
    ap.add_argument("--views", type=int, default=4)
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])


def add_group_detect_options(ap):
    """``--group-FIELD VALUE`` for every setting of the multi-view detection
    (:class:`mirefine.nets.group_detect.GroupDetectConfig`, e.g. ``--group-hypotheses 3``); build
    the config with the returned flags' ``build(args)``."""
    from mirefine.cli.options import ConfigFlags
    from mirefine.nets.group_detect import GroupDetectConfig

    flags = ConfigFlags(GroupDetectConfig)
    flags.add_all(ap, "--group-")
    return flags


def write_json(path: Path, doc: dict) -> Path:
    """Write a benchmark's JSON atomically (creating its folder)."""
    from mirefine.core.io import atomic_path

    with atomic_path(path) as tmp:
        tmp.write_text(json.dumps(doc, indent=1, default=str) + "\n")
    return path


def cached_predictions(pred_cache: Path, scene, obj_id: int) -> tuple[dict, dict]:
    """``(gts, preds)``: the object's ground truth per image and the predictions of those images kept
    by ``benchmarks.real_lmo --pred-cache`` (:class:`mirefine.data.predictions.Prediction` per im_id)."""
    from mirefine.core.errors import InputError
    from mirefine.data.predictions import prediction_path, read_prediction

    gts = scene.gt_of(obj_id)
    frames = [i for i in sorted(gts) if prediction_path(pred_cache, i, obj_id).is_file()]
    if not frames:
        raise InputError(f"{pred_cache}: no prediction of obj_id {obj_id}; run benchmarks.real_lmo --pred-cache")
    return gts, {i: read_prediction(prediction_path(pred_cache, i, obj_id), scene.image_size) for i in frames}
