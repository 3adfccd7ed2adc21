"""Refinement benchmark on the 8 LM-O meshes: success rate of PnP only and after refinement with
N = 1, 2, 4 views, median errors, time per refinement (a table like the paper's LineMOD table).

    python -m benchmarks.refine [--trials 10] [--objects 1 5 6 8 9 10 11 12] [--solver adam|gauss_newton]
        [--out benchmarks/results/refine.json]

Each trial is a seeded synthetic group of 4 views of one object (cameras 600-1000 mm away, LM-O's
intrinsics, truth rendered with the full mesh, predictions corrupted like a network's: noise,
smooth distortion, outlier blobs, occluders, eroded/dilated masks, and for the symmetric eggbox
and glue a random symmetric frame per view). The same predictions are refined as 4 groups of 1,
2 groups of 2 (random grouping) and 1 group of 4, so the N columns differ only in N. Success:
ADD < 10% of the diameter (ADD-S for the symmetric objects 10 and 11). The refiner renders the
mesh decimated to 1000 faces; its scenes are built once per object and reused across groups.
torch runs at 1 thread. Prints a table and writes JSON atomically.
"""
from __future__ import annotations

import argparse
import os
import resource
import time
from pathlib import Path

import numpy as np

from benchmarks.common import NAMES, RESULTS, default_lmo, write_json
from mirefine.core.environment import environment

SYMMETRIC = {10, 11}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--lmo", type=Path, default=default_lmo())
    ap.add_argument("--trials", type=int, default=10)
    ap.add_argument("--objects", type=int, nargs="+", default=sorted(NAMES))
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--solver", default="adam", choices=("adam", "gauss_newton"), help="RefineConfig.solver")
    ap.add_argument("--out", type=Path, default=RESULTS / "refine.json")
    args = ap.parse_args()

    import torch

    torch.set_num_threads(1)
    from mirefine.data.bop import BopModels
    from mirefine.eval.metrics import add, adi, rotation_error_deg, translation_error
    from mirefine.models.symmetry import symmetries_for
    from mirefine.refine.config import RefineConfig
    from mirefine.refine.grouping import group_views
    from mirefine.refine.refiner import MultiViewRefiner
    from mirefine.refine.types import views_from_arrays
    from mirefine.render import MitsubaRenderer
    from mirefine.synth.scenarios import CameraRig, Corruption, make_scenario

    models = BopModels(args.lmo / "models")
    rig = CameraRig(views=4, distance=(600.0, 1000.0))
    config = RefineConfig(solver=args.solver)
    per_object = {}
    t_all = time.perf_counter()
    for obj_id in args.objects:
        info = models.info[obj_id]
        model = models.load(obj_id)
        syms = symmetries_for(info, config.symmetry_steps)
        truth_renderer = MitsubaRenderer(model, rig.intrinsics.width, rig.intrinsics.height)
        refiner = MultiViewRefiner(model, config, symmetries=syms)
        err_fn = adi if obj_id in SYMMETRIC else add
        stats = {k: {"ok": 0, "n": 0, "re": [], "te": [], "add": []} for k in ("pnp", "dr1", "dr2", "dr4")}
        times = {1: [], 2: [], 4: []}
        for trial in range(args.trials):
            seed = args.seed + 1000 * obj_id + trial
            sc = make_scenario(model, rig, Corruption(), seed=seed, renderer=truth_renderer, symmetries=syms)
            views = views_from_arrays(sc.pred_nocs, sc.pred_mask, sc.cameras)
            results = {}
            for n in (1, 2, 4):
                poses = [None] * 4
                groups = group_views(sc.gt_poses, n, "random", seed) if n > 1 else [[i] for i in range(4)]
                for g in groups:
                    res = refiner.refine([views[i] for i in g])
                    if len(g) == n and (trial > 0 or args.trials == 1):   # steady state: trial 0 compiles
                        times[n].append(res.timings["total"])
                    for k, i in enumerate(g):
                        poses[i] = res.poses[k] if res.ok else None
                    if n == 1:
                        results.setdefault("pnp", [None] * 4)[g[0]] = res.initial_poses[0]
                results[f"dr{n}"] = poses
            for key, poses in results.items():
                for i, P in enumerate(poses):
                    gt = sc.gt_poses[i]
                    s = stats[key]
                    s["n"] += 1
                    if P is None:
                        s["add"].append(float("inf"))
                        continue
                    e = err_fn(P[:3, :3], P[:3, 3], gt[:3, :3], gt[:3, 3], model.vertices)
                    s["ok"] += e < 0.1 * model.diameter
                    s["add"].append(e / model.diameter)
                    # rotation error up to the object's symmetries (identity first)
                    s["re"].append(min(rotation_error_deg(P[:3, :3], gt[:3, :3] @ S[:3, :3])
                                       for S in (syms if syms is not None else [np.eye(4)])))
                    s["te"].append(translation_error(P[:3, 3], gt[:3, 3]))
        row = {k: {"success": v["ok"] / max(v["n"], 1), "n": v["n"],
                   "median_rot_deg": float(np.median(v["re"])) if v["re"] else None,
                   "median_trans_mm": float(np.median(v["te"])) if v["te"] else None,
                   "median_add_frac": float(np.median(v["add"])),
                   **{f"success_{p}pct": float(np.mean(np.array(v["add"]) < p / 100)) for p in (2, 5)}}
               for k, v in stats.items()}
        row["time_s_median"] = {str(n): float(np.median(t)) if t else None for n, t in times.items()}
        per_object[obj_id] = row
        print(f"obj {obj_id:>2} {NAMES[obj_id]:<12} PnP {100 * row['pnp']['success']:5.1f}  DR1 {100 * row['dr1']['success']:5.1f}  "
              f"DR2 {100 * row['dr2']['success']:5.1f}  DR4 {100 * row['dr4']['success']:5.1f}  "
              f"DR4@5% {100 * row['dr4']['success_5pct']:5.1f}  DR4@2% {100 * row['dr4']['success_2pct']:5.1f}  "
              f"median ADD {100 * row['dr4']['median_add_frac']:.2f}%  4-view {row['time_s_median']['4']:.2f} s", flush=True)

    keys = ("pnp", "dr1", "dr2", "dr4")
    mean = {k: float(np.mean([per_object[o][k]["success"] for o in per_object])) for k in keys}
    t4 = [per_object[o]["time_s_median"]["4"] for o in per_object]
    print(f"\nmirefine refinement benchmark: LM-O meshes, {args.trials} trials x 4 views per object, "
          f"torch threads 1, {os.cpu_count()} cores; success = ADD(-S) < 10% of the diameter (%)")
    header = f"{'object':<16}|{'PnP':>7} |{'DR1':>7} |{'DR2':>7} |{'DR4':>7} | {'med. rot PnP/DR4':>17} | {'med. trans PnP/DR4':>19} | {'s/4-view':>8}"
    print(header)
    print("-" * len(header))
    for o, r in per_object.items():
        print(f"{o:>2} {NAMES[o]:<13}|{100 * r['pnp']['success']:>7.1f} |{100 * r['dr1']['success']:>7.1f} |"
              f"{100 * r['dr2']['success']:>7.1f} |{100 * r['dr4']['success']:>7.1f} | "
              f"{r['pnp']['median_rot_deg']:>7.2f} / {r['dr4']['median_rot_deg']:>5.2f} deg | "
              f"{r['pnp']['median_trans_mm']:>7.1f} / {r['dr4']['median_trans_mm']:>5.1f} mm | {r['time_s_median']['4']:>8.2f}")
    print(f"{'mean':<16}|{100 * mean['pnp']:>7.1f} |{100 * mean['dr1']:>7.1f} |{100 * mean['dr2']:>7.1f} |{100 * mean['dr4']:>7.1f} |")
    med_add = {k: float(np.mean([per_object[o][k]["median_add_frac"] for o in per_object])) for k in keys}
    print(f"solver {config.solver}: mean over objects of the median ADD(-S), % of the diameter: "
          + ", ".join(f"{k} {100 * v:.2f}" for k, v in med_add.items()))
    checks = {
        "refinement beats PnP for every N": all(mean[f"dr{n}"] > mean["pnp"] for n in (1, 2, 4)),
        "DR4 >= DR2 >= DR1 and DR4 > DR1": mean["dr4"] >= mean["dr2"] >= mean["dr1"] and mean["dr4"] > mean["dr1"],
        "4-view 50-iteration refinement <= 1.5 s (median over objects)": float(np.median(t4)) <= 1.5,
    }
    for name, ok in checks.items():
        print(f"target: {name}: {'met' if ok else 'MISSED'}")
    print(f"median 4-view refinement time {np.median(t4):.2f} s (max over objects {np.max(t4):.2f} s); "
          f"peak RSS {resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024:.0f} MB; total {time.perf_counter() - t_all:.0f} s")
    doc = {"benchmark": "refine", "trials": args.trials, "objects": per_object, "mean_success": mean, "targets": checks,
           "mean_median_add_frac": med_add,
           "config": {k: getattr(config, k) for k in ("solver", "iterations", "lr_rotation", "lr_translation",
                                                       "render_size", "faces", "reference_scale")},
           "rig": {"distance_mm": rig.distance, "spread_deg": rig.spread_deg}, "environment": environment()}
    print(f"wrote {write_json(args.out, doc)}")


if __name__ == "__main__":
    main()
