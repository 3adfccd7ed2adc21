"""Two losses side by side on the real LM-O frames, group by group: where they part, and whether the
photographs could tell (the analysis behind ``nocs+image``'s acceptance test).

    python -m benchmarks.loss_pairs --checkpoint checkpoints/lmo.pt --pred-cache DIR [--objects 9]
        [--seeds 0 1 2] [--losses nocs nocs+image] [--accept]

For each object, seed and loss the 4-view random groups of ``benchmarks.real_lmo`` (the same
predictions, multi-view detection and relative cameras from the ground truth) are refined twice:
with no step (the start contest's pick) and in full. Per group it records the start's and the
refined pose's median ADD(-S) (fraction of the diameter) and how many of its instances pass 10%,
whether the start was returned, and the image cost (the contest's, on crops framing each pose) at
the start and at the refined pose. It prints the groups whose success differs between the start
and the refined pose or between the losses, and writes every group to ``--out``.
``--accept`` runs ``nocs+image`` with its acceptance test (``ImageTermsConfig.accept``).
"""
from __future__ import annotations

import argparse
import copy
from dataclasses import replace
from pathlib import Path

import numpy as np

from benchmarks.common import RESULTS, add_lmo_arguments, write_json
from mirefine.core.environment import environment


def group_rows(models, scene, obj_id, loss_config, seeds, pred_dir, detector, image_cost) -> list:
    """One row per group and seed: the start's and the refined pose's errors and image costs."""
    from mirefine.eval.metrics import add, adi
    from mirefine.models.symmetry import symmetries_for
    from mirefine.pipelines.refine_scene import SceneRunConfig, refine_scene
    from mirefine.refine.refiner import MultiViewRefiner

    info, model = models.info[obj_id], models.load(obj_id)
    gts = scene.gt_of(obj_id)
    metric = adi if info.is_symmetric else add

    def error(T, im):
        g = gts[im].model_to_camera
        return float(metric(T[:3, :3], T[:3, 3], g[:3, :3], g[:3, 3], model.vertices)) / model.diameter

    refiner = MultiViewRefiner(model, loss_config, symmetries=symmetries_for(info, loss_config.symmetry_steps))
    start_only = copy.copy(refiner)
    start_only.config = replace(loss_config, iterations=0, keep_better=False)
    rows = []
    for seed in seeds:
        runs = {}
        for name, r in (("start", start_only), ("refined", refiner)):
            est, reps = refine_scene(models, scene, obj_id, SceneRunConfig(4, "random", seed, "gt"), config=r.config,
                                     pred_dir=pred_dir, refiner=r, im_ids=sorted(gts), group_detector=detector,
                                     log=lambda m: None)
            runs[name] = ({e.im_id: e.model_to_camera for e in est}, reps)
        for g, rep in enumerate(runs["refined"][1]):
            ims = [i for i in rep.im_ids if i in runs["start"][0] and i in runs["refined"][0]]
            row = {"obj_id": obj_id, "seed": seed, "group": g, "im_ids": rep.im_ids, "loss": rep.loss,
                   "kept_start": rep.kept_start, "acceptance": rep.acceptance}
            for name in ("start", "refined"):
                errs = [error(runs[name][0][i], i) for i in ims]
                row[f"{name}_median"] = float(np.median(errs)) if errs else None
                row[f"{name}_ok"] = int(sum(e < 0.1 for e in errs))
                row[f"{name}_cost"] = image_cost(model, gts, ims, runs[name][0][ims[0]]) if ims else None
            row["missing"] = len(rep.im_ids) - len(ims)
            rows.append(row)
    return rows


def image_costs(scene, config):
    """``cost(model, gts, im_ids, pose)``: the image cost (``candidate_costs``, the contest's) of
    ``pose`` (model to the first image's camera) over the images ``im_ids``, related by the
    ground truth as in the refinement."""
    from mirefine.core.geometry import invert_rigid
    from mirefine.refine.image_refine import candidate_costs
    from mirefine.refine.types import View
    from mirefine.render.backends import make_renderer

    cache = {}

    def cost(model, gts, ims, pose):
        key = (id(model), len(ims))
        if key not in cache:
            render_model = model.decimated(config.faces)
            cache[key] = (render_model, make_renderer(config.backend, render_model, config.render_size,
                                                      config.render_size))
        render_model, renderer = cache[key]
        first = gts[ims[0]].model_to_camera
        w2c = np.stack([gts[i].model_to_camera @ invert_rigid(first) for i in ims])
        views = [View(None, None, scene.cameras[i].intrinsics, w2c[k], rgb=scene.load_rgb(i), name=i)
                 for k, i in enumerate(ims)]
        c = float(candidate_costs(views, w2c, [np.asarray(pose)], renderer, render_model, config.render_size,
                                  config.image)[0])
        return c if np.isfinite(c) else None

    return cost


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_lmo_arguments(ap)
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    ap.add_argument("--pred-cache", type=Path, required=True,
                    help="the predictions of benchmarks.real_lmo's --pred-cache (made there when missing)")
    ap.add_argument("--losses", nargs=2, default=["nocs", "nocs+image"], choices=("nocs", "nocs+image"))
    ap.add_argument("--accept", action="store_true", help="nocs+image with ImageTermsConfig.accept")
    ap.add_argument("--out", type=Path, default=RESULTS / "loss_pairs.json")
    args = ap.parse_args()

    import torch

    torch.set_num_threads(1)
    from mirefine.data.bop import BopModels, BopScene
    from mirefine.nets.checkpoint import load_network
    from mirefine.nets.group_detect import GroupDetectConfig, GroupDetector
    from mirefine.nets.inference import PredictConfig
    from mirefine.pipelines.real_frames import PredictionCache, evaluate_real_frames
    from mirefine.refine.config import ImageTermsConfig, RefineConfig

    models = BopModels(args.lmo / "models")
    scene = BopScene(args.lmo / "test" / "000002")
    pcfg = PredictConfig()
    cache = PredictionCache(args.pred_cache, args.checkpoint, pcfg)
    missing = [o for o in args.objects if not cache.boxes_path(o).is_file()]
    if missing:                               # predict (and keep) through real_lmo's own path
        evaluate_real_frames(models, scene, args.checkpoint, missing, seeds=[0], predict_config=pcfg,
                             pred_cache=args.pred_cache, runs=[])
    pred_dir = cache.open()
    net = load_network(args.checkpoint)
    configs = {loss: RefineConfig(loss=loss, image=ImageTermsConfig(accept=args.accept)) for loss in args.losses}
    cost = image_costs(scene, RefineConfig())
    rows = []
    for obj_id in args.objects:
        detector = GroupDetector(net, obj_id, models.info[obj_id].diameter, scene.load_rgb, predict_config=pcfg,
                                 config=GroupDetectConfig())
        per_loss = {loss: group_rows(models, scene, obj_id, cfg, args.seeds, pred_dir, detector, cost)
                    for loss, cfg in configs.items()}
        a, b = args.losses
        print(f"\nobject {obj_id}: groups that differ (ok instances start -> refined; image cost start -> refined)")
        for ra, rb in zip(per_loss[a], per_loss[b]):
            if len({ra["start_ok"], ra["refined_ok"], rb["start_ok"], rb["refined_ok"]}) > 1:
                print(f"  seed {ra['seed']} group {ra['group']:>2}  " + "  |  ".join(
                    f"{r['loss']}: {r['start_ok']}->{r['refined_ok']} ok, err {r['start_median']:.3f}->"
                    f"{r['refined_median']:.3f}, cost {_f(r['start_cost'])}->{_f(r['refined_cost'])}"
                    f"{' kept start' if r['kept_start'] else ''}" for r in (ra, rb)))
        for loss in args.losses:
            rs = per_loss[loss]
            n = sum(len(r["im_ids"]) for r in rs)
            print(f"  {loss:<11} start {100 * sum(r['start_ok'] for r in rs) / n:5.1f}  refined "
                  f"{100 * sum(r['refined_ok'] for r in rs) / n:5.1f}  (% of {n} instances over the seeds)")
            rows += rs
    write_json(args.out, {"benchmark": "loss_pairs", "losses": args.losses, "accept": args.accept,
                          "seeds": args.seeds, "rows": rows, "environment": environment()})
    print(f"wrote {args.out}")


def _f(x) -> str:
    return "n/a" if x is None else f"{x:.3f}"


if __name__ == "__main__":
    main()
