"""The paper's relative-pose noise table on the real LM-O frames: ADD(-S) success with noisy
relative camera transforms, 2 and 4 views, beside the paper's figures.

    python -m benchmarks.noise [--objects 1 5 6 8 9 10 11 12] [--seed 0] [--out benchmarks/results/noise.json]

Predictions are the frames' ground truth with synthetic errors (as ``benchmarks.refine_lmo``: the
visible NOCS and masks rendered with the real occlusions, corrupted like a network's), so the table
measures the refiner, not a network. The relative transforms of a group come from the object's
ground truth (the paper's protocol) and are then perturbed as the paper's noise experiment does
(:mod:`mirefine.refine.noise`): translation noise with sigma = (1/3) x 5, 10, 15% of the diameter,
or rotation noise of 5, 7.5, 10 degrees (std per axis) about the object's centre, every view but the
reference perturbed. Each image is scored with its own refined pose (the reference's pose carried
through the noisy transforms), as in the paper. Random groups of the grouping seed; the paper's
numbers are Linemod's (its LM-O objects), ours are the 50 LM-O frames of scene 2.
"""
from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np

from benchmarks.common import NAMES, RESULTS, default_lmo, write_json
from mirefine.core.environment import environment
from mirefine.eval.metrics import success_rate
from mirefine.eval.tables import NOISE_ROT, NOISE_TRANS, PAPER_NOISE


def columns():
    """``(name, kind, level)`` of the table's columns: no noise, then translation and rotation."""
    return [("none", "none", 0.0)] + [(f"trans {100 * x:g}%", "trans", x) for x in NOISE_TRANS] + \
        [(f"rot {x:g} deg", "rot", x) for x in NOISE_ROT]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--lmo", type=Path, default=default_lmo())
    ap.add_argument("--objects", type=int, nargs="+", default=sorted(NAMES))
    ap.add_argument("--views", type=int, nargs="+", default=[2, 4])
    ap.add_argument("--seed", type=int, default=0, help="seeds the corruption, the grouping and the noise")
    ap.add_argument("--out", type=Path, default=RESULTS / "noise.json")
    args = ap.parse_args()

    import torch

    torch.set_num_threads(1)
    from mirefine.data.bop import BopModels, BopScene
    from mirefine.models.symmetry import symmetries_for
    from mirefine.pipelines.refine_scene import SceneRunConfig, refine_scene
    from mirefine.refine import MultiViewRefiner, RefineConfig
    from mirefine.synth.corrupted_gt import corrupted_gt_predictions

    models = BopModels(args.lmo / "models")
    scene = BopScene(args.lmo / "test" / "000002")
    config = RefineConfig()
    table, t0 = {}, time.perf_counter()
    with tempfile.TemporaryDirectory() as tmp:
        pred_dir = Path(tmp) / "pred"
        corrupted_gt_predictions(models, scene, Path(tmp) / "gt", pred_dir, seed=args.seed)
        for obj_id in args.objects:
            info, model = models.info[obj_id], models.load(obj_id)
            gts = scene.gt_of(obj_id)
            refiner = MultiViewRefiner(model, config, symmetries=symmetries_for(info, config.symmetry_steps))
            row = {}
            for views in args.views:
                for name, kind, level in columns():
                    run = SceneRunConfig(views, "random", args.seed, "gt", rel_noise_rot=level if kind == "rot" else 0.0,
                                         rel_noise_trans=level if kind == "trans" else 0.0)
                    est, _ = refine_scene(models, scene, obj_id, run, config=config, pred_dir=pred_dir, refiner=refiner,
                                          log=lambda m: None)
                    row[f"{views} views, {name}"] = success_rate({e.im_id: e.model_to_camera for e in est}, gts, model,
                                                                 info.is_symmetric)
            table[obj_id] = row
            print(f"obj {obj_id:>2} {NAMES[obj_id]:<12} " + "  ".join(f"{k} {v:5.1f}" for k, v in row.items()), flush=True)
    keys = list(next(iter(table.values())))
    mean = {k: float(np.mean([r[k] for r in table.values()])) for k in keys}
    paper = {}
    for views in args.views:
        if views in (2, 4):
            for kind, levels, names in (("trans", NOISE_TRANS, [c[0] for c in columns() if c[1] == "trans"]),
                                        ("rot", NOISE_ROT, [c[0] for c in columns() if c[1] == "rot"])):
                for k, name in enumerate(names):
                    paper[f"{views} views, {name}"] = float(np.mean([PAPER_NOISE[o][views][kind][k] for o in table]))
    print("\nrelative-pose noise, LM-O scene 2 (true NOCS + synthetic errors), ADD(-S) success %; "
          "paper: Linemod, the same objects")
    print(f"{'column':<26}{'ours':>8}{'paper':>8}")
    for k in keys:
        print(f"{k:<26}{mean[k]:>8.1f}" + (f"{paper[k]:>8.1f}" if k in paper else f"{'':>8}"))
    print(f"total {time.perf_counter() - t0:.0f} s")
    doc = {"benchmark": "noise", "objects": table, "mean": mean, "paper_mean_same_objects": paper,
           "paper": {str(o): PAPER_NOISE[o] for o in table}, "seed": args.seed, "views": args.views,
           "seconds": time.perf_counter() - t0, "environment": environment()}
    print(f"wrote {write_json(args.out, doc)}")


if __name__ == "__main__":
    main()
