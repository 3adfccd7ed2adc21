"""Convergence of the image-only refinement on synthetic multi-view scenes (path-traced, clutter,
lighting unlike the image terms' model): ADD(-S) success vs the starts' error magnitude. The
validation set on which the image loss's settings are chosen.

    python -m benchmarks.image_synth [--objects 1 5 6 8 9 10 11 12] [--scenes 5] [--views 4]
        [--scales 0.5 1 2 3] [--set region_weight=0 ...] [--mismatch F] [--warp PX] [--cache DIR]
        [--single-views]
        [--out benchmarks/results/image_synth.json]

Scenes: :func:`mirefine.synth.multiview_scenes.multiview_scenes` (seed 0; kept in ``--cache`` as
``obj_XXXXXX.npz``, drawn again when missing). Starts: each view's ground truth with
:class:`mirefine.synth.estimator_errors.EstimatorErrors` at each scale (``default_rng([seed, obj_id,
scene])``, the bias shared by the scene's views). ``--set FIELD=VALUE`` changes a field of
:class:`RefineConfig` or of its ``image`` settings (:class:`ImageTermsConfig`), e.g.
``--set render_size=192 --set edge_weight=0.5``. Columns: the starts' own success, their consensus
and the refined success per scale, the refined median ADD(-S) in % of the diameter at scale 1,
seconds per group. ``--mismatch`` and ``--warp`` put ``benchmarks.peers_synth``'s model/photo
mismatch into the photographs (off by default: the benchmark's reference numbers have none).
``--single-views`` refines each view of a scene alone, a one-view group (the single camera's weak
depth; the scenes' starts as with the groups), and times one view.
"""
from __future__ import annotations

import argparse
import dataclasses
import time
from pathlib import Path

import numpy as np

from benchmarks.common import NAMES, RESULTS, write_json
from mirefine.core.environment import environment


def parse_settings(pairs) -> tuple[dict, dict]:
    """``--set`` pairs split into RefineConfig and ImageTermsConfig fields (values typed like the
    field's default)."""
    from mirefine.refine.config import ImageTermsConfig, RefineConfig

    top, image = {}, {}
    fields_top = {f.name: f for f in dataclasses.fields(RefineConfig)}
    fields_image = {f.name: f for f in dataclasses.fields(ImageTermsConfig)}
    for pair in pairs or []:
        name, _, value = pair.partition("=")
        if name in fields_image:
            kind = type(getattr(ImageTermsConfig(), name))
            image[name] = value.lower() in ("1", "true", "yes") if kind is bool else kind(value)
        elif name in fields_top:
            top[name] = type(getattr(RefineConfig(), name))(value)
        else:
            raise SystemExit(f"--set {pair}: no field {name!r} in RefineConfig or ImageTermsConfig")
    return top, image


def load_scenes(models, obj_id: int, count: int, views: int, cache: Path | None):
    """The scenes of ``obj_id`` from ``cache`` (or drawn and kept there)."""
    from mirefine.core.geometry import Intrinsics
    from mirefine.synth.multiview_scenes import SyntheticGroup, multiview_scenes

    path = None if cache is None else Path(cache) / f"obj_{obj_id:06d}_{count}x{views}.npz"
    if path is not None and path.is_file():
        z = np.load(path)
        return [SyntheticGroup(obj_id, z["rgb"][k], tuple(Intrinsics.from_matrix(K, z["rgb"].shape[3], z["rgb"].shape[2])
                                                          for K in z["K"][k]),
                               z["w2c"][k], z["m2w"][k], z["visible"][k]) for k in range(len(z["rgb"]))]
    groups = multiview_scenes(models, obj_id, count, views)
    if path is not None:
        from mirefine.core.io import atomic_path

        path.parent.mkdir(parents=True, exist_ok=True)
        with atomic_path(path) as tmp:
            with open(tmp, "wb") as fh:
                np.savez_compressed(fh, rgb=np.stack([g.rgb for g in groups]),
                                    K=np.stack([[k.matrix for k in g.intrinsics] for g in groups]),
                                    w2c=np.stack([g.world_to_camera for g in groups]),
                                    m2w=np.stack([g.model_to_world for g in groups]),
                                    visible=np.stack([g.visible for g in groups]))
    return groups


def main() -> None:
    from benchmarks.common import default_lmo

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--lmo", type=Path, default=default_lmo(), help="the LM-O folder (its models)")
    ap.add_argument("--objects", type=int, nargs="+", default=sorted(NAMES))
    ap.add_argument("--scenes", type=int, default=5)
    ap.add_argument("--views", type=int, default=4)
    ap.add_argument("--scales", type=float, nargs="+", default=[0.5, 1.0, 2.0, 3.0])
    ap.add_argument("--seed", type=int, default=0, help="seeds the starts' errors")
    ap.add_argument("--set", action="append", metavar="FIELD=VALUE", help="a refiner setting (repeatable)")
    ap.add_argument("--mismatch", type=float, default=0.0, metavar="F", help="peers_synth's --mismatch (0: none)")
    ap.add_argument("--warp", type=float, default=0.0, metavar="PX", help="peers_synth's --warp (0: none)")
    ap.add_argument("--cache", type=Path, default=None, help="keep and reuse the rendered scenes here")
    ap.add_argument("--single-views", action="store_true", help="refine each view alone (one-view groups)")
    ap.add_argument("--out", type=Path, default=RESULTS / "image_synth.json")
    args = ap.parse_args()

    import torch

    torch.set_num_threads(1)
    from mirefine.data.bop import BopModels
    from mirefine.eval.metrics import add, adi
    from mirefine.models.symmetry import symmetries_for
    from mirefine.refine import MultiViewRefiner, RefineConfig
    from mirefine.refine.config import ImageTermsConfig
    from mirefine.refine.image_refine import start_candidates
    from mirefine.refine.types import View
    from benchmarks.peers_synth import photographs
    from mirefine.synth.estimator_errors import EstimatorErrors

    top, image = parse_settings(args.set)
    config = RefineConfig(loss="image", image=ImageTermsConfig(**image), **top)
    models = BopModels(args.lmo / "models")
    rows, t0 = [], time.perf_counter()
    for obj_id in args.objects:
        info, model = models.info[obj_id], models.load(obj_id)
        symmetries = symmetries_for(info, config.symmetry_steps)
        f = adi if info.is_symmetric else add
        scenes = load_scenes(models, obj_id, args.scenes, args.views, args.cache)
        refiner = MultiViewRefiner(model, config, symmetries=symmetries)
        photos = [photographs(g, model, args.mismatch, args.warp, args.seed, obj_id, k) for k, g in enumerate(scenes)]

        def error(P, T):
            return f(P[:3, :3], P[:3, 3], T[:3, :3], T[:3, 3], model.vertices) / model.diameter

        for scale in args.scales:
            own, cons, refined, times = [], [], [], []
            for k, g in enumerate(scenes):
                truth = {v: g.model_to_camera(v) for v in range(len(g.rgb))}
                rng = np.random.default_rng([args.seed, obj_id, k])
                starts = EstimatorErrors(scale=scale).estimates(truth, model.center, model.diameter, rng)
                rgb = photos[k]
                views = [View(None, None, g.intrinsics[v], g.world_to_camera[v], starts[v], name=v, rgb=rgb[v])
                         for v in truth]
                if args.single_views:
                    alone = [refiner.refine([view]) for view in views]
                    poses = [r.poses[0] for r in alone]
                    times += [r.timings["total"] for r in alone]
                else:
                    res = refiner.refine(views)
                    poses = res.poses
                    times.append(res.timings["total"])
                world = {v: np.linalg.inv(g.world_to_camera[v]) @ starts[v] for v in truth}
                _, M = start_candidates(world, model.center, model.diameter, symmetries)[0]
                own += [error(starts[v], truth[v]) for v in truth]
                cons += [error(g.world_to_camera[v] @ M, truth[v]) for v in truth]
                refined += [error(poses[v], truth[v]) for v in truth]
            row = {"obj_id": obj_id, "name": NAMES.get(obj_id, str(obj_id)), "scale": scale,
                   "start": 100 * float(np.mean(np.array(own) < 0.1)),
                   "consensus": 100 * float(np.mean(np.array(cons) < 0.1)),
                   "refined": 100 * float(np.mean(np.array(refined) < 0.1)),
                   "median_add_pct": 100 * float(np.median(refined)), "s_per_group": float(np.median(times))}
            rows.append(row)
            print(f"obj {obj_id:>2} {row['name']:<12} x{scale:g}: start {row['start']:5.1f}  consensus "
                  f"{row['consensus']:5.1f}  refined {row['refined']:5.1f}  median ADD {row['median_add_pct']:.2f}%  "
                  f"{row['s_per_group']:.2f} s/group", flush=True)
    summary = {}
    for scale in args.scales:
        sel = [r for r in rows if r["scale"] == scale]
        summary[f"x{scale:g}"] = {k: float(np.mean([r[k] for r in sel])) for k in
                                  ("start", "consensus", "refined", "median_add_pct", "s_per_group")}
    print(f"\nmean over {len(args.objects)} objects, {args.scenes} scenes of {args.views} views"
          + (" (each view refined alone):" if args.single_views else ":"))
    print(f"{'scale':<8}{'start':>10}{'consensus':>11}{'refined':>10}{'median ADD %':>14}{'s/group':>9}")
    for name, s in summary.items():
        print(f"{name:<8}{s['start']:>10.1f}{s['consensus']:>11.1f}{s['refined']:>10.1f}{s['median_add_pct']:>14.2f}"
              f"{s['s_per_group']:>9.2f}")
    write_json(args.out, {"benchmark": "image_synth", "objects": args.objects, "scenes": args.scenes,
                          "views": args.views, "single_views": args.single_views, "settings": args.set or [], "mismatch": args.mismatch,
                          "warp": args.warp, "summary": summary, "rows": rows,
                          "wall_s": time.perf_counter() - t0, "environment": environment()})
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
