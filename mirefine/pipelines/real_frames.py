"""A network and the refiner on real frames with ground truth: the paper's Occlusion table.

Per object: the network predicts on every frame (``mirefine predict``: no ground truth read), and
the ground truth scores the predictions (detection recall at box IoU >= 0.5, mask IoU, NOCS error
against the rendered truth), PnP alone, and the refinement in groups of 1, 2 and 4 views, each
run's instances also binned by their error (``*_error_bins``); as in the paper, the ground truth
gives the groups' relative camera transforms. A missed detection counts as
a failure; the paper's detected-only figures are reported beside. DR4 is averaged over the
grouping seeds for random groups and also given for closest and furthest groups
(``python -m benchmarks.real_lmo`` prints and records the table).
"""
from __future__ import annotations

import copy
import json
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from mirefine.core.environment import library_versions
from mirefine.core.errors import InputError
from mirefine.data.predictions import prediction_path, read_prediction
from mirefine.eval.detection import detected_instances
from mirefine.eval.metrics import error_bins, success_rate
from mirefine.eval.tables import LMO_NAMES, RUNS
from mirefine.init.pnp import pnp_from_nocs
from mirefine.nets.checkpoint import checkpoint_label
from mirefine.nets.inference import recorded_settings
from mirefine.pipelines.refine_scene import SceneRunConfig, refine_scene


class PredictionCache:
    """A folder that keeps a network's predictions (and detected boxes) for later runs with the same
    checkpoint, predict settings and library versions, which its ``cache.json`` records; a folder
    made with others is refused, and its stamp left as it was."""

    def __init__(self, folder, checkpoint, predict_config):
        self.folder = Path(folder)
        several = isinstance(checkpoint, (list, tuple))    # an ensemble: every member's size
        # the absolute paths: a relative and an absolute path to one checkpoint key the same cache
        key = {"checkpoint": checkpoint_label([Path(c).resolve() for c in checkpoint] if several
                                              else Path(checkpoint).resolve()),
               "checkpoint_bytes": [Path(c).stat().st_size for c in checkpoint] if several
               else Path(checkpoint).stat().st_size,
               "predict_config": recorded_settings(predict_config), "versions": library_versions()}
        self.key = json.loads(json.dumps(key))               # as cache.json holds it (tuples become lists)

    def open(self) -> Path:
        """The folder, made and stamped when new; raises when its stamp differs from this key."""
        self.folder.mkdir(parents=True, exist_ok=True)
        stamp = self.folder / "cache.json"
        if stamp.is_file():
            old = {k: v for k, v in json.loads(stamp.read_text()).items() if k in self.key}
            if old != self.key:
                raise InputError(f"{stamp}: the cached predictions were made with other settings or library "
                                 f"versions; use another --pred-cache folder (cached {old}, now {self.key})")
        else:
            stamp.write_text(json.dumps(self.key, indent=1))
        return self.folder

    def boxes_path(self, obj_id: int) -> Path:
        return self.folder / f"boxes_{obj_id:06d}.json"


def pnp_poses(scene, pred_dir, obj_id: int, im_ids, model, pnp_config) -> dict:
    """``{im_id: (4, 4)}`` PnP pose of every image in ``im_ids`` whose prediction file gives one."""
    out = {}
    for im in im_ids:
        pred = read_prediction(prediction_path(pred_dir, im, obj_id))
        r = pnp_from_nocs(pred.nocs, pred.mask, model, scene.cameras[im].intrinsics, pnp_config)
        if r.ok:
            out[im] = r.pose
    return out


def prediction_quality(pred_dir, gt_dir, obj_id: int, im_ids, model) -> tuple[float, float | None]:
    """``(mean mask IoU, median NOCS error mm or None)`` of the predictions against the rendered truth."""
    ious, nocs_err = [], []
    for im in im_ids:
        pred = read_prediction(prediction_path(pred_dir, im, obj_id))
        with np.load(prediction_path(gt_dir, im, obj_id)) as truth:
            t_mask, t_nocs = truth["mask"], truth["nocs"]
        union = (pred.mask | t_mask).sum()
        ious.append((pred.mask & t_mask).sum() / union if union else 0.0)
        both = pred.mask & t_mask
        if both.any():
            nocs_err.append(float(np.median(np.linalg.norm(model.from_nocs(pred.nocs[both]) -
                                                           model.from_nocs(t_nocs[both]), axis=1))))
    return float(np.mean(ious)), (float(np.median(nocs_err)) if nocs_err else None)


def evaluate_real_frames(models, scene, checkpoint, objects, seeds=(0, 1, 2), im_ids=None, gt_dir=None, log=print,
                         predict_config=None, refine_config=None, pred_cache=None, group_detect: bool = True,
                         runs=None, group_config=None) -> dict:
    """Per-object rows (see the module docstring) for the frames ``im_ids`` (default all).

    Args:
        predict_config: the :class:`PredictConfig` of the predictions (default: its defaults).
        refine_config: the :class:`RefineConfig` (default: its defaults).
        pred_cache: a :class:`PredictionCache` folder (None: a temporary folder).
        group_detect: offer the joint PnP each view's crop around the group's voted centre
            (:mod:`mirefine.nets.group_detect`), with ``group_config`` (a :class:`GroupDetectConfig`).
        runs: the columns to run of :data:`mirefine.eval.tables.RUNS` (default all; the
            per-object statistics always).
    """
    from mirefine.models.symmetry import symmetries_for
    from mirefine.nets.checkpoint import load_network
    from mirefine.nets.group_detect import GroupDetectConfig, GroupDetector
    from mirefine.nets.inference import PredictConfig
    from mirefine.nets.predict import predict_scene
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
        cache = None if pred_cache is None else PredictionCache(pred_cache, checkpoint, predict_config)
        pred_dir = Path(tmp) / "pred" if cache is None else cache.open()
        for obj_id in objects:
            t0 = time.perf_counter()
            info, model = models.info[obj_id], models.load(obj_id)
            gts = {i: g for i, g in scene.gt_of(obj_id).items() if i in wanted}
            if not gts:
                continue
            cached = None if cache is None else cache.boxes_path(obj_id)
            records = json.loads(cached.read_text()) if cached is not None and cached.is_file() else []
            if wanted <= {r["im_id"] for r in records}:
                records = [r for r in records if r["im_id"] in wanted]
            else:
                records = predict_scene(scene, obj_id, out_dir=pred_dir, im_ids=sorted(wanted), net=net, model=model,
                                        cfg=predict_config, overwrite=True)
                if cached is not None:
                    from mirefine.core.io import atomic_path

                    with atomic_path(cached) as f:
                        f.write_text(json.dumps(records, indent=1, default=str) + "\n")
            detected = detected_instances(scene, obj_id, records) & set(gts)          # box IoU >= 0.5
            mask_iou, nocs_err = prediction_quality(pred_dir, gt_dir, obj_id, gts, model)

            def success(poses: dict, only=None) -> float:
                return success_rate(poses, gts, model, info.is_symmetric, only)

            pnp = pnp_poses(scene, pred_dir, obj_id, gts, model, config.pnp)
            refiner = MultiViewRefiner(model, config, symmetries=symmetries_for(info, config.symmetry_steps))
            detector = GroupDetector(net, obj_id, model.diameter, scene.load_rgb, predict_config=predict_config,
                                     config=GroupDetectConfig() if group_config is None else group_config) \
                if group_detect else None
            row = {"frames": len(gts), "recall": 100 * (len(detected) / len(gts)), "mask_iou": mask_iou,
                   "nocs_err_mm": nocs_err, "PnP": success(pnp), "PnP_detected": success(pnp, detected)}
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
                vals, vals_det, bins = [], [], []
                for seed in run_seeds:
                    est, _ = refine_scene(models, scene, obj_id, SceneRunConfig(n, strategy, seed, "gt"),
                                          config=run_refiner.config, pred_dir=pred_dir, refiner=run_refiner,
                                          im_ids=sorted(gts), group_detector=detector, log=lambda m: None)
                    poses = {e.im_id: e.model_to_camera for e in est}
                    vals.append(success(poses))
                    vals_det.append(success(poses, detected))
                    bins.append(error_bins(poses, gts, model, info.is_symmetric))
                row[key] = float(np.mean(vals))
                row[key + "_detected"] = float(np.mean(vals_det))
                row[key + "_error_bins"] = np.mean(bins, axis=0).tolist()     # % < 0.1, 0.1-0.2, 0.2-0.5, >= 0.5
            row["seconds"] = time.perf_counter() - t0
            table[obj_id] = row
            log(f"obj {obj_id:>2} {LMO_NAMES.get(obj_id, ''):<12} recall {row['recall']:5.1f}  IoU {row['mask_iou']:.2f}  "
                f"NOCS err {row['nocs_err_mm'] if row['nocs_err_mm'] is None else round(row['nocs_err_mm'], 1)} mm  "
                f"PnP {row['PnP']:5.1f}  " + "  ".join(f"{k} {row[k]:5.1f}" for k in RUNS if k in row))
    return table
