"""The stages both solvers share, with the joint PnP's C kernels and with their numpy twins, side by
side on the same groups; and the C extension's build time.

    python -m benchmarks.shared_stages [--objects 1 5 6 8 9 10 11 12] [--trials 4] [--views 4]
        [--out benchmarks/results/shared_stages.json]

Groups: :mod:`benchmarks.solvers`'s (the synthetic scenarios of :mod:`benchmarks.refine`, 4
cameras 600-1000 mm away, corrupted predictions). Each group is refined by the Gauss-Newton
refiner twice, once with :mod:`mirefine.init.kernels` compiled and once with its numpy twins (the
order alternating; the first group of each object is a warm-up and not timed). Stages
(``RefineResult.timings``): ``pnp`` (each view's EPnP + RANSAC), ``joint_pnp``, ``reference``
(the start contest), ``refine``, ``total``; and the largest difference between the two runs'
poses (mm, rotation entries). Build time: ``setup.py build_ext`` of the extension into an empty
folder (what ``pip install`` adds once; a process pays nothing at start but loading a small
shared library). Prints tables and writes JSON atomically.
"""
from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from benchmarks.common import NAMES, REPO, RESULTS, write_json
from benchmarks.solvers import add_group_arguments, group_objects, synthetic_groups
from mirefine.core.environment import environment

STAGES = ("pnp", "joint_pnp", "reference", "refine", "total")
KINDS = ("numpy", "compiled")

def build_time() -> dict:
    """Seconds to build the C extension from scratch (``setup.py build_ext`` into empty folders)."""
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        subprocess.run([sys.executable, "setup.py", "-q", "build_ext", "--build-temp", f"{tmp}/temp", "--build-lib",
                        f"{tmp}/lib"], cwd=REPO, capture_output=True, text=True, check=True)
        seconds = time.perf_counter() - t0
        built = sorted(str(p.relative_to(tmp)) for p in Path(tmp, "lib").rglob("_ckernels*"))
    return {"build_s": seconds, "built": built}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_group_arguments(ap)
    ap.add_argument("--out", type=Path, default=RESULTS / "shared_stages.json")
    args = ap.parse_args()

    import torch

    torch.set_num_threads(1)
    from mirefine.init import kernels
    from mirefine.refine.config import RefineConfig
    from mirefine.refine.refiner import MultiViewRefiner

    if not kernels.COMPILED:
        raise SystemExit("benchmarks.shared_stages: the C extension was not built (or MIREFINE_COMPILED=0): "
                         "nothing to compare")
    t_all = time.perf_counter()
    rows = {}
    for obj_id, model, syms, _ in group_objects(args.lmo, args.objects):
        refiner = MultiViewRefiner(model, RefineConfig(solver="gauss_newton"), symmetries=syms)
        times = {k: {s: [] for s in STAGES} for k in KINDS}
        diff_mm, diff_rot = [], []
        for trial, _, views in synthetic_groups(model, syms, obj_id, args.views, args.trials, args.seed):
            poses = {}
            for kind in (KINDS if trial % 2 == 0 else KINDS[::-1]):
                kernels.COMPILED = kind == "compiled"
                res = refiner.refine(views)
                poses[kind] = res.poses if res.ok else None
                if trial:
                    for s in STAGES:
                        times[kind][s].append(res.timings.get(s, float("nan")))
            kernels.COMPILED = True
            if poses["numpy"] is not None and poses["compiled"] is not None:
                d = poses["numpy"] - poses["compiled"]
                diff_mm.append(float(np.abs(d[:, :3, 3]).max()))
                diff_rot.append(float(np.abs(d[:, :3, :3]).max()))
        row = {k: {s: float(np.median(v)) for s, v in times[k].items()} for k in KINDS}
        row["max_pose_difference_mm"] = max(diff_mm, default=float("nan"))
        row["max_rotation_difference"] = max(diff_rot, default=float("nan"))
        rows[obj_id] = row
        print(f"obj {obj_id:>2} {NAMES.get(obj_id, obj_id):<12} " + "  ".join(
            f"{k}: joint {row[k]['joint_pnp']:.3f} shared {row[k]['pnp'] + row[k]['joint_pnp'] + row[k]['reference']:.3f}"
            f" total {row[k]['total']:.3f} s" for k in KINDS)
            + f"  poses differ by {row['max_pose_difference_mm']:.1e} mm, {row['max_rotation_difference']:.1e}", flush=True)

    summary = {k: {s: float(np.median([rows[o][k][s] for o in rows])) for s in STAGES} for k in KINDS}
    for k in KINDS:
        summary[k]["shared"] = summary[k]["pnp"] + summary[k]["joint_pnp"] + summary[k]["reference"]
    print(f"\n{args.views}-view groups, Gauss-Newton, medians over objects of the per-object medians (s); torch 1 thread")
    print(f"{'kernels':<10}" + "".join(f"{s:>11}" for s in STAGES + ("shared",)))
    for k in KINDS:
        print(f"{k:<10}" + "".join(f"{summary[k][s]:>11.3f}" for s in STAGES + ("shared",)))
    print(f"{'speed-up':<10}" + "".join(f"{summary['numpy'][s] / summary['compiled'][s]:>10.2f}x"
                                        for s in STAGES + ("shared",)))
    building = build_time()
    print(f"build: the C extension in {building['build_s']:.2f} s ({', '.join(building['built'])})")
    write_json(args.out, {"benchmark": "shared_stages", "objects": rows, "summary": summary, "build": building,
                          "views": args.views, "trials": args.trials, "wall_s": time.perf_counter() - t_all,
                          "environment": environment()})
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
