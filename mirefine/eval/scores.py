"""Scoring pose estimates against a BOP scene's ground truth: per-estimate errors, the Linemod
ADD(-S) criterion, and BOP's average recalls (AR_MSSD, AR_MSPD, AR_VSD and their mean AR).

* Errors use the vertices of the meshes in the given models folder (pass BOP's models_eval for
  official numbers); symmetries and diameters come from models_info.json.
* Each target (image, object) is matched with the estimate of the highest score (BOP's
  single-instance case, as in LM-O); a target without an estimate counts as wrong for every
  threshold.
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

from ..data.bop import BopModels, BopScene
from ..errors import InputError
from ..io import atomic_path, check_output_path
from .metrics import add, adi, mspd, mssd, rotation_error_deg, symmetry_transformations, translation_error
from .vsd import VSD_DELTA_MM, VSD_TAUS, vsd_errors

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
    annotated instance of the objects that appear in the estimates."""
    if targets is not None:
        out = [(t["im_id"], t["obj_id"]) for t in targets if t["scene_id"] == scene.scene_id]
    else:
        objs = {e.obj_id for e in estimates}
        out = [(im, r.obj_id) for im, recs in scene.gt.items() for r in recs if r.obj_id in objs]
    return sorted(set(out))


def compute_errors(models: BopModels, scene: BopScene, estimates, targets=None, with_vsd: bool | None = None,
                   renderer_faces: int | None = None) -> list[ErrorRow]:
    """One :class:`ErrorRow` per target (see the module docstring)."""
    best: dict = {}
    for e in estimates:
        if e.scene_id != scene.scene_id:
            continue
        key = (e.im_id, e.obj_id)
        if key not in best or e.score > best[key].score:
            best[key] = e
    pairs = targets_for(scene, estimates, targets)
    with_vsd = scene.has_depth() if with_vsd is None else with_vsd
    syms, renderers = {}, {}
    width = scene.image_size[0]
    rows = []
    for im_id, obj_id in pairs:
        if obj_id not in models.info:
            raise InputError(f"unknown obj_id {obj_id} (target image {im_id}): {models.path} has models {sorted(models.info)}")
        gt = scene.gt_of(obj_id).get(im_id)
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
            row.adi = adi(est.R, est.t, Rg, tg, pts)
            row.mssd = mssd(est.R, est.t, Rg, tg, pts, syms[obj_id])
            row.mspd = mspd(est.R, est.t, Rg, tg, pts, syms[obj_id], K) * 640.0 / width
            row.re_deg = rotation_error_deg(est.R, Rg)
            row.te_mm = translation_error(est.t, tg)
            row.has_estimate = True
            if with_vsd:
                row.vsd = _vsd(models, scene, obj_id, im_id, est, gt, renderers, renderer_faces).tolist()
        rows.append(row)
    return rows


def _vsd(models, scene, obj_id, im_id, est, gt, renderers, faces):
    import torch

    from ..geometry import Cameras
    from ..render import MitsubaRenderer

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
    """Per-object Linemod ADD(-S) success (%) and recalls; means over objects. ``has_vsd``: whether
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
        mssd_e = np.array([r.mssd for r in mine])
        mspd_e = np.array([r.mspd for r in mine])
        res = {"targets": len(mine), "estimates": sum(r.has_estimate for r in mine),
               "add_pct": 100.0 * float(np.mean(err < 0.1 * d)),
               "metric": "ADD-S" if obj_id in symmetric else "ADD",
               "ar_mssd": float(np.mean([np.mean(mssd_e < th * d) for th in MSSD_THRESHOLDS])),
               "ar_mspd": float(np.mean([np.mean(mspd_e < th) for th in MSPD_THRESHOLDS]))}
        if ev.has_vsd:
            vsd = np.array([r.vsd if r.vsd is not None else [1.0] * len(VSD_TAUS) for r in mine])   # (n, taus)
            res["ar_vsd"] = float(np.mean([np.mean(vsd < th) for th in VSD_THRESHOLDS]))
            res["ar"] = float(np.mean([res["ar_vsd"], res["ar_mssd"], res["ar_mspd"]]))
        else:
            res["ar_vsd"] = None
            res["ar"] = None
        ev.per_object[obj_id] = res
    keys = ["add_pct", "ar_mssd", "ar_mspd"] + (["ar_vsd", "ar"] if ev.has_vsd else [])
    ev.mean = {k: float(np.mean([v[k] for v in ev.per_object.values()])) for k in keys} if ev.per_object else {}
    if not ev.has_vsd:
        ev.mean.update(ar_vsd=None, ar=None)
    return ev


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
