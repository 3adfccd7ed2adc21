"""Adam against Gauss-Newton on the same groups, side by side: time per group stage by stage,
renders per group, accuracy, and how the cost grows with views and faces.

    python -m benchmarks.solvers [--objects 1 5 6 8 9 10 11 12] [--trials 4] [--views 4]
        [--scaling-views 1 2 4 8 16] [--scaling-faces 500 1000 4000] [--out benchmarks/results/solvers.json]

Groups: :mod:`benchmarks.refine`'s synthetic scenarios (4 cameras 600-1000 mm away, corrupted
predictions), refined as one group of ``--views`` views. Each group is refined by both solvers one
after the other (the order alternating), so both see the same machine state; the first group of
each object is a warm-up (kernels, scenes) and not timed. Stages (``RefineResult.timings``):
``pnp`` (the views' own EPnP + RANSAC), ``joint_pnp``, ``reference`` (the start contest),
``refine`` (the descent and the final statistics); ``renders`` counts the renderer's calls.
Scaling: the Gauss-Newton refiner on the first object with N views (cameras on a ring) and with
the mesh decimated to F faces (4 views). Prints tables and writes JSON atomically.
"""
from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from benchmarks.common import NAMES, RESULTS, default_lmo, write_json
from mirefine.core.environment import environment

SOLVERS = ("adam", "gauss_newton")
STAGES = ("pnp", "joint_pnp", "reference", "refine", "total")


def counting(renderer) -> list:
    """Count ``renderer.render`` calls into the returned one-element list."""
    calls = [0]
    render = renderer.render

    def counted(*args, **kwargs):
        calls[0] += 1
        return render(*args, **kwargs)

    renderer.render = counted
    return calls


def add_group_arguments(ap) -> None:
    """The synthetic groups' options (this benchmark's and ``benchmarks.shared_stages``')."""
    ap.add_argument("--lmo", type=Path, default=default_lmo())
    ap.add_argument("--objects", type=int, nargs="+", default=sorted(NAMES))
    ap.add_argument("--trials", type=int, default=4, help="groups per object (the first is a warm-up)")
    ap.add_argument("--views", type=int, default=4)
    ap.add_argument("--seed", type=int, default=0)


def group_objects(lmo: Path, objects):
    """Per object id of ``objects``: ``(obj_id, model, symmetries, error)`` from the LM-O folder
    ``lmo``: the symmetries at the refiner's default steps, and ``error(P, G)``, pose ``P``'s
    ADD (ADD-S for a symmetric object) against ``G`` in diameters, inf for a missing pose."""
    from mirefine.data.bop import BopModels
    from mirefine.eval.metrics import add, adi
    from mirefine.models.symmetry import symmetries_for
    from mirefine.refine.config import RefineConfig

    models = BopModels(Path(lmo) / "models")
    for obj_id in objects:
        info, model = models.info[obj_id], models.load(obj_id)
        metric = adi if info.is_symmetric else add

        def error(P, G, model=model, metric=metric):
            if P is None:
                return np.inf
            return metric(P[:3, :3], P[:3, 3], G[:3, :3], G[:3, 3], model.vertices) / model.diameter

        yield obj_id, model, symmetries_for(info, RefineConfig().symmetry_steps), error


def synthetic_groups(model, symmetries, obj_id: int, views: int, trials: int, seed: int):
    """Per trial ``(trial, scenario, views)``: the benchmark's group of ``views`` cameras 600-1000 mm
    away with corrupted predictions (:func:`mirefine.synth.scenarios.make_scenario`, seeded by
    ``seed + 1000 obj_id + trial``)."""
    from mirefine.refine.types import views_from_arrays
    from mirefine.render import MitsubaRenderer
    from mirefine.synth.scenarios import CameraRig, Corruption, make_scenario

    rig = CameraRig(views=views, distance=(600.0, 1000.0))
    truth = MitsubaRenderer(model, rig.intrinsics.width, rig.intrinsics.height)
    for trial in range(trials):
        sc = make_scenario(model, rig, Corruption(), seed=seed + 1000 * obj_id + trial, renderer=truth,
                           symmetries=symmetries)
        yield trial, sc, views_from_arrays(sc.pred_nocs, sc.pred_mask, sc.cameras)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_group_arguments(ap)
    ap.add_argument("--scaling-views", type=int, nargs="*", default=[1, 2, 4, 8, 16])
    ap.add_argument("--scaling-faces", type=int, nargs="*", default=[500, 1000, 4000])
    ap.add_argument("--out", type=Path, default=RESULTS / "solvers.json")
    args = ap.parse_args()

    import torch

    torch.set_num_threads(1)
    from mirefine.refine.config import RefineConfig
    from mirefine.refine.refiner import MultiViewRefiner

    t_all = time.perf_counter()

    rows = {}
    for obj_id, model, syms, error in group_objects(args.lmo, args.objects):
        refiners = {s: MultiViewRefiner(model, RefineConfig(solver=s), symmetries=syms) for s in SOLVERS}
        calls = {s: counting(r.renderer) for s, r in refiners.items()}
        stats = {s: {"times": {k: [] for k in STAGES}, "renders": [], "iterations": [], "add": []} for s in SOLVERS}
        for trial, sc, views in synthetic_groups(model, syms, obj_id, args.views, args.trials, args.seed):
            for s in (SOLVERS if trial % 2 == 0 else SOLVERS[::-1]):
                calls[s][0] = 0
                res = refiners[s].refine(views)
                st = stats[s]
                st["add"] += [error(P, G) for P, G in zip(res.poses if res.ok else [None] * len(views), sc.gt_poses)]
                if trial == 0:
                    continue
                for k in STAGES:
                    st["times"][k].append(res.timings.get(k, float("nan")))
                st["renders"].append(calls[s][0])
                st["iterations"].append(res.iterations)
        row = {}
        for s in SOLVERS:
            st = stats[s]
            a = np.array(st["add"])
            row[s] = {"time_s": {k: float(np.median(v)) for k, v in st["times"].items()},
                      "renders": float(np.median(st["renders"])), "iterations": float(np.median(st["iterations"])),
                      "median_add_pct": 100 * float(np.median(a)),
                      **{f"success_{p}pct": 100 * float(np.mean(a < p / 100)) for p in (2, 5, 10)}}
        row["speedup_total"] = row["adam"]["time_s"]["total"] / row["gauss_newton"]["time_s"]["total"]
        rows[obj_id] = row
        print(f"obj {obj_id:>2} {NAMES.get(obj_id, obj_id):<12} " + "  ".join(
            f"{s}: {row[s]['time_s']['total']:.3f} s ({row[s]['renders']:.0f} renders, {row[s]['iterations']:.0f} it, "
            f"ADD {row[s]['median_add_pct']:.2f}%)" for s in SOLVERS) + f"  x{row['speedup_total']:.2f}", flush=True)

    print(f"\n{args.views}-view groups, medians over objects of the per-object medians (s); torch 1 thread")
    print(f"{'solver':<14}" + "".join(f"{k:>11}" for k in STAGES) + f"{'renders':>9}{'iters':>7}{'ADD %':>8}"
          + "".join(f"{f'<{p}%':>7}" for p in (2, 5, 10)))
    summary = {}
    for s in SOLVERS:
        summary[s] = {k: float(np.median([rows[o][s]["time_s"][k] for o in rows])) for k in STAGES}
        summary[s].update({k: float(np.mean([rows[o][s][k] for o in rows])) for k in
                           ("renders", "iterations", "median_add_pct", "success_2pct", "success_5pct",
                            "success_10pct")})
        m = summary[s]
        print(f"{s:<14}" + "".join(f"{m[k]:>11.3f}" for k in STAGES) + f"{m['renders']:>9.1f}{m['iterations']:>7.1f}"
              f"{m['median_add_pct']:>8.2f}" + "".join(f"{m[f'success_{p}pct']:>7.1f}" for p in (2, 5, 10)))
    speedup = summary["adam"]["total"] / summary["gauss_newton"]["total"]
    print(f"speed-up of the median group: x{speedup:.2f}")

    scaling = {"views": {}, "faces": {}}
    obj_id, model, syms, _ = next(group_objects(args.lmo, args.objects[:1]))
    for kind, values in (("views", args.scaling_views), ("faces", args.scaling_faces)):
        for value in values:
            n = value if kind == "views" else 4
            faces = value if kind == "faces" else RefineConfig().faces
            refiner = MultiViewRefiner(model, RefineConfig(solver="gauss_newton", faces=faces), symmetries=syms)
            times = []
            for trial, _, views in synthetic_groups(model, syms, 0, n, 3, args.seed + 77 * value):
                res = refiner.refine(views)
                if trial:
                    times.append({k: res.timings.get(k, float("nan")) for k in STAGES})
            scaling[kind][value] = {k: float(np.median([t[k] for t in times])) for k in STAGES}
            print(f"gauss_newton, {kind} {value:>5}: " + "  ".join(f"{k} {v:.3f}" for k, v in scaling[kind][value].items()),
                  flush=True)
    doc = {"benchmark": "solvers", "objects": rows, "summary": summary, "speedup_median_group": speedup,
           "views": args.views, "trials": args.trials, "scaling": scaling, "wall_s": time.perf_counter() - t_all,
           "environment": environment()}
    print(f"wrote {write_json(args.out, doc)}")


if __name__ == "__main__":
    main()
