"""Scripted refinement of one object through a BOP scene: the engine of ``mirefine refine``.

Reads the predictions (``{im_id:06d}_{obj_id:06d}.npz``), the intrinsics and the camera
motion, splits the frames into groups of N views, refines each group and returns one BOP pose
estimate per image plus a report per group.

Camera motion: the scene's ``cam_R_w2c``/``cam_t_w2c`` when it has them; otherwise (LM-O has
none) the paper's protocol: a group's relative camera transforms come from the ground truth of
the object being refined (world = the model's frame), optionally with added noise.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from mirefine.core.errors import InputError
from mirefine.data.bop import BopModels, BopScene
from mirefine.data.predictions import crop_to_image, prediction_path, read_prediction
from mirefine.data.results import PoseEstimate
from mirefine.models.symmetry import symmetries_for
from mirefine.refine.config import RefineConfig
from mirefine.refine.grouping import group_views
from mirefine.refine.noise import perturb_extrinsics
from mirefine.refine.refiner import MultiViewRefiner
from mirefine.refine.types import View

RELATIVE_POSE_SOURCES = ("auto", "extrinsics", "gt")


@dataclass
class GroupReport:
    """One group's entry of results.json."""

    im_ids: list
    ref_im_id: int | None
    ref_scores: dict
    loss_init: float
    loss_final: float
    iterations: int
    time_s: float
    init_time_s: float
    views: list = field(default_factory=list)
    start: str | None = None          # the starting pose: "view" (reference's own PnP) or "joint"
    group_detect: dict | None = None  # the multi-view detection vote: score, evidence per view, detect_time_s
    start_rank: int | None = None     # "joint": 0 the joint PnP's winner, k its k-th runner-up
    kept_start: bool = False          # the refined pose agreed less with the predictions than the start did,
    agreement_start: float | None = None    # so the start was returned (RefineConfig.keep_better);
    agreement_refined: float | None = None  # the agreements (MultiViewRefiner.agreement) of both

    def to_json(self) -> dict:
        return {"im_ids": self.im_ids, "ref_im_id": self.ref_im_id, "ref_scores": self.ref_scores,
                "loss_init": _num(self.loss_init), "loss_final": _num(self.loss_final), "iterations": self.iterations,
                "time_s": self.time_s, "init_time_s": self.init_time_s, "start": self.start,
                "start_rank": self.start_rank, "kept_start": self.kept_start,
                "agreement_start": _num(self.agreement_start), "agreement_refined": _num(self.agreement_refined),
                "group_detect": self.group_detect, "views": self.views}


def _num(x):
    return None if x is None or not np.isfinite(x) else float(x)


def _recrop(detector, name, intrinsics, center, image_size):
    """The view's ``View.recrop``: the detector's prediction where a model-to-camera pose puts the
    object's ``center``, image-sized."""
    def recrop(model_to_camera):
        c = detector.predict_at(name, intrinsics, model_to_camera[:3, :3] @ center + model_to_camera[:3, 3])
        return None if c is None else crop_to_image(*c, *image_size)
    return recrop


def refine_scene(models: BopModels, scene: BopScene, obj_id: int, views: int = 4, strategy: str = "random",
                 seed: int = 0, config: RefineConfig = RefineConfig(), pred_dir=None, init_poses: dict | None = None,
                 relative_poses: str = "auto", rel_noise_rot: float = 0.0, rel_noise_trans: float = 0.0,
                 im_ids=None, refiner: MultiViewRefiner | None = None, group_detector=None, progress: bool = False,
                 log=print):
    """Refine ``obj_id`` in every image of ``scene`` in groups of ``views``.

    Args:
        pred_dir: prediction folder (default ``SCENE/pred``).
        init_poses: ``{im_id: (4, 4)}`` initial poses from another method; PnP where absent.
        relative_poses: ``extrinsics`` (scene_camera.json), ``gt`` (the object's ground truth,
            the paper's protocol) or ``auto`` (extrinsics when present, else gt).
        rel_noise_rot, rel_noise_trans: relative-pose noise (deg, fraction of the diameter).
        im_ids: restrict to these images.
        group_detector: a :class:`mirefine.nets.group_detect.GroupDetector`: per group, the object's
            centre is voted from the views' detection heatmaps (kept in the prediction files) and
            each view's crop around it is offered to the joint PnP as one more candidate; the
            views also get the detector's re-crop at the joint pose (``RefineConfig.recrop``).
            Neither for a group whose views span less than its ``min_spread_deg`` (default 0).

    Returns ``(estimates, reports)``: a :class:`PoseEstimate` per image of every group that got
    a pose, and a :class:`GroupReport` per group.
    """
    if relative_poses not in RELATIVE_POSE_SOURCES:
        raise InputError(f"relative_poses must be one of {RELATIVE_POSE_SOURCES}, got {relative_poses!r}")
    info = models.info_of(obj_id)
    model = models.load(obj_id)
    pred_dir = Path(pred_dir) if pred_dir is not None else scene.path / "pred"
    if not pred_dir.is_dir():
        raise InputError(f"prediction folder not found: {pred_dir} (run `mirefine predict` or pass --pred)")
    source = relative_poses
    if source == "auto":
        source = "extrinsics" if scene.has_extrinsics else "gt"
    if source == "extrinsics" and not scene.has_extrinsics:
        raise InputError(f"{scene.path / 'scene_camera.json'}: images lack cam_R_w2c/cam_t_w2c; use "
                         "relative_poses='gt' (--relative-poses gt) or `mirefine cameras-from-gt`")
    gt = scene.gt_of(obj_id) if (source == "gt" or rel_noise_rot or rel_noise_trans) else {}
    wanted = scene.im_ids if im_ids is None else list(dict.fromkeys(int(i) for i in im_ids))   # each image once
    frames, skipped = [], []
    for im_id in wanted:
        if im_id not in scene.cameras:
            raise InputError(f"im_id {im_id} is not in {scene.path / 'scene_camera.json'}")
        if not prediction_path(pred_dir, im_id, obj_id).is_file() or (source == "gt" and im_id not in gt):
            skipped.append(im_id)
            continue
        frames.append(im_id)
    if skipped:
        why = "no prediction file" + (" or no ground truth of the object" if source == "gt" else "")
        log(f"note: {len(skipped)} image(s) skipped ({why}): {skipped[:10]}{' ...' if len(skipped) > 10 else ''}")
    if not frames:
        raise InputError(f"no image of {scene.path} has a prediction for obj_id {obj_id} in {pred_dir}")
    if source == "gt":
        log(f"relative camera transforms from the ground truth of obj {obj_id} (the paper's protocol)")
        w2c = {i: gt[i].model_to_camera for i in frames}
    else:
        w2c = {i: scene.cameras[i].world_to_camera for i in frames}
    if views > len(frames):
        log(f"note: {views} views per group asked, but only {len(frames)} image(s) have predictions: one group of "
            f"{len(frames)}")
    groups = group_views(np.stack([w2c[i] for i in frames]), views, strategy, seed)
    refiner = refiner or MultiViewRefiner(model, config, symmetries=symmetries_for(info, config.symmetry_steps))
    rng = np.random.default_rng(seed)
    estimates, reports = [], []
    warned = False
    iterator = groups
    if progress:
        from tqdm import tqdm

        iterator = tqdm(groups, desc=f"obj {obj_id}: groups of {views}", unit="group")
    for group in iterator:
        ids = [frames[k] for k in group]
        T = np.stack([w2c[i] for i in ids])
        if rel_noise_rot or rel_noise_trans:
            if source == "gt":
                centre = model.center
            else:
                if ids[0] not in gt:
                    raise InputError(f"relative-pose noise needs the object's ground truth (image {ids[0]})")
                g = gt[ids[0]].model_to_camera
                centre = (np.linalg.inv(T[0]) @ np.r_[g[:3, :3] @ model.center + g[:3, 3], 1.0])[:3]
            T = perturb_extrinsics(T, rel_noise_rot, rel_noise_trans, model.diameter, centre, rng, keep=(0,))
        group_views_ = []
        preds = [read_prediction(prediction_path(pred_dir, im_id, obj_id), scene.image_size) for im_id in ids]
        extra, detect_info = [[] for _ in ids], None
        if group_detector is not None and not warned and all(p.detect_prob is None for p in preds):
            log(f"note: the prediction files of {ids} hold no detection heatmap (detect_prob; made by an older "
                "`mirefine predict`): no multi-view vote for them, only the re-crop at the joint pose")
            warned = True
        if group_detector is not None:
            t0 = time.perf_counter()
            found, crops = group_detector(ids, [p.detect_prob for p in preds], [scene.cameras[i].intrinsics for i in ids], T)
            w, h = scene.image_size
            for k, view_crops in enumerate(crops):
                extra[k].extend(crop_to_image(*c, w, h) for c in view_crops)
            if found:
                detect_info = {"score": found[0].score, "evidence": [float(e) for e in found[0].evidence],
                               "scores": [d.score for d in found], "crops": sum(len(c) for c in crops),
                               "detect_time_s": time.perf_counter() - t0}
        recrop_ok = group_detector is not None and group_detector.spread_ok(T)
        for k, im_id in enumerate(ids):
            init = None if init_poses is None else init_poses.get(im_id)
            intr = scene.cameras[im_id].intrinsics
            group_views_.append(View(preds[k].nocs, preds[k].mask, intr, T[k], init, name=im_id,
                                     candidates=tuple(preds[k].candidates()) + tuple(extra[k]),
                                     recrop=_recrop(group_detector, im_id, intr, model.center, scene.image_size)
                                     if recrop_ok else None))
        res = refiner.refine(group_views_)
        init_time = res.timings.get("init", 0.0)
        refine_time = res.timings.get("total", 0.0) - init_time
        view_info = []
        for k, rep in enumerate(res.views):
            view_info.append({"im_id": ids[k], "status": rep.status,
                              "pnp": None if rep.pnp is None else (rep.pnp.reason or "ok"),
                              "score": rep.score, "iou": rep.iou, "candidate": rep.candidate,
                              "recropped": rep.recropped,
                              "residual_median_mm": _num(rep.residual_median), "flagged_at": rep.flagged_at})
        ref_scores = {}
        if res.reference_choice is not None:
            ref_scores = {str(ids[k]): _num(s) for k, s in enumerate(res.reference_choice.scores)}
            if res.joint is not None:
                ref_scores["joint"] = _num(res.reference_choice.joint_score)
        reports.append(GroupReport(ids, ids[res.reference] if res.ok else None, ref_scores, res.loss_init,
                                   res.loss_final, res.iterations, refine_time, init_time, view_info,
                                   res.reference_choice.source if res.reference_choice is not None else None,
                                   detect_info,
                                   res.reference_choice.joint_rank if res.reference_choice is not None and
                                   res.reference_choice.source == "joint" else None,
                                   bool(res.kept_initial), res.agreement_init, res.agreement_final))
        if not res.ok:
            log(f"group {ids}: no view had an initial pose; no estimate written")
            continue
        per_image = (init_time + refine_time) / len(ids)
        for k, im_id in enumerate(ids):
            P = res.poses[k]
            estimates.append(PoseEstimate(scene.scene_id, im_id, obj_id, float(np.clip(res.views[k].score, 0, 1)),
                                          P[:3, :3].copy(), P[:3, 3].copy(), per_image))
    return estimates, reports
