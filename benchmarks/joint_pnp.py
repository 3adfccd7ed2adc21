"""The joint multi-view PnP alone (no rendering, no refinement) against each view's own PnP, on
real LM-O predictions kept by ``benchmarks.real_lmo --pred-cache DIR``:

    python -m benchmarks.joint_pnp --pred-cache data/pred_cache [--objects ...] [--seeds 0 1 2]

Groups of ``--views`` random views (the refiner's grouping, relative cameras from the object's
ground truth as in the paper); ADD(-S) < 10% of the diameter over all annotated instances.
Columns: ``PnP`` (each view alone), ``joint`` (one pose per group from every view's main
prediction), ``joint+cand`` (each view may count with another of its detection candidates),
``joint+group`` (also with the crop around the group's voted centre, :mod:`mirefine.nets.group_detect`;
needs the heatmaps that prediction files keep and ``--checkpoint``'s network for the crops),
``joint+group+recrop`` (then each view cropped again where that pose puts the object and the joint
PnP once more, as the refiner does: ``RefineConfig.recrop``; this is the refiner's start candidate).
"""
from __future__ import annotations

import argparse
import time
from dataclasses import asdict, replace
from pathlib import Path

import numpy as np

from benchmarks.common import NAMES, RESULTS, add_cached_group_arguments, add_group_detect_options
from benchmarks.common import cached_predictions, write_json
from mirefine.eval.metrics import success_rate


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_cached_group_arguments(ap)
    ap.add_argument("--iterations", type=int, default=None, help="MultiViewPnPConfig.iterations (default: its default)")
    ap.add_argument("--max-points", type=int, default=None, help="MultiViewPnPConfig.max_points_per_view")
    ap.add_argument("--checkpoint", type=Path, default=None, help="network for the group crops (default: bundled)")
    ap.add_argument("--no-group", action="store_true", help="leave out the joint+group columns")
    group_flags = add_group_detect_options(ap)
    ap.add_argument("--out", type=Path, default=RESULTS / "joint_pnp.json")
    args = ap.parse_args()

    from mirefine.core.geometry import invert_rigid
    from mirefine.data.bop import BopModels, BopScene
    from mirefine.data.predictions import (
        crop_to_image,
    )
    from mirefine.init.multiview_pnp import MultiViewPnPConfig, multiview_pnp
    from mirefine.init.pnp import PnPConfig, pnp_from_nocs
    from mirefine.models.symmetry import symmetries_for
    from mirefine.nets.checkpoint import BUNDLED_CHECKPOINT, load_network
    from mirefine.nets.group_detect import GroupDetector
    from mirefine.refine.grouping import group_views

    config = MultiViewPnPConfig()
    if args.iterations is not None:
        config = replace(config, iterations=args.iterations)
    if args.max_points is not None:
        config = replace(config, max_points_per_view=args.max_points)
    models = BopModels(args.lmo / "models")
    scene = BopScene(args.lmo / "test" / "000002")
    table, t0 = {}, time.perf_counter()
    net = None if args.no_group else load_network(args.checkpoint or BUNDLED_CHECKPOINT)
    group_config = group_flags.build(args)
    columns = ["joint", "joint+cand"] + ([] if args.no_group else ["joint+group", "joint+group+recrop"])
    for o in args.objects:
        info, model = models.info[o], models.load(o)
        gts, preds = cached_predictions(args.pred_cache, scene, o)
        frames = list(preds)
        own = {}
        for i in frames:
            if preds[i].mask.any():
                r = pnp_from_nocs(preds[i].nocs, preds[i].mask, model, scene.cameras[i].intrinsics, PnPConfig())
                if r.ok:
                    own[i] = r.pose
        w2c = {i: gts[i].model_to_camera for i in frames}
        sym = symmetries_for(info, 36)
        row = {"PnP": success_rate(own, gts, model, info.is_symmetric)}
        detector = None if net is None else GroupDetector(net, o, model.diameter, scene.load_rgb, group_config)
        w, h = scene.image_size
        for name in columns:
            vals, seconds = [], []
            for seed in args.seeds:
                est = {}
                for g in group_views(np.stack([w2c[i] for i in frames]), args.views, "random", seed):
                    ids = [frames[k] for k in g]
                    t = time.perf_counter()
                    intr = [scene.cameras[i].intrinsics for i in ids]
                    cands = [preds[i].candidates() if name != "joint" else [] for i in ids]
                    if name.startswith("joint+group"):
                        _, crops = detector(ids, [preds[i].detect_prob for i in ids], intr, [w2c[i] for i in ids])
                        cands = [c + [crop_to_image(*g, w, h) for g in view] for c, view in zip(cands, crops)]
                    hyps = [invert_rigid(w2c[i]) @ own[i] for i in ids if i in own]

                    def joint(extra=()):
                        return multiview_pnp([preds[i].nocs for i in ids], [preds[i].mask for i in ids], intr,
                                             [w2c[i] for i in ids], model, replace(config, seed=seed),
                                             hyps + list(extra), cands, sym)
                    r = joint()
                    if name == "joint+group+recrop" and r.ok:          # as the refiner's RefineConfig.recrop does
                        for k, i in enumerate(ids):
                            P = w2c[i] @ r.pose
                            c = detector.predict_at(i, intr[k], P[:3, :3] @ model.center + P[:3, 3])
                            if c is not None:
                                cands[k] = cands[k] + [crop_to_image(*c, w, h)]
                        r = joint([r.pose])
                    seconds.append(time.perf_counter() - t)
                    if r.ok:
                        est.update({i: w2c[i] @ r.pose for i in ids})
                vals.append(success_rate(est, gts, model, info.is_symmetric))
            row[name] = float(np.mean(vals))
            row[name + "_s_per_group"] = float(np.median(seconds))
        table[o] = row
        print(f"obj {o:>2} {NAMES.get(o, ''):<12} PnP {row['PnP']:5.1f}  "
              + "  ".join(f"{c} {row[c]:5.1f} ({row[c + '_s_per_group']:.2f} s/group)" for c in columns), flush=True)
    mean = {k: float(np.mean([r[k] for r in table.values()])) for k in ["PnP"] + columns}
    print("mean             " + "  ".join(f"{k} {v:5.1f}" for k, v in mean.items()))
    doc = {"benchmark": "joint_pnp", "pred_cache": str(args.pred_cache), "config": asdict(config),
           "group_detect_config": asdict(group_config), "views": args.views, "seeds": args.seeds,
           "objects": table, "mean": mean, "seconds": time.perf_counter() - t0}
    print(f"wrote {write_json(args.out, doc)}")


if __name__ == "__main__":
    main()
