"""Whole-command time: ``mirefine refine`` over a synthetic 24-frame BOP scene, Adam against
Gauss-Newton, each a fresh process (imports, scene builds, kernel loads, reading the predictions
and the refinement of every group).

    python -m benchmarks.scene_wall [--frames 24] [--views 4] [--repeats 2] [--out benchmarks/results/scene_wall.json]

The scene: the bundled default object seen by ``--frames`` cameras on a ring with network-like
corrupted predictions (:func:`mirefine.synth.scenarios.make_scenario`, written by
:func:`mirefine.synth.tiny_bop.write_bop_dataset`), refined in groups of ``--views`` random views.
The first run of each solver warms the Dr.Jit kernel cache (``~/.drjit``) and is reported as
``cold``; the others, alternating between the solvers, are ``warm``. Prints a table and writes JSON.
"""
from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from benchmarks.common import RESULTS, write_json
from mirefine.core.environment import environment

SOLVERS = ("adam", "gauss_newton")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=24)
    ap.add_argument("--views", type=int, default=4)
    ap.add_argument("--repeats", type=int, default=2, help="warm runs per solver")
    ap.add_argument("--out", type=Path, default=RESULTS / "scene_wall.json")
    args = ap.parse_args()

    from mirefine.models import default_model
    from mirefine.synth.scenarios import CameraRig, Corruption, make_scenario
    from mirefine.synth.tiny_bop import write_bop_dataset

    model = default_model()
    times = {s: {"cold": None, "warm": []} for s in SOLVERS}
    with tempfile.TemporaryDirectory() as tmp:
        sc = make_scenario(model, CameraRig(views=args.frames), Corruption(), seed=24)
        models_dir, scene_dir = write_bop_dataset(Path(tmp) / "bop", model, sc, obj_id=1, scene_id=1)
        for k in range(args.repeats + 1):
            for solver in (SOLVERS if k % 2 == 0 else SOLVERS[::-1]):
                out = Path(tmp) / f"{solver}_{k}.csv"
                cmd = [sys.executable, "-m", "mirefine", "refine", "--models", str(models_dir), "--scene",
                       str(scene_dir), "--obj-id", "1", "--views", str(args.views), "--solver", solver,
                       "-o", str(out), "--quiet"]
                t0 = time.perf_counter()
                done = subprocess.run(cmd, capture_output=True, text=True)
                dt = time.perf_counter() - t0
                if done.returncode != 0:
                    raise SystemExit(f"{' '.join(cmd)} failed:\n{done.stderr}")
                if k == 0:
                    times[solver]["cold"] = dt
                else:
                    times[solver]["warm"].append(dt)
                print(f"{solver:<14} run {k} ({'cold' if k == 0 else 'warm'}): {dt:.2f} s", flush=True)
    summary = {s: {"cold_s": t["cold"], "warm_s": float(np.median(t["warm"]))} for s, t in times.items()}
    ratio = summary["adam"]["warm_s"] / summary["gauss_newton"]["warm_s"]
    print(f"\nmirefine refine over {args.frames} frames in groups of {args.views}:")
    for s, v in summary.items():
        print(f"{s:<14} cold {v['cold_s']:.2f} s   warm {v['warm_s']:.2f} s")
    print(f"warm speed-up x{ratio:.2f}")
    write_json(args.out, {"benchmark": "scene_wall", "frames": args.frames, "views": args.views, "times": times,
                          "summary": summary, "speedup_warm": ratio, "environment": environment()})
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
