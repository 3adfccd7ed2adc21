"""Real-image evaluation of a trained network on the 50 LM-O frames: detection recall, mask IoU,
NOCS error, and ADD(-S) success of PnP only and DR1 / DR2 / DR4 (the paper's Occlusion table).

    python benchmarks/real_lmo.py --checkpoint checkpoints/lmo.pt [--objects ...] [--seeds 0 1 2]

Predictions come from the network alone (``mirefine predict``: no ground truth read); the
ground truth is used only to score them and, as in the paper, for the relative camera
transforms of the groups. Success counts every annotated instance (a missed detection is a
failure); the paper's detected-only figure (box IoU >= 0.5) is reported beside it. DR4 is
averaged over the grouping seeds for random groups and also given for closest / furthest groups.
"""
from __future__ import annotations

import argparse
import copy
import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))
from benchmarks.common import (  # noqa: E402
    NAMES,
    add_group_detect_arguments,
    add_lmo_arguments,
    add_predict_arguments,
    checkpoint_label,
    environment,
    group_detect_config_from,
    library_versions,
    pnp_poses,
    predict_config_from,
    success_rate,
    write_json,
)

#: The paper's Occlusion table (LM-O, synthetic training, correctly detected objects): mean ADD
#: success of its pipeline without refinement ("PnP"), DR1, and random / closest / furthest groups.
PAPER_LMO = {"PnP": 27.0, "DR1": 28.9, "DR2": 60.41, "DR4": 74.82, "DR4_closest": 65.22, "DR4_furthest": 75.93}
#: The same table per object: (no refinement, DR4 random).
PAPER_LMO_OBJECTS = {1: (26.1, 79.81), 5: (37.8, 88.05), 6: (6.3, 41.82), 8: (43.7, 98.67), 9: (23.4, 87.01),
                     10: (22.7, 43.08), 11: (43.0, 75.57), 12: (12.9, 84.51)}
KEYS = ["recall", "mask_iou", "PnP", "DR1", "DR2", "DR4_start", "DR4", "DR4_closest", "DR4_furthest", "PnP_detected", "DR4_detected"]
#: The refinement runs (columns) of a row, each with a ``_detected`` twin.
RUNS = ("DR1", "DR2", "DR4_start", "DR4", "DR4_closest", "DR4_furthest")


def evaluate(models, scene, checkpoint, objects, seeds=(0, 1, 2), im_ids=None, gt_dir=None, log=print,
             predict_config=None, refine_config=None, pred_cache=None, group_detect: bool = True, runs=None,
             group_config=None) -> dict:
    """Per-object rows (see the module docstring) for the frames ``im_ids`` (default all);
    ``predict_config``: the :class:`PredictConfig` of the predictions (default: its defaults);
    ``refine_config``: the :class:`RefineConfig` (default: its defaults); ``pred_cache``: a
    folder that keeps the predictions (and detected boxes) for a later run with the same
    checkpoint, predict settings and library versions (checked against its ``cache.json``);
    ``group_detect``: offer the joint PnP each view's crop around the group's voted centre
    (:mod:`mirefine.nets.group_detect`), with ``group_config`` (a :class:`GroupDetectConfig`;
    default its defaults);
    ``runs``: the columns to run of ``RUNS`` (default all; the per-object statistics always)."""
    from dataclasses import asdict, replace

    from mirefine.core.errors import InputError
    from mirefine.data.predictions import prediction_path, read_prediction
    from mirefine.eval.detection import detected_instances
    from mirefine.models.symmetry import symmetries_for
    from mirefine.nets.checkpoint import load_network
    from mirefine.nets.group_detect import GroupDetectConfig, GroupDetector
    from mirefine.nets.inference import PredictConfig
    from mirefine.nets.predict import predict_scene
    from mirefine.pipelines.refine_scene import SceneRunConfig, refine_scene
    from mirefine.refine.config import RefineConfig
    from mirefine.refine.refiner import MultiViewRefiner
    from mirefine.synth.render_gt import render_scene_gt

    config = RefineConfig() if refine_config is None else refine_config
    predict_config = PredictConfig() if predict_config is None else predict_config
    net = load_network(checkpoint)
    wanted = set(scene.im_ids if im_ids is None else im_ids)
    table = {}
    with tempfile.TemporaryDirectory() as tmp:
        if gt_dir is None:
            gt_dir = Path(tmp) / "gt"
            render_scene_gt(models, scene, gt_dir, im_ids=sorted(wanted))
        pred_dir = Path(tmp) / "pred" if pred_cache is None else Path(pred_cache)
        several = isinstance(checkpoint, (list, tuple))    # an ensemble: every member's size
        # the absolute paths: a relative and an absolute path to one checkpoint key the same cache
        key = {"checkpoint": checkpoint_label([Path(c).resolve() for c in checkpoint] if several
                                              else Path(checkpoint).resolve()),
               "checkpoint_bytes": [Path(c).stat().st_size for c in checkpoint] if several
               else Path(checkpoint).stat().st_size,
               "predict_config": asdict(predict_config), "versions": library_versions()}
        key = json.loads(json.dumps(key))               # as cache.json holds it (tuples become lists)
        if pred_cache is not None:
            pred_dir.mkdir(parents=True, exist_ok=True)
            stamp = pred_dir / "cache.json"
            if stamp.is_file():
                old = {k: v for k, v in json.loads(stamp.read_text()).items() if k in key}
                if old != key:
                    raise InputError(f"{stamp}: the cached predictions were made with other settings or library "
                                     f"versions; use another --pred-cache folder (cached {old}, now {key})")
            else:
                stamp.write_text(json.dumps(key, indent=1))
        for obj_id in objects:
            t0 = time.perf_counter()
            info, model = models.info[obj_id], models.load(obj_id)
            gts = {i: g for i, g in scene.gt_of(obj_id).items() if i in wanted}
            if not gts:
                continue
            cached = pred_dir / f"boxes_{obj_id:06d}.json"
            records = json.loads(cached.read_text()) if pred_cache is not None and cached.is_file() else []
            if wanted <= {r["im_id"] for r in records}:
                records = [r for r in records if r["im_id"] in wanted]
            else:
                records = predict_scene(scene, obj_id, out_dir=pred_dir, im_ids=sorted(wanted), net=net, model=model,
                                        cfg=predict_config, overwrite=True)
                if pred_cache is not None:
                    write_json(cached, records)
            detected = detected_instances(scene, obj_id, records) & set(gts)          # box IoU >= 0.5
            recall = len(detected) / len(gts)
            ious, nocs_err = [], []
            for im in gts:
                pred = read_prediction(prediction_path(pred_dir, im, obj_id))
                truth = np.load(prediction_path(gt_dir, im, obj_id))
                inter = (pred.mask & truth["mask"]).sum()
                union = (pred.mask | truth["mask"]).sum()
                ious.append(inter / union if union else 0.0)
                both = pred.mask & truth["mask"]
                if both.any():
                    nocs_err.append(float(np.median(np.linalg.norm(model.from_nocs(pred.nocs[both]) -
                                                                   model.from_nocs(truth["nocs"][both]), axis=1))))

            def success(poses: dict, only=None) -> float:
                return success_rate(poses, gts, model, info.is_symmetric, only)

            pnp = pnp_poses(scene, pred_dir, obj_id, gts, model, config.pnp)
            refiner = MultiViewRefiner(model, config, symmetries=symmetries_for(info, config.symmetry_steps))
            detector = GroupDetector(net, obj_id, model.diameter, scene.load_rgb, predict_config=predict_config,
                                     config=GroupDetectConfig() if group_config is None else group_config) \
                if group_detect else None
            row = {"frames": len(gts), "recall": 100 * recall, "mask_iou": float(np.mean(ious)),
                   "nocs_err_mm": float(np.median(nocs_err)) if nocs_err else None,
                   "PnP": success(pnp), "PnP_detected": success(pnp, detected)}
            # the starting pose the refinement gets (reference choice, no optimization): same renderer
            start_only = copy.copy(refiner)
            start_only.config = replace(config, iterations=0, keep_better=False)
            plan = [(1, "random", seeds[:1], refiner, ""), (2, "random", seeds, refiner, ""),
                    (4, "random", seeds, start_only, "_start"), (4, "random", seeds, refiner, ""),
                    (4, "closest", seeds[:1], refiner, ""), (4, "furthest", seeds[:1], refiner, "")]
            for n, strategy, run_seeds, run_refiner, suffix in plan:
                key = (f"DR{n}" if strategy == "random" else f"DR{n}_{strategy}") + suffix
                if runs is not None and key not in runs:
                    continue
                vals, vals_det = [], []
                for seed in run_seeds:
                    est, _ = refine_scene(models, scene, obj_id, SceneRunConfig(n, strategy, seed, "gt"),
                                          config=run_refiner.config, pred_dir=pred_dir,
                                          refiner=run_refiner, im_ids=sorted(gts), group_detector=detector,
                                          log=lambda m: None)
                    poses = {e.im_id: e.model_to_camera for e in est}
                    vals.append(success(poses))
                    vals_det.append(success(poses, detected))
                row[key] = float(np.mean(vals))
                row[key + "_detected"] = float(np.mean(vals_det))
            row["seconds"] = time.perf_counter() - t0
            table[obj_id] = row
            log(f"obj {obj_id:>2} {NAMES.get(obj_id, ''):<12} recall {row['recall']:5.1f}  IoU {row['mask_iou']:.2f}  "
                f"NOCS err {row['nocs_err_mm'] if row['nocs_err_mm'] is None else round(row['nocs_err_mm'], 1)} mm  "
                f"PnP {row['PnP']:5.1f}  " + "  ".join(f"{k} {row[k]:5.1f}" for k in RUNS if k in row))
    return table


def mean_row(table: dict) -> dict:
    return {k: float(np.mean([r[k] for r in table.values()])) for k in KEYS
            if table and all(k in r for r in table.values())}


def print_table(table: dict, title: str) -> None:
    print(f"\n{title}")
    cols = ["recall", "mask_iou", "PnP", "DR1", "DR2", "DR4_start", "DR4", "DR4_closest", "DR4_furthest", "DR4_detected"]
    print(f"{'object':<14}" + "".join(f"{c:>14}" for c in cols))
    for o, r in table.items():
        print(f"{NAMES.get(o, o):<14}" + "".join(f"{r.get(c, float('nan')):>14.2f}" for c in cols))
    m = mean_row(table)
    print(f"{'mean':<14}" + "".join(f"{m.get(c, float('nan')):>14.2f}" for c in cols))
    print(f"{'paper':<14}" + "".join(f"{PAPER_LMO.get(c, float('nan')):>14.1f}" for c in cols))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_lmo_arguments(ap)
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    add_predict_arguments(ap)
    ap.add_argument("--pred-cache", type=Path, default=None,
                    help="keep the predictions in this folder and reuse them on a later run with the same settings")
    ap.add_argument("--no-joint-init", action="store_true",
                    help="start only from the views' own PnP poses (the paper's initialization)")
    ap.add_argument("--runs", nargs="+", default=None, choices=RUNS,
                    help="run only these columns (and their _detected twins; default all)")
    ap.add_argument("--no-group-detect", action="store_true",
                    help="no multi-view detection vote (each view keeps only its own detector's candidates)")
    add_group_detect_arguments(ap)
    ap.add_argument("--out", type=Path, default=REPO / "benchmarks" / "results" / "real_lmo.json")
    args = ap.parse_args()

    import torch

    torch.set_num_threads(1)
    from dataclasses import asdict

    from mirefine.data.bop import BopModels, BopScene

    predict_config = predict_config_from(args)
    models = BopModels(args.lmo / "models")
    scene = BopScene(args.lmo / "test" / "000002")
    t0 = time.perf_counter()
    from mirefine.refine.config import RefineConfig

    refine_config = RefineConfig(joint_init=not args.no_joint_init)
    table = evaluate(models, scene, args.checkpoint, args.objects, args.seeds, predict_config=predict_config,
                     refine_config=refine_config, pred_cache=args.pred_cache, group_detect=not args.no_group_detect,
                     runs=args.runs, group_config=group_detect_config_from(args))
    print_table(table, f"real LM-O frames, network {checkpoint_label(args.checkpoint)} (ADD(-S) success %, all instances)")
    doc = {"benchmark": "real_lmo", "checkpoint": checkpoint_label(args.checkpoint), "objects": table, "mean": mean_row(table),
           "paper": PAPER_LMO, "paper_objects": PAPER_LMO_OBJECTS, "seeds": args.seeds,
           "predict_config": asdict(predict_config), "joint_init": refine_config.joint_init,
           "joint_pnp_config": asdict(refine_config.joint_pnp),
           "group_detect": not args.no_group_detect, "group_detect_config": asdict(group_detect_config_from(args)),
           "runs": args.runs or list(RUNS), "seconds": time.perf_counter() - t0, "environment": environment()}
    print(f"wrote {write_json(args.out, doc)}")


if __name__ == "__main__":
    main()
