"""Scoring pose estimates against a BOP scene's ground truth: per-estimate errors, the Linemod
ADD(-S) criterion, and BOP's average recalls (AR_MSSD, AR_MSPD, AR_VSD and their mean AR).

* Errors use the vertices of the meshes in the given models folder (pass BOP's models_eval for
  official numbers); symmetries and diameters come from models_info.json.
* Each target (image, object) is matched with the estimate of the highest score (BOP's
  single-instance case, as in LM-O); a target without an estimate counts as wrong for every
  threshold.
* Targets whose ground truth is less than ``visib_gt_min`` visible (scene_gt_info's
  ``visib_fract``; BOP 2019: 0.1) are left out, as bop_toolkit's ``eval_calc_scores`` does; an
  instance without ``visib_fract`` is kept.
* The mean AR_* are BOP's: the recall over all targets of all objects at once (bop_toolkit's
  ``scores['recall']``), not the mean of the per-object recalls; the mean ADD(-S) success is the
  mean over objects, as in the papers' tables.
* Recall thresholds (BOP 2019): MSSD 0.05..0.5 x diameter; MSPD 5..50 px for a 640-pixel-wide
  image (bop_toolkit normalizes the MSPD error by 640 / image width; same thing as scaling the
  thresholds by width / 640); VSD: tau 0.05..0.5 x thresholds 0.05..0.5, delta 15 mm.
* VSD and hence AR need the scene's depth images; without them (the LM-O sample) they are None
  and the summary says so.
"""
from __future__ import annotations

import csv
from dataclasses import dataclass, field

import numpy as np

from mirefine.core.errors import InputError
from mirefine.core.io import atomic_path, check_output_path
from mirefine.data.bop import BopModels, BopScene
from mirefine.eval.metrics import (
    ADD_THRESHOLD,
    add,
    adi,
    mspd,
    mssd,
    rotation_error_deg,
    translation_error,
)
from mirefine.eval.vsd import VSD_DELTA_MM, VSD_TAUS, vsd_errors
from mirefine.models.symmetry import symmetry_transformations

VISIB_GT_MIN = 0.1                                                      # BOP 2019
MSSD_THRESHOLDS = tuple(np.round(np.arange(0.05, 0.51, 0.05), 2))       # x diameter
MSPD_THRESHOLDS = tuple(float(x) for x in np.arange(5, 51, 5))          # px at 640 width
VSD_THRESHOLDS = tuple(np.round(np.arange(0.05, 0.51, 0.05), 2))
ERROR_COLUMNS = ["scene_id", "im_id", "obj_id", "add", "adi", "mssd", "mspd", "re_deg", "te_mm"]


@dataclass
class ErrorRow:
    """Errors of the estimate matched to one target (mm, px, degrees); inf when it had none."""

    scene_id: int
    im_id: int
    obj_id: int
    add: float = float("inf")
    adi: float = float("inf")
    mssd: float = float("inf")
    mspd: float = float("inf")
    re_deg: float = float("inf")
    te_mm: float = float("inf")
    vsd: list | None = None
    has_estimate: bool = False


@dataclass
class Evaluation:
    """Per-object and mean scores of one results file."""

    rows: list
    per_object: dict = field(default_factory=dict)
    mean: dict = field(default_factory=dict)
    has_vsd: bool = False


def targets_for(scene: BopScene, estimates, targets=None) -> list[tuple[int, int]]:
    """``(im_id, obj_id)`` pairs to score: the given BOP targets of this scene, else every
    annotated instance of the objects that appear in the estimates (before the visibility rule,
    :func:`split_by_visibility`)."""
    if targets is not None:
        out = [(t["im_id"], t["obj_id"]) for t in targets if t["scene_id"] == scene.scene_id]
    else:
        objs = {e.obj_id for e in estimates}
        out = [(im, r.obj_id) for im, recs in scene.gt.items() for r in recs if r.obj_id in objs]
    return sorted(set(out))


def split_by_visibility(scene: BopScene, pairs, visib_gt_min: float = VISIB_GT_MIN):
    """``(kept, dropped)`` target pairs: dropped are those whose ground truth has a ``visib_fract``
    below ``visib_gt_min`` (bop_toolkit's ``visib_gt_min``); pairs without ground truth or without
    ``visib_fract`` are kept (:func:`compute_errors` names the missing ground truth)."""
    if not np.isfinite(visib_gt_min) or not 0.0 <= visib_gt_min <= 1.0:
        raise InputError(f"visib_gt_min must be in [0, 1], got {visib_gt_min}")
    kept, dropped = [], []
    gts = {o: scene.gt_of(o) for o in {o for _, o in pairs}}
    for im_id, obj_id in pairs:
        gt = gts[obj_id].get(im_id)
        low = gt is not None and gt.visib_fract is not None and gt.visib_fract < visib_gt_min
        (dropped if low else kept).append((im_id, obj_id))
    return kept, dropped


def compute_errors(models: BopModels, scene: BopScene, estimates, targets=None, with_vsd: bool | None = None,
                   renderer_faces: int | None = None, visib_gt_min: float = VISIB_GT_MIN,
                   pairs=None, every_adi: bool = True) -> list[ErrorRow]:
    """One :class:`ErrorRow` per target that is at least ``visib_gt_min`` visible (see the module
    docstring; 0 keeps every target). ``pairs``: the ``(im_id, obj_id)`` targets to score when the
    caller has chosen them already (:func:`targets_for`, then :func:`split_by_visibility`).
    ``every_adi=False`` leaves the ADD-S of non-symmetric objects, which no score uses (the
    costliest error: a nearest-neighbour search over the mesh), as NaN."""
    best: dict = {}
    for e in estimates:
        if e.scene_id != scene.scene_id:
            continue
        key = (e.im_id, e.obj_id)
        if key not in best or e.score > best[key].score:
            best[key] = e
    if pairs is None:
        pairs, _ = split_by_visibility(scene, targets_for(scene, estimates, targets), visib_gt_min)
    with_vsd = scene.has_depth() if with_vsd is None else with_vsd
    syms, renderers = {}, {}
    width = scene.image_size[0]
    rows = []
    for im_id, obj_id in pairs:
        if obj_id not in models.info:
            raise InputError(f"unknown obj_id {obj_id} (target image {im_id}): {models.path} has models {sorted(models.info)}")
        gt = scene.gt_of(obj_id).get(im_id)
        if gt is None and im_id not in scene.gt:
            raise InputError(f"target image {im_id} (obj_id {obj_id}) is not in {scene.path / 'scene_gt.json'}, "
                             f"which has images {_id_range(scene.gt)}: are the targets for another copy of the scene?")
        if gt is None:
            raise InputError(f"{scene.path / 'scene_gt.json'}: image {im_id} has no ground truth of obj_id {obj_id}")
        row = ErrorRow(scene.scene_id, im_id, obj_id)
        est = best.get((im_id, obj_id))
        if est is not None:
            info = models.info[obj_id]
            if obj_id not in syms:
                syms[obj_id] = symmetry_transformations(info.symmetries_discrete, info.symmetries_continuous, info.diameter)
            pts = models.load(obj_id).vertices
            Rg, tg = gt.model_to_camera[:3, :3], gt.model_to_camera[:3, 3]
            K = scene.cameras[im_id].intrinsics.matrix
            row.add = add(est.R, est.t, Rg, tg, pts)
            row.adi = adi(est.R, est.t, Rg, tg, pts) if every_adi or info.is_symmetric else float("nan")
            row.mssd = mssd(est.R, est.t, Rg, tg, pts, syms[obj_id])
            row.mspd = mspd(est.R, est.t, Rg, tg, pts, syms[obj_id], K) * 640.0 / width
            row.re_deg = rotation_error_deg(est.R, Rg)
            row.te_mm = translation_error(est.t, tg)
            row.has_estimate = True
            if with_vsd:
                row.vsd = _vsd(models, scene, obj_id, im_id, est, gt, renderers, renderer_faces).tolist()
        rows.append(row)
    return rows


def _id_range(ids) -> str:
    ids = sorted(ids)
    return f"{ids[0]}..{ids[-1]} ({len(ids)})" if len(ids) > 6 else str(ids)


def _vsd(models, scene, obj_id, im_id, est, gt, renderers, faces):
    import torch

    from mirefine.core.geometry import Cameras
    from mirefine.render import MitsubaRenderer

    if obj_id not in renderers:
        w, h = scene.image_size
        renderers[obj_id] = MitsubaRenderer(models.load(obj_id, face_count=faces), w, h)
    r = renderers[obj_id]
    cams = Cameras.single(scene.cameras[im_id].intrinsics)
    with torch.no_grad():
        d_est = r.render(est.model_to_camera, cams).depth[0].numpy()
        d_gt = r.render(gt.model_to_camera, cams).depth[0].numpy()
    return vsd_errors(d_est, d_gt, scene.load_depth(im_id), scene.cameras[im_id].intrinsics.matrix,
                      models.info[obj_id].diameter, VSD_DELTA_MM, VSD_TAUS)


def summarize(rows, models: BopModels, symmetric_objects=None, has_vsd: bool | None = None) -> Evaluation:
    """Per-object Linemod ADD(-S) success (%) and recalls; the mean success over objects and the
    recalls over all targets at once (BOP's, see the module docstring). ``has_vsd``: whether
    VSD was computed (the scene has depth; :func:`compute_errors`' ``with_vsd``); by default, whether
    every estimate carries it (and there is one)."""
    symmetric = {o for o, i in models.info.items() if i.is_symmetric} if symmetric_objects is None else set(symmetric_objects)
    if has_vsd is None:
        has_vsd = any(r.has_estimate for r in rows) and all(r.vsd is not None for r in rows if r.has_estimate)
    ev = Evaluation(rows, has_vsd=bool(rows) and has_vsd)
    for obj_id in sorted({r.obj_id for r in rows}):
        mine = [r for r in rows if r.obj_id == obj_id]
        d = models.info[obj_id].diameter
        err = np.array([r.adi if obj_id in symmetric else r.add for r in mine])
        res = {"targets": len(mine), "estimates": sum(r.has_estimate for r in mine),
               "add_pct": 100.0 * float(np.mean(err < ADD_THRESHOLD * d)),
               "metric": "ADD-S" if obj_id in symmetric else "ADD"}
        res.update(_recalls(mine, np.full(len(mine), d), ev.has_vsd))
        ev.per_object[obj_id] = res
    if ev.per_object:
        diameters = np.array([models.info[r.obj_id].diameter for r in rows])
        ev.mean = {"add_pct": float(np.mean([v["add_pct"] for v in ev.per_object.values()])),
                   **_recalls(rows, diameters, ev.has_vsd)}
    return ev


def _recalls(rows, diameters, has_vsd: bool) -> dict:
    """AR_MSSD, AR_MSPD (and AR_VSD, AR when ``has_vsd``) of these targets pooled: per threshold the
    share of all of them below it, averaged over the thresholds (bop_toolkit's recall)."""
    mssd_e = np.array([r.mssd for r in rows])
    mspd_e = np.array([r.mspd for r in rows])
    out = {"ar_mssd": float(np.mean([np.mean(mssd_e < th * diameters) for th in MSSD_THRESHOLDS])),
           "ar_mspd": float(np.mean([np.mean(mspd_e < th) for th in MSPD_THRESHOLDS])),
           "ar_vsd": None, "ar": None}
    if has_vsd:
        vsd = np.array([r.vsd if r.vsd is not None else [1.0] * len(VSD_TAUS) for r in rows])   # (n, taus)
        out["ar_vsd"] = float(np.mean([np.mean(vsd < th) for th in VSD_THRESHOLDS]))
        out["ar"] = float(np.mean([out["ar_vsd"], out["ar_mssd"], out["ar_mspd"]]))
    return out


def write_errors(path, rows, overwrite: bool = False):
    """``scene_id,im_id,obj_id,add,adi,mssd,mspd,re_deg,te_mm`` (mm, px, degrees), atomically."""
    path = check_output_path(path, overwrite, what="errors file")
    with atomic_path(path) as tmp:
        with open(tmp, "w", newline="") as fh:
            w = csv.writer(fh)
            w.writerow(ERROR_COLUMNS)
            for r in rows:
                w.writerow([r.scene_id, r.im_id, r.obj_id] + [f"{getattr(r, k):.6f}" for k in ERROR_COLUMNS[3:]])
    return path
