"""Real-image evaluation of a trained network on the 50 LM-O frames: detection recall, mask IoU,
NOCS error, and ADD(-S) success of PnP only and DR1 / DR2 / DR4 (the paper's Occlusion table).

    python -m benchmarks.real_lmo --checkpoint checkpoints/lmo.pt [--objects ...] [--seeds 0 1 2] [--pred-cache DIR]
        [--loss nocs|nocs+image|auto] [--image-weight W] [--no-keep-better] [--no-image-overrule]
        [--solver adam|gauss_newton] [--set FIELD=VALUE ...]

Predictions come from the network alone (``mirefine predict``: no ground truth read); the ground
truth scores them and, as in the paper, gives the relative camera transforms of the groups
(:mod:`mirefine.pipelines.real_frames`). Success counts every annotated instance (a missed
detection is a failure); the paper's detected-only figure (box IoU >= 0.5) is reported beside it.
"""
from __future__ import annotations

import argparse
import time
from dataclasses import asdict
from pathlib import Path

from benchmarks.common import (
    RESULTS,
    add_group_detect_options,
    add_lmo_arguments,
    write_json,
)
from mirefine.core.environment import environment
from mirefine.eval.tables import LMO_NAMES, PAPER_LMO, PAPER_LMO_OBJECTS, RUNS, mean_row
from mirefine.nets.checkpoint import checkpoint_label


def print_table(table: dict, title: str) -> None:
    print(f"\n{title}")
    cols = ["recall", "mask_iou", "PnP", "DR1", "DR2", "DR4_start", "DR4", "DR4_closest", "DR4_furthest", "DR4_detected"]
    print(f"{'object':<14}" + "".join(f"{c:>14}" for c in cols))
    for o, r in table.items():
        print(f"{LMO_NAMES.get(o, o):<14}" + "".join(f"{r.get(c, float('nan')):>14.2f}" for c in cols))
    m = mean_row(table)
    print(f"{'mean':<14}" + "".join(f"{m.get(c, float('nan')):>14.2f}" for c in cols))
    print(f"{'paper':<14}" + "".join(f"{PAPER_LMO.get(c, float('nan')):>14.1f}" for c in cols))
    for key in [k for k in ("DR4_start", "DR4") if all(f"{k}_error_bins" in r for r in table.values())]:
        print(f"\n{key}: % of the instances by ADD(-S) in diameters (a missing estimate counts as >= 0.5)")
        print(f"{'object':<14}" + "".join(f"{c:>10}" for c in ("< 0.1", "0.1-0.2", "0.2-0.5", ">= 0.5")))
        for o, r in table.items():
            print(f"{LMO_NAMES.get(o, o):<14}" + "".join(f"{b:>10.1f}" for b in r[f"{key}_error_bins"]))


def main() -> None:
    from mirefine.cli.nets import add_predict_options

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_lmo_arguments(ap)
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    add_predict_options(ap)
    ap.add_argument("--pred-cache", type=Path, default=None,
                    help="keep the predictions in this folder and reuse them on a later run with the same settings")
    ap.add_argument("--no-joint-init", action="store_true",
                    help="start only from the views' own PnP poses (the paper's initialization)")
    ap.add_argument("--runs", nargs="+", default=None, choices=RUNS,
                    help="run only these columns (and their _detected twins; default all)")
    ap.add_argument("--no-group-detect", action="store_true",
                    help="no multi-view detection vote (each view keeps only its own detector's candidates)")
    group_flags = add_group_detect_options(ap)
    ap.add_argument("--loss", default="nocs", choices=("nocs", "nocs+image", "auto"),
                    help="the refinement's loss (RefineConfig.loss; the frames' photographs feed the image terms)")
    ap.add_argument("--image-weight", type=float, default=None,
                    help="RefineConfig.image_weight for nocs+image (default: RefineConfig's)")
    ap.add_argument("--no-keep-better", action="store_true",
                    help="RefineConfig.keep_better off (the safeguard that returns the start where the predictions agree "
                         "with it better)")
    ap.add_argument("--no-image-overrule", action="store_true",
                    help="ImageTermsConfig.overrule off for nocs+image (the safeguard's verdict stands even where the "
                         "photographs fit the refined pose better)")
    ap.add_argument("--solver", default=None, choices=("adam", "gauss_newton"),
                    help="the descent's solver (RefineConfig.solver; default: RefineConfig's)")
    ap.add_argument("--set", action="append", metavar="FIELD=VALUE",
                    help="a RefineConfig or ImageTermsConfig field, as benchmarks.image_synth's --set (repeatable)")
    ap.add_argument("--out", type=Path, default=RESULTS / "real_lmo.json")
    args = ap.parse_args()

    import torch

    torch.set_num_threads(1)
    from mirefine.data.bop import BopModels, BopScene
    from mirefine.pipelines.real_frames import evaluate_real_frames
    from mirefine.refine.config import ImageTermsConfig, RefineConfig

    from mirefine.cli.predict_settings import predict_config as resolved_predict_config

    predict_config = resolved_predict_config(args)
    group_config = group_flags.build(args)
    models = BopModels(args.lmo / "models")
    scene = BopScene(args.lmo / "test" / "000002")
    t0 = time.perf_counter()
    weight = {} if args.image_weight is None else {"image_weight": args.image_weight}
    if args.solver is not None:
        weight["solver"] = args.solver
    from benchmarks.image_synth import parse_settings

    top, image = parse_settings(args.set)
    refine_config = RefineConfig(**{"joint_init": not args.no_joint_init, "loss": args.loss, **weight,
                                    "keep_better": not args.no_keep_better, **top},
                                 image=ImageTermsConfig(**{"overrule": not args.no_image_overrule, **image}))
    table = evaluate_real_frames(models, scene, args.checkpoint, args.objects, args.seeds, predict_config=predict_config,
                                 refine_config=refine_config, pred_cache=args.pred_cache,
                                 group_detect=not args.no_group_detect, runs=args.runs, group_config=group_config)
    print_table(table, f"real LM-O frames, network {checkpoint_label(args.checkpoint)} (ADD(-S) success %, all instances)")
    doc = {"benchmark": "real_lmo", "checkpoint": checkpoint_label(args.checkpoint), "objects": table, "mean": mean_row(table),
           "paper": PAPER_LMO, "paper_objects": PAPER_LMO_OBJECTS, "seeds": args.seeds,
           "predict_config": asdict(predict_config), "joint_init": refine_config.joint_init,
           "loss": refine_config.loss, "image_weight": refine_config.image_weight, "solver": refine_config.solver,
           "keep_better": refine_config.keep_better, "image_config": asdict(refine_config.image),
           "joint_pnp_config": asdict(refine_config.joint_pnp),
           "group_detect": not args.no_group_detect, "group_detect_config": asdict(group_config),
           "settings": args.set or [], "iterations": refine_config.iterations,
           "runs": args.runs or list(RUNS), "seconds": time.perf_counter() - t0, "environment": environment()}
    print(f"wrote {write_json(args.out, doc)}")


if __name__ == "__main__":
    main()
