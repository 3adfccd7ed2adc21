"""The per-view PnP's coarse-to-fine search against the exhaustive one, side by side: per view its
time and accuracy, per group the shared stages and the refined poses.

    python -m benchmarks.pnp_search [--objects 1 5 6 8 9 10 11 12] [--trials 6] [--views 4]
        [--solver gauss_newton] [--out benchmarks/results/pnp_search.json]

Groups: :mod:`benchmarks.solvers`'s (the synthetic scenarios of :mod:`benchmarks.refine`, 4
cameras 600-1000 mm away, corrupted predictions). Searches (:class:`mirefine.init.pnp.PnPConfig`):
``coarse`` (the default: RANSAC on 600 subsampled correspondences at 5 px, then two rounds of
Levenberg-Marquardt on every correspondence within 3 px) and ``exhaustive`` (``search_points=0``:
RANSAC on all correspondences at 3 px, one Levenberg-Marquardt on its inliers). Per view: each
search's time and its ADD (ADD-S for symmetric objects) in diameters. Per group: the refiner with
each search, the order alternating; stages from ``RefineResult.timings`` (the first group of each
object is a warm-up and not timed) and the refined poses' ADD. Prints tables and writes JSON
atomically.
"""
from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from benchmarks.common import NAMES, RESULTS, write_json
from benchmarks.solvers import add_group_arguments, group_objects, synthetic_groups
from mirefine.core.environment import environment

SEARCHES = ("exhaustive", "coarse")
STAGES = ("pnp", "joint_pnp", "reference", "refine", "total")


def pnp_configs(coarse_settings=()) -> dict:
    """The two searches' :class:`mirefine.init.pnp.PnPConfig`; ``coarse_settings``: ``FIELD=VALUE``
    changes of the coarse one (values typed like the field's default)."""
    from mirefine.init.pnp import PnPConfig

    changes = {}
    for pair in coarse_settings:
        name, _, value = pair.partition("=")
        if name not in PnPConfig.__dataclass_fields__:
            raise SystemExit(f"--coarse-set {pair}: no field {name!r} in PnPConfig")
        changes[name] = type(getattr(PnPConfig(), name))(value)
    return {"exhaustive": PnPConfig(search_points=0), "coarse": PnPConfig(**changes)}


def view_summary(times, errors, reference) -> dict:
    """Per-view statistics of one search (``reference``: the exhaustive search's errors)."""
    e, e0 = np.asarray(errors), np.asarray(reference)
    both = (e < 0.1) & (e0 < 0.1)
    return {"median_ms": 1e3 * float(np.median(times)), "mean_ms": 1e3 * float(np.mean(times)),
            **{f"success_{p}pct": 100 * float(np.mean(e < p / 100)) for p in (2, 5, 10)},
            "median_error_pct_both_right": 100 * float(np.median(e[both])) if both.any() else float("nan"),
            "failed": int(np.sum(~np.isfinite(e)))}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_group_arguments(ap)
    ap.set_defaults(trials=6)
    ap.add_argument("--solver", default="gauss_newton", choices=("adam", "gauss_newton"))
    ap.add_argument("--coarse-set", nargs="*", default=[], metavar="FIELD=VALUE",
                    help="change fields of the coarse search's PnPConfig, e.g. search_points=1000")
    ap.add_argument("--out", type=Path, default=RESULTS / "pnp_search.json")
    args = ap.parse_args()

    import torch

    torch.set_num_threads(1)
    from dataclasses import replace

    from mirefine.init.pnp import pnp_from_nocs
    from mirefine.refine.config import RefineConfig
    from mirefine.refine.refiner import MultiViewRefiner

    configs = pnp_configs(args.coarse_set)
    t_all = time.perf_counter()
    views_t = {s: [] for s in SEARCHES}
    views_e = {s: [] for s in SEARCHES}
    groups = {s: {"times": {k: [] for k in STAGES}, "add": []} for s in SEARCHES}
    for obj_id, model, syms, error in group_objects(args.lmo, args.objects):
        base = RefineConfig(solver=args.solver)
        refiners = {s: MultiViewRefiner(model, replace(base, pnp=configs[s]), symmetries=syms) for s in SEARCHES}
        for trial, sc, views in synthetic_groups(model, syms, obj_id, args.views, args.trials, args.seed):
            order = SEARCHES if trial % 2 == 0 else SEARCHES[::-1]
            for v, G in zip(views, sc.gt_poses):
                for s in order:
                    t0 = time.perf_counter()
                    r = pnp_from_nocs(v.nocs, v.mask, model, v.intrinsics, configs[s])
                    dt = time.perf_counter() - t0
                    if trial:
                        views_t[s].append(dt)
                        views_e[s].append(error(r.pose, G))
            for s in order:
                res = refiners[s].refine(views)
                groups[s]["add"] += [error(P, G) for P, G in zip(res.poses if res.ok else [None] * len(views),
                                                                  sc.gt_poses)]
                if trial:
                    for k in STAGES:
                        groups[s]["times"][k].append(res.timings.get(k, float("nan")))
        print(f"obj {obj_id:>2} {NAMES.get(obj_id, obj_id):<12} " + "  ".join(
            f"{s}: view {1e3 * np.median(views_t[s]):.1f} ms, group pnp {np.median(groups[s]['times']['pnp']):.3f} s"
            for s in SEARCHES), flush=True)

    per_view = {s: view_summary(views_t[s], views_e[s], views_e["exhaustive"]) for s in SEARCHES}
    per_group = {}
    for s in SEARCHES:
        t = {k: float(np.median(v)) for k, v in groups[s]["times"].items()}
        t["shared"] = float(np.median(np.add(np.add(groups[s]["times"]["pnp"], groups[s]["times"]["joint_pnp"]),
                                             groups[s]["times"]["reference"])))
        a = np.asarray(groups[s]["add"])
        per_group[s] = {"time_s": t, "median_add_pct": 100 * float(np.median(a)),
                        **{f"success_{p}pct": 100 * float(np.mean(a < p / 100)) for p in (2, 5, 10)}}
    a, b = (np.asarray(groups[s]["add"]) < 0.1 for s in SEARCHES)
    discordant = {"exhaustive_only": int(np.sum(a & ~b)), "coarse_only": int(np.sum(b & ~a))}
    n_views = len(views_e["coarse"])
    print(f"\nper view ({n_views} views): time, ADD(-S) success, median error of the views both searches get right")
    print(f"{'search':<12}{'median ms':>10}{'mean ms':>9}{'<2%':>7}{'<5%':>7}{'<10%':>7}{'median % d':>12}{'failed':>8}")
    for s in SEARCHES:
        m = per_view[s]
        print(f"{s:<12}{m['median_ms']:>10.2f}{m['mean_ms']:>9.2f}{m['success_2pct']:>7.1f}{m['success_5pct']:>7.1f}"
              f"{m['success_10pct']:>7.1f}{m['median_error_pct_both_right']:>12.2f}{m['failed']:>8d}")
    print(f"\n{args.views}-view groups, {args.solver}: median seconds per group, refined poses' ADD(-S)")
    print(f"{'search':<12}" + "".join(f"{k:>10}" for k in STAGES + ("shared",)) + f"{'ADD %':>8}{'<2%':>7}{'<5%':>7}{'<10%':>7}")
    for s in SEARCHES:
        m = per_group[s]
        print(f"{s:<12}" + "".join(f"{m['time_s'][k]:>10.3f}" for k in STAGES + ("shared",))
              + f"{m['median_add_pct']:>8.2f}{m['success_2pct']:>7.1f}{m['success_5pct']:>7.1f}{m['success_10pct']:>7.1f}")
    print(f"refined poses right (< 10% d) with one search only: exhaustive {discordant['exhaustive_only']}, "
          f"coarse {discordant['coarse_only']} of {len(a)}")
    doc = {"benchmark": "pnp_search", "per_view": per_view, "per_group": per_group, "discordant_10pct": discordant,
           "coarse": {k: getattr(configs["coarse"], k) for k in ("search_points", "search_error", "refine_rounds")},
           "group_add": {s: [float(x) for x in groups[s]["add"]] for s in SEARCHES}, "views": args.views,
           "trials": args.trials, "objects": args.objects, "solver": args.solver,
           "wall_s": time.perf_counter() - t_all, "environment": environment()}
    print(f"wrote {write_json(args.out, doc)}")


if __name__ == "__main__":
    main()
