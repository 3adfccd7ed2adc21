"""Mitsuba vs the PyTorch soft-rasterizer baseline on the same refinement problems.

    python -m benchmarks.compare_backends [--trials 3] [--objects ...] [--out benchmarks/results/compare_backends.json]

The synthetic groups of benchmarks/refine.py (the LM-O meshes, seeded corruption, 4 views per
trial refined as 4 x 1, 2 x 2 and 1 x 4), refined with each backend through the same loss,
initialization and optimizer. Each backend runs in its own process (so its peak RSS is its
own), one after the other. Reported per backend and N: success (ADD(-S) < 10% of the
diameter), median rotation / translation errors, ms per iteration, s per refinement, peak RSS;
and the measured ratio of time per iteration. Prints a table, writes JSON and a plot PNG.
"""
from __future__ import annotations

import argparse
import json
import resource
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from benchmarks.common import RESULTS, default_lmo, write_json

OBJECTS = [1, 5, 6, 8, 9, 10, 11, 12]


def worker(backend: str, trials: int, objects, lmo: Path) -> dict:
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

    models = BopModels(lmo / "models")
    rig = CameraRig(views=4, distance=(600.0, 1000.0))
    config = RefineConfig(backend=backend)
    stats = {n: {"ok": 0, "n": 0, "re": [], "te": [], "ms_per_iter": [], "s_per_refine": []} for n in (1, 2, 4)}
    for obj_id in objects:
        info = models.info[obj_id]
        model = models.load(obj_id)
        syms = symmetries_for(info, config.symmetry_steps)
        truth = MitsubaRenderer(model, rig.intrinsics.width, rig.intrinsics.height)
        refiner = MultiViewRefiner(model, config, symmetries=syms)
        err_fn = adi if info.is_symmetric else add
        for trial in range(trials):
            seed = 1000 * obj_id + trial
            sc = make_scenario(model, rig, Corruption(), seed=seed, renderer=truth, symmetries=syms)
            views = views_from_arrays(sc.pred_nocs, sc.pred_mask, sc.cameras)
            for n in (1, 2, 4):
                groups = group_views(sc.gt_poses, n, "random", seed) if n > 1 else [[i] for i in range(4)]
                for g in groups:
                    res = refiner.refine([views[i] for i in g])
                    s = stats[n]
                    if trial > 0 or obj_id != objects[0]:               # steady state only
                        s["s_per_refine"].append(res.timings["total"])
                        s["ms_per_iter"].append(1e3 * res.timings["refine"] / max(res.iterations, 1))
                    for k, i in enumerate(g):
                        gt = sc.gt_poses[i]
                        s["n"] += 1
                        if not res.ok:
                            continue
                        P = res.poses[k]
                        s["ok"] += err_fn(P[:3, :3], P[:3, 3], gt[:3, :3], gt[:3, 3], model.vertices) < 0.1 * model.diameter
                        s["re"].append(min(rotation_error_deg(P[:3, :3], gt[:3, :3] @ S[:3, :3])
                                           for S in (syms if syms is not None else [np.eye(4)])))
                        s["te"].append(translation_error(P[:3, 3], gt[:3, 3]))
        print(f"  [{backend}] obj {obj_id} done", file=sys.stderr, flush=True)
    out = {str(n): {"success": s["ok"] / max(s["n"], 1), "views": s["n"],
                    "median_rot_deg": float(np.median(s["re"])), "median_trans_mm": float(np.median(s["te"])),
                    "ms_per_iteration": float(np.median(s["ms_per_iter"])),
                    "s_per_refinement": float(np.median(s["s_per_refine"]))} for n, s in stats.items()}
    out["peak_rss_mb"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--lmo", type=Path, default=default_lmo())
    ap.add_argument("--trials", type=int, default=3)
    ap.add_argument("--objects", type=int, nargs="+", default=OBJECTS)
    ap.add_argument("--out", type=Path, default=RESULTS / "compare_backends.json")
    ap.add_argument("--worker", choices=["mitsuba", "softras"], help=argparse.SUPPRESS)
    ap.add_argument("--worker-out", type=Path, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.worker:      # JSON to a file: Mitsuba's log also writes to stdout
        args.worker_out.write_text(json.dumps(worker(args.worker, args.trials, args.objects, args.lmo)))
        return
    from mirefine.viz.plots import plot_bars

    results = {}
    t0 = time.perf_counter()
    import tempfile

    for backend in ("mitsuba", "softras"):
        with tempfile.TemporaryDirectory() as tmp:
            out = Path(tmp) / "worker.json"
            cmd = [sys.executable, __file__, "--worker", backend, "--worker-out", str(out), "--trials", str(args.trials),
                   "--lmo", str(args.lmo), "--objects", *map(str, args.objects)]
            done = subprocess.run(cmd, capture_output=True, text=True)
            if done.returncode != 0:
                raise SystemExit(f"{backend} worker failed:\n{done.stderr[-4000:]}")
            results[backend] = json.loads(out.read_text())
    print(f"\nMitsuba vs soft rasterizer: {len(args.objects)} LM-O meshes x {args.trials} trials x 4 views, "
          "torch threads 1, this machine; success = ADD(-S) < 10% of the diameter")
    header = f"{'backend':<8} {'N':>2} | {'success':>8} | {'med. rot':>9} | {'med. trans':>10} | {'ms/iter':>8} | {'s/refine':>8} | {'peak RSS':>9}"
    print(header)
    print("-" * len(header))
    for b, r in results.items():
        for n in ("1", "2", "4"):
            x = r[n]
            print(f"{b:<8} {n:>2} | {100 * x['success']:>7.1f}% | {x['median_rot_deg']:>6.2f}deg | {x['median_trans_mm']:>8.2f}mm | "
                  f"{x['ms_per_iteration']:>8.1f} | {x['s_per_refinement']:>8.2f} | {r['peak_rss_mb']:>6.0f} MB")
    ratio = {n: results["softras"][n]["ms_per_iteration"] / results["mitsuba"][n]["ms_per_iteration"] for n in ("1", "2", "4")}
    print("time per iteration, softras / mitsuba: " + ", ".join(f"N={n}: {v:.1f}x" for n, v in ratio.items()))
    print(f"total {time.perf_counter() - t0:.0f} s")
    doc = {"benchmark": "compare_backends", "trials": args.trials, "objects": args.objects, "results": results,
           "time_per_iteration_ratio_softras_over_mitsuba": ratio}
    write_json(args.out, doc)
    png = args.out.with_suffix(".png")
    plot_bars(png, {b: {f"N={n} success %": 100 * r[n]["success"] for n in ("1", "2", "4")} |
                       {f"N={n} ms/iter": r[n]["ms_per_iteration"] for n in ("1", "2", "4")} for b, r in results.items()},
              "success (%) / ms per iteration", "Mitsuba vs soft rasterizer")
    print(f"wrote {args.out} and {png}")


if __name__ == "__main__":
    main()
