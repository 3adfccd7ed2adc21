"""Refinement on the real LM-O frames (scene 2, 50 images) with network-like predictions made
from the ground truth: the paper's Occlusion protocol without a network.

    python -m benchmarks.refine_lmo [--objects 1 5 6 8 9 10 11 12] [--out benchmarks/results/refine_lmo.json]

For every object: the visible NOCS and mask of each frame are rendered from its ground truth
with the occlusions between the scene's modelled objects (``mirefine render-gt``), then
corrupted as in the synthetic benchmark (noise, smooth distortion, outlier blobs, mask errors,
a symmetric frame per view for the eggbox and glue; no extra occluder: the real ones are
there). Relative camera transforms come from the object's own ground truth (the paper's
protocol). Reported: ADD(-S) < 10% success of PnP only and after refinement with 1, 2 and 4
views (random groups; closest and furthest too for 4), through the same code path as
``mirefine refine``. This measures the refiner on real poses, real camera motion and real
occlusions; it says nothing about a network's real-image predictions (issue 6's job).
"""
from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np

from benchmarks.common import NAMES, RESULTS, default_lmo, write_json
from mirefine.eval.metrics import add, adi, success_rate
from mirefine.pipelines.real_frames import pnp_poses

RUNS = [("DR1", 1, "random"), ("DR2", 2, "random"), ("DR4", 4, "random"), ("DR4c", 4, "closest"), ("DR4f", 4, "furthest")]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--lmo", type=Path, default=default_lmo())
    ap.add_argument("--objects", type=int, nargs="+", default=sorted(NAMES))
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--solver", default="adam", choices=("adam", "gauss_newton"), help="RefineConfig.solver")
    ap.add_argument("--out", type=Path, default=RESULTS / "refine_lmo.json")
    args = ap.parse_args()

    import torch

    torch.set_num_threads(1)
    from mirefine.data.bop import BopModels, BopScene
    from mirefine.models.symmetry import symmetries_for
    from mirefine.pipelines.refine_scene import SceneRunConfig, refine_scene
    from mirefine.refine.config import RefineConfig
    from mirefine.refine.refiner import MultiViewRefiner
    from mirefine.synth.corrupted_gt import corrupted_gt_predictions
    from mirefine.synth.scenarios import Corruption

    models = BopModels(args.lmo / "models")
    scene = BopScene(args.lmo / "test" / "000002")
    corruption = Corruption(occlusion=0.0)
    config = RefineConfig(solver=args.solver)
    table = {}
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory() as tmp:
        gt_dir, pred_dir = Path(tmp) / "gt", Path(tmp) / "pred"
        corrupted_gt_predictions(models, scene, gt_dir, pred_dir, corruption, seed=args.seed)
        for obj_id in args.objects:
            info = models.info[obj_id]
            model = models.load(obj_id)
            gts = scene.gt_of(obj_id)
            refiner = MultiViewRefiner(model, config, symmetries=symmetries_for(info, config.symmetry_steps))

            def success(poses: dict) -> float:
                return success_rate(poses, gts, model, info.is_symmetric)

            def median_add(poses: dict) -> float:
                f = adi if info.is_symmetric else add
                errs = [f(poses[i][:3, :3], poses[i][:3, 3], g.model_to_camera[:3, :3], g.model_to_camera[:3, 3],
                          model.vertices) / model.diameter if i in poses else np.inf for i, g in gts.items()]
                return 100.0 * float(np.median(errs))

            pnp = pnp_poses(scene, pred_dir, obj_id, gts, model, config.pnp)
            row = {"frames": len(gts), "PnP": success(pnp)}
            times = {}
            for name, n, strategy in RUNS:
                est, reports = refine_scene(models, scene, obj_id, SceneRunConfig(n, strategy, args.seed, "gt"),
                                            config=config, pred_dir=pred_dir, refiner=refiner,
                                            log=lambda m: None)
                row[name] = success({e.im_id: e.model_to_camera for e in est})
                row[f"{name}_median_add_pct"] = median_add({e.im_id: e.model_to_camera for e in est})
                times[name] = float(np.median([r.time_s for r in reports]))
            row["time_s_median"] = times
            table[obj_id] = row
            print(f"obj {obj_id:>2} {NAMES[obj_id]:<12} " + "  ".join(f"{k} {row[k]:5.1f}" for k in ["PnP"] + [r[0] for r in RUNS]),
                  flush=True)
    keys = ["PnP"] + [r[0] for r in RUNS]
    mean = {k: float(np.mean([table[o][k] for o in table])) for k in keys}
    print("\nLM-O scene 2, 50 real frames, predictions = rendered ground truth (real occlusions) + synthetic corruption;"
          "\nrelative poses from each object's ground truth. ADD(-S) < 10% of the diameter, %:")
    print(f"{'object':<16}" + "".join(f"{k:>7}" for k in keys))
    for o, r in table.items():
        print(f"{o:>2} {NAMES[o]:<13}" + "".join(f"{r[k]:>7.1f}" for k in keys))
    print(f"{'mean':<16}" + "".join(f"{mean[k]:>7.1f}" for k in keys))
    med = {r[0]: float(np.mean([table[o][f"{r[0]}_median_add_pct"] for o in table])) for r in RUNS}
    print(f"solver {config.solver}: mean over objects of the median ADD(-S), % of the diameter: "
          + ", ".join(f"{k} {v:.2f}" for k, v in med.items()))
    print(f"total {time.perf_counter() - t0:.0f} s")
    doc = {"benchmark": "refine_lmo", "objects": table, "mean": mean, "mean_median_add_pct": med, "seed": args.seed,
           "solver": config.solver,
           "runs": [{"name": a, "views": b, "strategy": c} for a, b, c in RUNS]}
    print(f"wrote {write_json(args.out, doc)}")


if __name__ == "__main__":
    main()
