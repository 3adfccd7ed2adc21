"""Image-only refinement on the real LM-O frames (no network): success from a single-view RGB
estimator's starting poses, per object, beside the starts and their multi-view consensus.

    python -m benchmarks.image_lmo [--objects 1 5 6 8 9 10 11 12] [--seeds 0 1 2] [--views 1 2 4]
        [--scales 0.5 1 2] [--noise] [--time-nocs] [--truth-check] [--set FIELD=VALUE ...]
        [--out benchmarks/results/image_lmo.json]

The starts are the frames' ground truth with the errors of :class:`mirefine.synth.estimator_errors.
EstimatorErrors` (its docstring has the model), drawn per object and seed with
``default_rng(100 * seed + obj_id)`` (the draws its defaults were calibrated on) and written as a
BOP results CSV, so the refinement runs the same path as ``mirefine refine --loss image --init
START.csv`` (:func:`refine_scene`). Random groups of the seed; relative cameras from the object's ground truth (the paper's protocol), with
``--noise`` also perturbed by 2 degrees and 2% of the diameter. Columns: ``start`` the starts'
own success, ``consensus`` the group's consensus of its starts carried into every view (4 views),
``DR1`` / ``DR2`` / ``DR4`` the refined success with 1, 2, 4 views; the median ADD(-S) of DR4 in %
of the diameter; seconds per 4-view group. ``--time-nocs`` also times ``--loss nocs`` per 4-view
group on corrupted ground-truth predictions (``benchmarks.refine_lmo``'s), in the same run;
``--truth-check`` counts the 4-view groups whose image cost is higher at the ground truth than at
the refined pose (:func:`truth_costs_higher`).
"""
from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np

from benchmarks.common import NAMES, RESULTS, default_lmo, write_json
from mirefine.core.environment import environment

NOISE = (2.0, 0.02)          # relative-pose noise of --noise: degrees, fraction of the diameter


def ratio_errors(poses: dict, gts: dict, model, symmetric: bool) -> dict:
    """``{im_id: ADD (ADD-S when symmetric) / diameter}`` of ``poses`` against ``gts``."""
    from mirefine.eval.metrics import add, adi

    f = adi if symmetric else add
    return {i: f(P[:3, :3], P[:3, 3], gts[i].model_to_camera[:3, :3], gts[i].model_to_camera[:3, 3],
                 model.vertices) / model.diameter for i, P in poses.items() if i in gts}


def consensus_poses(starts: dict, groups: list, world_to_camera: dict, model, symmetries) -> dict:
    """Each image's pose by its group's consensus of the starts (:func:`start_candidates`' first)."""
    from mirefine.core.geometry import invert_rigid
    from mirefine.refine.image_refine import start_candidates

    out = {}
    for ids in groups:
        world = {k: invert_rigid(world_to_camera[i]) @ starts[i] for k, i in enumerate(ids) if i in starts}
        _, M = start_candidates(world, model.center, model.diameter, symmetries)[0]
        out.update({i: world_to_camera[i] @ M for i in ids})
    return out


def truth_costs_higher(refiner, scene, groups: list, poses: dict, gts: dict, world_to_camera: dict) -> list:
    """Per group whether the image cost (the final edge scale, linearized at each pose) is higher at
    the ground truth than at the refined pose, both on the crops framing the refined pose: where it
    is, the photographs' edges and colours do not pin the true pose, and no descent would find it."""
    import torch

    from mirefine.core.geometry import Cameras, invert_rigid
    from mirefine.refine.image_terms import ImageTerms
    from mirefine.refine.types import View

    cfg = refiner.config.image
    out = []
    for ids in groups:
        if not all(i in poses for i in ids):
            continue
        rel = np.stack([world_to_camera[i] @ invert_rigid(world_to_camera[ids[0]]) for i in ids])
        views = [View(None, None, scene.cameras[i].intrinsics, world_to_camera[i], name=i, rgb=scene.load_rgb(i))
                 for i in ids]
        terms = ImageTerms.for_views(views, [poses[i] for i in ids], refiner.renderer, refiner.render_model,
                                     refiner.config.render_size, cfg)
        cams = Cameras(terms.photos.intrinsics, rel)
        cost = []
        with torch.no_grad():
            for T in (gts[ids[0]].model_to_camera, poses[ids[0]]):
                Tt = torch.as_tensor(T)
                cost.append(float(terms.evaluate(Tt, cams, terms.linearize(Tt, cams), cfg.edge_scale_end).total))
        out.append(bool(cost[0] > cost[1]))
    return out


def success(errors: dict, gts: dict) -> float:
    return 100.0 * float(np.mean([errors.get(i, np.inf) < 0.1 for i in gts]))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--lmo", type=Path, default=default_lmo())
    ap.add_argument("--objects", type=int, nargs="+", default=sorted(NAMES))
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    ap.add_argument("--views", type=int, nargs="+", default=[1, 2, 4], help="DR columns (4 is always run)")
    ap.add_argument("--scales", type=float, nargs="+", default=[1.0],
                    help="error magnitudes (x EstimatorErrors' defaults); DR1/DR2 only at 1")
    ap.add_argument("--noise", action="store_true", help="also 4 views with relative-pose noise (2 deg, 2%%)")
    ap.add_argument("--time-nocs", action="store_true", help="also time --loss nocs per 4-view group")
    ap.add_argument("--truth-check", action="store_true",
                    help="also count the 4-view groups whose image cost is higher at the ground truth than at the "
                         "refined pose")
    ap.add_argument("--set", action="append", metavar="FIELD=VALUE",
                    help="a refiner setting (repeatable; as benchmarks.image_synth's --set)")
    ap.add_argument("--out", type=Path, default=RESULTS / "image_lmo.json")
    args = ap.parse_args()

    import torch

    torch.set_num_threads(1)
    from mirefine.data.bop import BopModels, BopScene
    from mirefine.data.results import PoseEstimate, write_results
    from mirefine.data.starts import starting_poses
    from mirefine.models.symmetry import symmetries_for
    from mirefine.pipelines.refine_scene import SceneRunConfig, plan_scene, refine_scene
    from mirefine.refine import MultiViewRefiner, RefineConfig
    from mirefine.synth.estimator_errors import EstimatorErrors

    models = BopModels(args.lmo / "models")
    scene = BopScene(args.lmo / "test" / "000002")
    from benchmarks.image_synth import parse_settings
    from mirefine.refine.config import ImageTermsConfig

    top, image = parse_settings(args.set)
    config = RefineConfig(**{"loss": "image", **top}, image=ImageTermsConfig(**image))
    views = sorted(set(args.views) | {4})
    rows, t0 = [], time.perf_counter()
    quiet = dict(log=lambda m: None)
    with tempfile.TemporaryDirectory() as tmp:
        for obj_id in args.objects:
            info, model = models.info[obj_id], models.load(obj_id)
            symmetries = symmetries_for(info, config.symmetry_steps)
            gts = scene.gt_of(obj_id)
            truth = {i: gts[i].model_to_camera for i in sorted(gts)}
            refiner = MultiViewRefiner(model, config, symmetries=symmetries)
            for scale in args.scales:
                for seed in args.seeds:
                    rng = np.random.default_rng(100 * seed + obj_id)         # the calibration's draws
                    est = EstimatorErrors(scale=scale).estimates(truth, model.center, model.diameter, rng)
                    csv = Path(tmp) / f"starts_{obj_id}_{seed}_{scale:g}.csv"
                    write_results(csv, [PoseEstimate(scene.scene_id, i, obj_id, 1.0, P[:3, :3], P[:3, 3], -1)
                                        for i, P in sorted(est.items())], overwrite=True)
                    starts = starting_poses(csv, models, scene, obj_id, **quiet)
                    row = {"obj_id": obj_id, "name": NAMES[obj_id], "scale": scale, "seed": seed,
                           "start": success(ratio_errors(starts, gts, model, info.is_symmetric), gts)}
                    settings = [(v, 0.0, 0.0) for v in (views if scale == 1.0 else [4])]
                    if args.noise and scale == 1.0:
                        settings.append((4, *NOISE))
                    for v, rot, trans in settings:
                        run = SceneRunConfig(v, "random", seed, "gt", rel_noise_rot=rot, rel_noise_trans=trans)
                        t = time.perf_counter()
                        est_v, reports = refine_scene(models, scene, obj_id, run, refiner=refiner, init_poses=starts,
                                                      pred_dir=tmp, **quiet)
                        err = ratio_errors({e.im_id: e.model_to_camera for e in est_v}, gts, model, info.is_symmetric)
                        key = f"DR{v}" + (" noise" if rot else "")
                        row[key] = success(err, gts)
                        if v == 4 and not rot:
                            plan = plan_scene(scene, obj_id, run, tmp, starts=starts, **quiet)
                            cons = consensus_poses(starts, plan.groups, plan.world_to_camera, model, symmetries)
                            row["consensus"] = success(ratio_errors(cons, gts, model, info.is_symmetric), gts)
                            row["median_add_pct"] = 100.0 * float(np.median([err.get(i, np.inf) for i in gts]))
                            row["s_per_group"] = float(np.median([r.time_s + r.init_time_s for r in reports]))
                            row["winners"] = [r.contest["winner"] if r.contest else None for r in reports]
                            if args.truth_check:
                                higher = truth_costs_higher(refiner, scene, plan.groups,
                                                            {e.im_id: e.model_to_camera for e in est_v}, gts,
                                                            plan.world_to_camera)
                                row["truth_cost_higher"] = [int(np.sum(higher)), len(higher)]
                            row["wall_s"] = time.perf_counter() - t
                    rows.append(row)
                    print(f"obj {obj_id:>2} {NAMES[obj_id]:<12} x{scale:g} seed {seed}: " +
                          "  ".join(f"{k} {row[k]:.1f}" for k in ("start", "consensus", *[f"DR{v}" for v in views],
                                                                  "DR4 noise", "median_add_pct", "s_per_group")
                                    if k in row), flush=True)
        nocs_time = _time_nocs(models, scene, args.objects, tmp) if args.time_nocs else None

    def mean_of(scale, key):
        vals = [r[key] for r in rows if r["scale"] == scale and key in r]
        return float(np.mean(vals)) if vals else None

    keys = ["start", "consensus", *[f"DR{v}" for v in views], "DR4 noise", "median_add_pct", "s_per_group"]
    summary = {f"x{s:g}": {k: mean_of(s, k) for k in keys if mean_of(s, k) is not None} for s in args.scales}
    per_object = {}
    for obj_id in args.objects:
        sel = [r for r in rows if r["obj_id"] == obj_id and r["scale"] == 1.0]
        if sel:
            per_object[NAMES[obj_id]] = {k: float(np.mean([r[k] for r in sel])) for k in keys if k in sel[0]}
    print("\nmean over objects and seeds (success %, median ADD % of the diameter, s per 4-view group):")
    print(f"{'':<8}" + "".join(f"{k:>16}" for k in keys))
    for name, vals in summary.items():
        print(f"{name:<8}" + "".join(f"{vals[k]:>16.2f}" if k in vals else f"{'':>16}" for k in keys))
    if nocs_time is not None:
        print(f"--loss nocs on corrupted ground-truth predictions: {nocs_time:.2f} s per 4-view group (median)")
    write_json(args.out, {"benchmark": "image_lmo", "objects": args.objects, "seeds": args.seeds, "scales": args.scales,
                          "settings": args.set or [],
                          "noise": list(NOISE) if args.noise else None, "summary": summary, "per_object": per_object,
                          "nocs_s_per_group": nocs_time, "rows": rows, "wall_s": time.perf_counter() - t0,
                          "environment": environment()})
    print(f"wrote {args.out}")


def _time_nocs(models, scene, objects, tmp) -> float:
    """Median seconds per 4-view group of ``--loss nocs`` on corrupted ground-truth predictions."""
    from mirefine.pipelines.refine_scene import SceneRunConfig, refine_scene
    from mirefine.synth.corrupted_gt import corrupted_gt_predictions

    pred_dir = Path(tmp) / "pred"
    corrupted_gt_predictions(models, scene, Path(tmp) / "gt", pred_dir, seed=0)
    times = []
    for obj_id in objects:
        _, reports = refine_scene(models, scene, obj_id, SceneRunConfig(4, "random", 0, "gt"), pred_dir=pred_dir,
                                  log=lambda m: None)
        times += [r.time_s + r.init_time_s for r in reports]
    return float(np.median(times))


if __name__ == "__main__":
    main()
