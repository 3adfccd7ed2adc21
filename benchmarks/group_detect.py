"""How often the multi-view detection vote finds the object, against each view's own detector, on
real LM-O predictions kept by ``benchmarks.real_lmo --pred-cache DIR`` (which hold the heatmaps):

    python -m benchmarks.group_detect --pred-cache data/pred_cache [--objects ...] [--seeds 0 1 2]

Groups of ``--views`` random views (the refiner's grouping; relative cameras from the object's
ground truth, as in the paper). A view is a **hit** when the object's centre as the method places
it projects within a quarter of the projected diameter of the true centre's projection. Columns:
``winner`` (the detector's chosen box's centre), ``any candidate`` (the winner or one of the kept
candidates), ``vote`` (the voted 3D centre; it must also have the depth within 20%), ``any centre``
(one of the ``GroupDetectConfig.hypotheses`` voted centres; ``--group-hypotheses 3``). No
network runs: the vote uses the heatmaps only.
"""
from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from benchmarks.common import NAMES, RESULTS, add_cached_group_arguments, add_group_detect_options
from benchmarks.common import cached_predictions, write_json


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_cached_group_arguments(ap)
    group_flags = add_group_detect_options(ap)
    ap.add_argument("--out", type=Path, default=RESULTS / "group_detect.json")
    args = ap.parse_args()

    from dataclasses import asdict

    from mirefine.core.crop import crop_around_mask
    from mirefine.core.errors import InputError
    from mirefine.data.bop import BopModels, BopScene
    from mirefine.nets.group_detect import vote_centers
    from mirefine.refine.grouping import group_views

    config = group_flags.build(args)
    models = BopModels(args.lmo / "models")
    scene = BopScene(args.lmo / "test" / "000002")
    table, t0, seconds = {}, time.perf_counter(), []
    for o in args.objects:
        model = models.load(o)
        gts, preds = cached_predictions(args.pred_cache, scene, o)
        frames = list(preds)
        if any(p.detect_prob is None for p in preds.values()):
            raise InputError(f"{args.pred_cache}: prediction files without detect_prob (made before heatmaps were kept)")
        truth, radius = {}, {}
        for i in frames:
            T, K = gts[i].model_to_camera, scene.cameras[i].intrinsics
            c = T[:3, :3] @ model.center + T[:3, 3]
            truth[i] = (np.array([K.fx * c[0] / c[2] + K.cx, K.fy * c[1] / c[2] + K.cy]), c[2])
            radius[i] = 0.25 * K.fx * model.diameter / c[2]

        def near(i, uv) -> bool:
            return bool(np.linalg.norm(np.asarray(uv) - truth[i][0]) < radius[i])

        def box_centre(mask):
            crop = crop_around_mask(mask, 8, 0.0)
            return None if crop is None else (crop.x0 + crop.side / 2, crop.y0 + crop.side / 2)

        winner, anyc = {}, {}
        for i in frames:
            centres = [box_centre(preds[i].mask)] + [box_centre(m) for _, m in preds[i].candidates()]
            winner[i] = centres[0] is not None and near(i, centres[0])
            anyc[i] = any(c is not None and near(i, c) for c in centres)
        w2c = {i: gts[i].model_to_camera for i in frames}
        hits = {"winner": [], "any candidate": [], "vote": [], "any centre": []}
        for seed in args.seeds:
            for g in group_views(np.stack([w2c[i] for i in frames]), args.views, "random", seed):
                ids = [frames[k] for k in g]
                t = time.perf_counter()
                found = vote_centers([preds[i].detect_prob for i in ids], [scene.cameras[i].intrinsics for i in ids],
                                  [w2c[i] for i in ids], model.diameter, config)
                seconds.append(time.perf_counter() - t)
                for k, i in enumerate(ids):
                    hits["winner"].append(winner[i])
                    hits["any candidate"].append(anyc[i])
                    oks = []
                    for det in found:
                        ok = False
                        if det.boxes[k] is not None:
                            x0, y0, x1, y1 = det.boxes[k]
                            c = w2c[i][:3, :3] @ det.center + w2c[i][:3, 3]
                            ok = near(i, (0.5 * (x0 + x1), 0.5 * (y0 + y1))) and abs(c[2] - truth[i][1]) < 0.2 * truth[i][1]
                        oks.append(ok)
                    hits["vote"].append(bool(oks) and oks[0])
                    hits["any centre"].append(any(oks))
        table[o] = {k: 100.0 * float(np.mean(v)) for k, v in hits.items()}
        print(f"obj {o:>2} {NAMES.get(o, ''):<12} " + "  ".join(f"{k} {v:5.1f}" for k, v in table[o].items()), flush=True)
    mean = {k: float(np.mean([r[k] for r in table.values()])) for k in hits}
    print("mean             " + "  ".join(f"{k} {v:5.1f}" for k, v in mean.items())
          + f"   (vote: {np.median(seconds):.2f} s per group, median)")
    doc = {"benchmark": "group_detect", "pred_cache": str(args.pred_cache), "config": asdict(config),
           "views": args.views, "seeds": args.seeds, "objects": table, "mean": mean,
           "vote_s_per_group": float(np.median(seconds)), "seconds": time.perf_counter() - t0}
    print(f"wrote {write_json(args.out, doc)}")


if __name__ == "__main__":
    main()
