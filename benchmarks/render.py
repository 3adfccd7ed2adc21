"""Renderer benchmark: forward and forward+backward time per call, 1/2/4/8 views, 128x128.

    python -m benchmarks.render [--repeats 30] [--out benchmarks/results/render.json]

Measures, for the bundled ~1000-face model: the first call (kernel compile, with Dr.Jit's
on-disk cache as it is, and once cold in a fresh process with an empty cache), and the steady
state (median and 90th percentile over --repeats calls at new random poses and new intrinsics
each call, as in refinement). Also the process's peak RSS. torch runs at 1 thread (see
mirefine.core.threads). Prints a table and writes JSON atomically.
"""
from __future__ import annotations

import argparse
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from benchmarks.common import REPO, RESULTS, write_json


def make_case(rng, model, views, size):
    from mirefine.core.geometry import Cameras, Intrinsics, look_at, rigid
    from mirefine.core.rotations import random_rotation

    intr = tuple(Intrinsics(*(rng.uniform(280, 340, 2)), *(rng.uniform(56, 72, 2)), size, size) for _ in range(views))
    eyes = rng.normal(size=(views, 3))
    eyes = 300.0 * eyes / np.linalg.norm(eyes, axis=1, keepdims=True)
    w2c = np.stack([look_at(e, np.zeros(3), up=(0, 0, 1)) for e in eyes])
    R = random_rotation(rng)
    return rigid(R, -R @ model.center), Cameras(intr, w2c)


def time_calls(renderer, model, views, size, repeats, backward, rng):
    import torch

    times = []
    for _ in range(repeats):
        pose, cams = make_case(rng, model, views, size)
        T = torch.tensor(pose, requires_grad=backward)
        t0 = time.perf_counter()
        out = renderer.render(T, cams)
        if backward:
            (out.nocs.sum() + out.depth.sum() * 1e-3).backward()
        times.append(time.perf_counter() - t0)
    return np.array(times) * 1e3


def cold_first_call(views: int, size: int) -> float:
    """First forward+backward in a fresh process whose Dr.Jit kernel cache is empty (ms)."""
    code = ("import time, torch; torch.set_num_threads(1)\n"
            "from benchmarks.render import make_case\n"
            "import numpy as np\n"
            "from mirefine.models import default_model\nfrom mirefine.render import MitsubaRenderer\n"
            f"m = default_model(); r = MitsubaRenderer(m, {size}, {size})\n"
            f"pose, cams = make_case(np.random.default_rng(0), m, {views}, {size})\n"
            "T = torch.tensor(pose, requires_grad=True); t0 = time.perf_counter()\n"
            "o = r.render(T, cams); o.nocs.sum().backward(); print(1e3 * (time.perf_counter() - t0))\n")
    with tempfile.TemporaryDirectory() as home:
        done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                              env={**os.environ, "HOME": home}, timeout=600, cwd=REPO)
    if done.returncode != 0:
        raise RuntimeError(done.stderr)
    return float(done.stdout.strip().splitlines()[-1])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=30)
    ap.add_argument("--size", type=int, default=128)
    ap.add_argument("--views", type=int, nargs="+", default=[1, 2, 4, 8])
    ap.add_argument("--no-cold", action="store_true", help="skip the cold-cache subprocess measurement")
    ap.add_argument("--out", type=Path, default=RESULTS / "render.json")
    args = ap.parse_args()

    import torch

    torch.set_num_threads(1)
    from mirefine.models import default_model
    from mirefine.render import MitsubaRenderer

    model = default_model()
    renderer = MitsubaRenderer(model, args.size, args.size)
    rng = np.random.default_rng(0)
    rows = []
    for views in args.views:
        first_fwd = time_calls(renderer, model, views, args.size, 1, False, rng)[0]
        first_bwd = time_calls(renderer, model, views, args.size, 1, True, rng)[0]
        time_calls(renderer, model, views, args.size, 3, True, rng)                   # warm-up
        fwd = time_calls(renderer, model, views, args.size, args.repeats, False, rng)
        both = time_calls(renderer, model, views, args.size, args.repeats, True, rng)
        rows.append({"views": views, "first_forward_ms": first_fwd, "first_forward_backward_ms": first_bwd,
                     "forward_ms_median": float(np.median(fwd)), "forward_ms_p90": float(np.quantile(fwd, 0.9)),
                     "forward_backward_ms_median": float(np.median(both)),
                     "forward_backward_ms_p90": float(np.quantile(both, 0.9))})
    peak_rss_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    cold = None if args.no_cold else cold_first_call(4, args.size)

    print(f"\nmirefine renderer benchmark: {model.name}, {len(model.faces)} faces, {args.size}x{args.size} px, "
          f"{args.repeats} calls each, torch threads 1, {os.cpu_count()} cores")
    header = f"{'views':>5} | {'first fwd':>10} | {'first f+b':>10} | {'fwd median':>10} | {'fwd p90':>8} | " \
             f"{'f+b median':>10} | {'f+b p90':>8}"
    print(header)
    print("-" * len(header))
    for r in rows:
        print(f"{r['views']:>5} | {r['first_forward_ms']:>8.1f}ms | {r['first_forward_backward_ms']:>8.1f}ms | "
              f"{r['forward_ms_median']:>8.2f}ms | {r['forward_ms_p90']:>6.2f}ms | "
              f"{r['forward_backward_ms_median']:>8.2f}ms | {r['forward_backward_ms_p90']:>6.2f}ms")
    print(f"peak RSS {peak_rss_mb:.0f} MB" + ("" if cold is None else
          f"; cold first forward+backward (empty kernel cache, 4 views) {cold:.0f} ms"))
    four = next((r for r in rows if r["views"] == 4), None)
    if four is not None:
        verdict = "meets" if four["forward_backward_ms_median"] <= 25.0 else "MISSES"
        print(f"target: 4-view forward+backward <= 25 ms in steady state: {verdict} "
              f"({four['forward_backward_ms_median']:.1f} ms)")
    from mirefine.core.environment import environment

    result = {"benchmark": "render", "model": model.name, "faces": int(len(model.faces)), "size": args.size,
              "repeats": args.repeats, "torch_threads": 1, "environment": environment(),
              "peak_rss_mb": peak_rss_mb,
              "cold_first_forward_backward_ms_4views": cold, "rows": rows}
    write_json(args.out, result)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
