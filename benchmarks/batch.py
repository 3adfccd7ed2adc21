"""Batch throughput and memory: ``mirefine batch`` with ``--workers 0, 1, 2`` over a few hundred view
groups of synthetic scenes, each a fresh command.

    python -m benchmarks.batch [--scenes 8] [--frames 100] [--views 4] [--workers 0 1 2] [--solver adam]
                               [--work DIR] [--out benchmarks/results/batch.json]

The dataset: ``--scenes`` synthetic BOP scenes of the bundled default object, each seen by
``--frames`` cameras with network-like corrupted predictions (:func:`mirefine.synth.scenarios.make_scenario`
written by :func:`mirefine.synth.tiny_bop.write_bop_dataset`), refined in groups of ``--views``
random views: ``scenes x frames / views`` groups. It is written once into ``--work`` and reused.

Per setting: the command's wall time (Ray's start and stop included), groups per second and the
speed-up over ``--workers 1``; per worker the resident memory after its 50th group, after its last
and its peak (memory is flat when the growth from the 50th group to the last is under 10%); the
Dr.Jit kernels each worker added to its in-memory kernel cache in its first group, in its groups up
to the 50th and after it (``--kernel-stats``: none after the first groups in a steady state), and the
files of the on-disk kernel cache (``~/.drjit``) before and after. Prints a table and writes JSON.
"""
from __future__ import annotations

import argparse
import json
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from benchmarks.common import RESULTS, write_json
from mirefine.core.environment import environment

STEADY_FROM = 50          # the group (per worker) from which memory and the kernel cache must stay flat


def build_dataset(work: Path, scenes: int, frames: int) -> tuple[Path, list]:
    """``(models_dir, [scene_dirs])`` of the synthetic dataset, written into ``work`` unless there."""
    from mirefine.models import default_model
    from mirefine.synth.scenarios import CameraRig, Corruption, make_scenario
    from mirefine.synth.tiny_bop import write_bop_dataset

    root = work / f"bop_{scenes}x{frames}"
    done = root / "complete"
    dirs = [root / "test" / f"{s + 1:06d}" for s in range(scenes)]
    if done.is_file():
        return root / "models", dirs
    if root.exists():
        shutil.rmtree(root)
    model = default_model()
    for s in range(scenes):
        sc = make_scenario(model, CameraRig(views=frames), Corruption(), seed=1000 + s)
        models_dir, _ = write_bop_dataset(root, model, sc, obj_id=1, scene_id=s + 1)
    done.write_text("ok\n")
    return models_dir, dirs


def disk_kernels() -> int:
    folder = Path.home() / ".drjit"
    return sum(1 for _ in folder.iterdir()) if folder.is_dir() else 0


def worker_table(groups: list) -> dict:
    """Per worker, in the order its groups finished: memory at its 50th group, its last and peak;
    the kernels it added in its first group, up to its 50th and after."""
    per = {}
    for g in groups:
        w = g["worker"]
        per.setdefault(str(w["worker"]), []).append(w)
    out = {}
    for pid, rows in per.items():
        rss = [r["rss_mb"] for r in rows]
        k = [r["kernels_new"] or 0 for r in rows]
        at = min(STEADY_FROM, len(rows)) - 1
        out[pid] = {"groups": len(rows), "rss_mb_first": rss[0], f"rss_mb_at_{STEADY_FROM}": rss[at],
                    "rss_mb_last": rss[-1], "rss_mb_peak": max(rss),
                    "rss_growth_after_50": (rss[-1] - rss[at]) / rss[at],
                    "kernels_first_group": k[0], f"kernels_groups_2_to_{STEADY_FROM}": sum(k[1:at + 1]),
                    f"kernels_after_{STEADY_FROM}": sum(k[at + 1:]),
                    "seconds_per_group_median": float(np.median([r["seconds"] for r in rows]))}
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenes", type=int, default=8)
    ap.add_argument("--frames", type=int, default=100)
    ap.add_argument("--views", type=int, default=4)
    ap.add_argument("--workers", type=int, nargs="+", default=[0, 1, 2])
    ap.add_argument("--solver", default="adam")
    ap.add_argument("--work", type=Path, default=Path("/tmp/mirefine-bench-batch"))
    ap.add_argument("--out", type=Path, default=RESULTS / "batch.json")
    args = ap.parse_args()

    args.work.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    models_dir, scene_dirs = build_dataset(args.work, args.scenes, args.frames)
    print(f"dataset: {args.scenes} scenes x {args.frames} frames in {args.work} ({time.perf_counter() - t0:.0f} s)")
    rows = []
    for workers in args.workers:
        out = args.work / f"out_w{workers}_{args.solver}"
        cmd = [sys.executable, "-m", "mirefine", "batch", "--models", str(models_dir), "--scenes",
               *map(str, scene_dirs), "--obj-id", "1", "--views", str(args.views), "--solver", args.solver,
               "--workers", str(workers), "--kernel-stats", "-o", str(out), "--overwrite", "--quiet"]
        before = disk_kernels()
        t = time.perf_counter()
        done = subprocess.run(cmd, capture_output=True, text=True)
        wall = time.perf_counter() - t
        if done.returncode != 0:
            raise SystemExit(f"{' '.join(cmd)} failed:\n{done.stderr[-4000:]}")
        doc = json.loads((out / "results.json").read_text())
        groups = doc["groups"]
        rows.append({"workers": workers, "groups": len(groups), "wall_s": wall,
                     "groups_per_s": len(groups) / wall, "batch_wall_s": doc["summary"]["wall_s"],
                     "seconds_per_group_median": doc["summary"]["seconds_per_group_median"],
                     "disk_kernels_before": before, "disk_kernels_after": disk_kernels(),
                     "per_worker": worker_table(groups)})
        print(f"--workers {workers}: {len(groups)} groups in {wall:.1f} s ({len(groups) / wall:.2f} groups/s)")
    base = next((r for r in rows if r["workers"] == 1), None)
    for r in rows:
        r["speedup_vs_1"] = None if base is None else r["groups_per_s"] / base["groups_per_s"]

    print(f"\nmirefine batch, {args.scenes} scenes x {args.frames} frames, {args.views} views per group, --solver "
          f"{args.solver}")
    print(f"{'workers':>7} {'groups':>6} {'wall s':>7} {'groups/s':>8} {'x vs 1':>6} {'s/group':>7} "
          f"{'RSS@50':>7} {'RSS end':>7} {'peak':>6} {'growth':>7} {'kern 1st':>8} {'kern >50':>8} {'disk':>9}")
    for r in rows:
        for k, (pid, w) in enumerate(r["per_worker"].items()):
            head = (f"{r['workers']:>7} {r['groups']:>6} {r['wall_s']:>7.1f} {r['groups_per_s']:>8.3f} "
                    f"{r['speedup_vs_1'] or float('nan'):>6.2f}") if k == 0 else " " * 39
            print(f"{head} {w['seconds_per_group_median']:>7.2f} {w[f'rss_mb_at_{STEADY_FROM}']:>7.0f} "
                  f"{w['rss_mb_last']:>7.0f} {w['rss_mb_peak']:>6.0f} {100 * w['rss_growth_after_50']:>6.1f}% "
                  f"{w['kernels_first_group']:>8} {w[f'kernels_after_{STEADY_FROM}']:>8} "
                  f"{r['disk_kernels_before']:>4}->{r['disk_kernels_after']:<4}")
    write_json(args.out, {"benchmark": "batch", "environment": environment(), "scenes": args.scenes,
                          "frames": args.frames, "views": args.views, "solver": args.solver, "runs": rows})
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
