"""Scripted refinement of one object through a BOP scene: the engine of ``mirefine refine``.

Reads the predictions (``{im_id:06d}_{obj_id:06d}.npz``), the intrinsics and the camera motion,
splits the frames into groups of N views (:func:`plan_scene`), refines each group
(:func:`refine_group`) and returns one BOP pose estimate per image plus a report per group.

Camera motion: the scene's ``cam_R_w2c``/``cam_t_w2c`` when it has them; otherwise (LM-O has
none) the paper's protocol: a group's relative camera transforms come from the ground truth of the
object being refined (world = the model's frame), optionally with added noise.
"""
from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from mirefine.core.errors import ConfigError, InputError, NothingToRefine, OutputExists
from mirefine.core.interrupts import check_interrupt
from mirefine.data.bop import BopModels, BopScene
from mirefine.data.group_shards import GroupShards, estimate_of
from mirefine.data.predictions import crop_to_image, prediction_path, read_prediction
from mirefine.data.results import PoseEstimate
from mirefine.data.starts import read_object_mask, starting_poses  # noqa: F401  (starting_poses: part of this API)
from mirefine.models.symmetry import symmetries_for
from mirefine.pipelines.group_report import GroupReport
from mirefine.refine.config import START_LOSSES, RefineConfig
from mirefine.refine.grouping import STRATEGIES, group_views
from mirefine.refine.noise import perturb_extrinsics
from mirefine.refine.refiner import MultiViewRefiner
from mirefine.refine.types import RefineResult, View

RELATIVE_POSE_SOURCES = ("auto", "extrinsics", "gt")


@dataclass(frozen=True)
class SceneRunConfig:
    """How a scene's frames become groups, and where their relative cameras come from.

    Attributes:
        views: views per group (the last group may be smaller).
        strategy: how groups are drawn: ``closest``, ``random`` or ``furthest`` (:mod:`mirefine.refine.grouping`).
        seed: seeds the grouping and the relative-pose noise.
        relative_poses: camera motion: ``extrinsics`` (scene_camera.json), ``gt`` (the object's
            ground truth, the paper's protocol) or ``auto`` (extrinsics when present, else gt).
        rel_noise_rot: relative-pose rotation noise, degrees (std per axis; the paper's noise table).
        rel_noise_trans: relative-pose translation noise, as a fraction of the diameter (3 sigma).
        fill_views: with starting poses from elsewhere (the losses ``image`` and ``consensus``),
            the groups are drawn over every image with a camera (and, for ``gt`` camera motion,
            the object's ground truth), also those the estimator gave no pose: they get the
            group's pose. Off: only the images with a starting pose are grouped.
    """

    views: int = 4
    strategy: str = "random"
    seed: int = 0
    relative_poses: str = "auto"
    rel_noise_rot: float = 0.0
    rel_noise_trans: float = 0.0
    fill_views: bool = True

    def __post_init__(self):
        if isinstance(self.views, bool) or int(self.views) != self.views or self.views < 1:
            raise ConfigError("SceneRunConfig", "views", f"must be a positive integer, got {self.views!r}")
        if self.strategy not in STRATEGIES:
            raise ConfigError("SceneRunConfig", "strategy", f"must be one of {STRATEGIES}, got {self.strategy!r}")
        if self.relative_poses not in RELATIVE_POSE_SOURCES:
            raise ConfigError("SceneRunConfig", "relative_poses",
                              f"must be one of {RELATIVE_POSE_SOURCES}, got {self.relative_poses!r}")
        for name in ("rel_noise_rot", "rel_noise_trans"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v >= 0):
                raise ConfigError("SceneRunConfig", name, f"must be a number >= 0, got {v!r}")

    @property
    def noisy(self) -> bool:
        return bool(self.rel_noise_rot or self.rel_noise_trans)


@dataclass
class ScenePlan:
    """The frames of one object in a scene and how they are grouped.

    Attributes:
        obj_id: the object.
        pred_dir: the prediction folder.
        frames: the images with a prediction (and, for ``gt`` camera motion, the object's ground truth).
        source: the camera motion used, ``extrinsics`` or ``gt``.
        world_to_camera: per frame ``(4, 4)``, the cameras in the common world frame.
        gt: the object's ground truth per image where the camera motion or its noise needs it.
        groups: the groups, as lists of im_ids.
    """

    obj_id: int
    pred_dir: Path
    frames: list
    source: str
    world_to_camera: dict
    gt: dict
    groups: list


def plan_scene(scene: BopScene, obj_id: int, run: SceneRunConfig, pred_dir=None, im_ids=None, log=print,
               starts: dict | None = None) -> ScenePlan:
    """The frames of ``obj_id`` that have predictions (or, given ``starts`` for the losses that start
    from given poses, ``{im_id: (4, 4)}``: those with a starting pose, and with
    ``run.fill_views`` every other image with a camera too), their cameras and their groups
    (``run``)."""
    pred_dir = Path(pred_dir) if pred_dir is not None else scene.path / "pred"
    if starts is None and not pred_dir.is_dir():
        raise NothingToRefine(f"prediction folder not found: {pred_dir} (run `mirefine predict` or pass --pred)")
    source = run.relative_poses
    if source == "auto":
        source = "extrinsics" if scene.has_extrinsics else "gt"
    if source == "extrinsics" and not scene.has_extrinsics:
        raise InputError(f"{scene.path / 'scene_camera.json'}: images lack cam_R_w2c/cam_t_w2c; use "
                         "relative_poses='gt' (--relative-poses gt) or `mirefine cameras-from-gt`")
    gt = scene.gt_of(obj_id) if (source == "gt" or run.noisy) else {}
    wanted = scene.im_ids if im_ids is None else list(dict.fromkeys(int(i) for i in im_ids))   # each image once
    frames, skipped = [], []
    for im_id in wanted:
        if im_id not in scene.cameras:
            raise InputError(f"im_id {im_id} is not in {scene.path / 'scene_camera.json'}")
        if starts is not None:
            has_input = run.fill_views or im_id in starts
        else:
            has_input = prediction_path(pred_dir, im_id, obj_id).is_file()
        if not has_input or (source == "gt" and im_id not in gt):
            skipped.append(im_id)
            continue
        frames.append(im_id)
    if skipped:
        why = ("no starting pose" if starts is not None else "no prediction file") + \
            (" or no ground truth of the object" if source == "gt" else "")
        log(f"note: {len(skipped)} image(s) skipped ({why}): {skipped[:10]}{' ...' if len(skipped) > 10 else ''}")
    if starts is not None and not any(i in starts for i in frames):
        frames = []
    if not frames:
        if starts is not None:
            raise NothingToRefine(f"no image of {scene.path} has a starting pose for obj_id {obj_id}")
        raise NothingToRefine(f"no image of {scene.path} has a prediction for obj_id {obj_id} in {pred_dir}")
    if source == "gt":
        log(f"relative camera transforms from the ground truth of obj {obj_id} (the paper's protocol)")
        w2c = {i: gt[i].model_to_camera for i in frames}
    else:
        w2c = {i: scene.cameras[i].world_to_camera for i in frames}
    if run.views > len(frames):
        log(f"note: {run.views} views per group asked, but only {len(frames)} image(s) have predictions: one group "
            f"of {len(frames)}")
    groups = group_views(np.stack([w2c[i] for i in frames]), run.views, run.strategy, run.seed)
    return ScenePlan(obj_id, pred_dir, frames, source, w2c, gt, [[frames[k] for k in g] for g in groups])


def _recrop(detector, name, intrinsics, center, image_size):
    """The view's ``View.recrop``: the detector's prediction where a model-to-camera pose puts the
    object's ``center``, image-sized."""
    def recrop(model_to_camera):
        c = detector.predict_at(name, intrinsics, model_to_camera[:3, :3] @ center + model_to_camera[:3, 3])
        return None if c is None else crop_to_image(*c, *image_size)
    return recrop


def group_cameras(plan: ScenePlan, ids: list, run: SceneRunConfig, model, rng) -> np.ndarray:
    """``(V, 4, 4)`` the group's cameras, with the relative-pose noise of ``run`` drawn from ``rng``
    (every view but the first perturbed about the object's centre)."""
    T = np.stack([plan.world_to_camera[i] for i in ids])
    if not run.noisy:
        return T
    if plan.source == "gt":
        centre = model.center
    else:
        if ids[0] not in plan.gt:
            raise InputError(f"relative-pose noise needs the object's ground truth (image {ids[0]})")
        g = plan.gt[ids[0]].model_to_camera
        centre = (np.linalg.inv(T[0]) @ np.r_[g[:3, :3] @ model.center + g[:3, 3], 1.0])[:3]
    return perturb_extrinsics(T, run.rel_noise_rot, run.rel_noise_trans, model.diameter, centre, rng, keep=(0,))


def photo_views_of(scene: BopScene, plan: ScenePlan, ids: list, cameras: np.ndarray, init_poses: dict,
                   masks_dir=None, photographs: bool = True) -> list:
    """The image loss's views of the group ``ids``: photographs (with ``photographs``), starts and,
    from ``masks_dir``, object masks (no predictions)."""
    views = []
    for k, im_id in enumerate(ids):
        mask = None if masks_dir is None else read_object_mask(masks_dir, im_id, plan.obj_id, scene.image_size)
        views.append(View(None, None, scene.cameras[im_id].intrinsics, cameras[k], init_poses.get(im_id), name=im_id,
                          rgb=scene.load_rgb(im_id) if photographs else None, object_mask=mask))
    return views


def photograph(scene: BopScene, im_id: int, loss: str, log=print):
    """The photograph of ``im_id`` for the image terms: read for ``nocs+image`` (an unreadable one
    is an error naming the file), for ``auto`` where readable (None and a note otherwise), None
    for ``nocs``."""
    if loss == "nocs":
        return None
    if loss == "auto":
        try:
            return scene.load_rgb(im_id)
        except InputError as exc:
            log(f"note: {exc}: --loss auto refines this group with the nocs loss")
            return None
    return scene.load_rgb(im_id)


def group_views_of(scene: BopScene, plan: ScenePlan, ids: list, cameras: np.ndarray, model, init_poses=None,
                   group_detector=None, log=print, loss: str = "nocs", masks_dir=None):
    """The refiner's views of the group ``ids`` (their predictions, detection candidates and, with
    ``group_detector``, the multi-view detection's crops and re-crops) and the vote's record."""
    preds = [read_prediction(prediction_path(plan.pred_dir, im_id, plan.obj_id), scene.image_size) for im_id in ids]
    extra, detect_info = [[] for _ in ids], None
    if group_detector is not None and all(p.detect_prob is None for p in preds):
        log(f"note: the prediction files of {ids} hold no detection heatmap (detect_prob; made by an older "
            "`mirefine predict`): no multi-view vote for them, only the re-crop at the joint pose")
    if group_detector is not None:
        t0 = time.perf_counter()
        found, crops = group_detector(ids, [p.detect_prob for p in preds], [scene.cameras[i].intrinsics for i in ids],
                                      cameras)
        w, h = scene.image_size
        for k, view_crops in enumerate(crops):
            extra[k].extend(crop_to_image(*c, w, h) for c in view_crops)
        if found:
            detect_info = {"score": found[0].score, "evidence": [float(e) for e in found[0].evidence],
                           "scores": [d.score for d in found], "crops": sum(len(c) for c in crops),
                           "detect_time_s": time.perf_counter() - t0}
    recrop_ok = group_detector is not None and group_detector.spread_ok(cameras)
    views = []
    for k, im_id in enumerate(ids):
        init = None if init_poses is None else init_poses.get(im_id)
        intr = scene.cameras[im_id].intrinsics
        views.append(View(preds[k].nocs, preds[k].mask, intr, cameras[k], init, name=im_id,
                          candidates=tuple(preds[k].candidates()) + tuple(extra[k]),
                          recrop=_recrop(group_detector, im_id, intr, model.center, scene.image_size)
                          if recrop_ok else None, rgb=photograph(scene, im_id, loss, log),
                          object_mask=None if masks_dir is None or loss == "nocs" else
                          read_object_mask(masks_dir, im_id, plan.obj_id, scene.image_size)))
    return views, detect_info


def estimates_of(scene: BopScene, obj_id: int, ids: list, res: RefineResult, report: GroupReport) -> list:
    """One :class:`PoseEstimate` per image of a refined group (its score: the view's agreement;
    its time: the group's, shared by its images)."""
    per_image = (report.init_time_s + report.time_s) / len(ids)
    return [PoseEstimate(scene.scene_id, im_id, obj_id, float(np.clip(res.views[k].score, 0, 1)),
                         res.poses[k][:3, :3].copy(), res.poses[k][:3, 3].copy(), per_image)
            for k, im_id in enumerate(ids)]


def refine_group(refiner: MultiViewRefiner, scene: BopScene, plan: ScenePlan, ids: list, cameras: np.ndarray, model,
                 init_poses: dict | None = None, group_detector=None, log=print,
                 masks_dir=None, outcome_log=None) -> tuple[list, GroupReport]:
    """Refine the group ``ids`` of ``plan`` seen by ``cameras`` (:func:`group_cameras`): its
    :class:`PoseEstimate` per image (empty when no view had an initial pose) and its report.
    ``outcome_log``: where a group refined from given poses says what won and why
    (:func:`outcome_line`)."""
    if refiner.config.loss in START_LOSSES:
        views = photo_views_of(scene, plan, ids, cameras, init_poses or {}, masks_dir,
                               photographs=refiner.config.loss == "image")
        detect_info = None
    else:
        views, detect_info = group_views_of(scene, plan, ids, cameras, model, init_poses, group_detector, log,
                                            refiner.config.loss, masks_dir)
    res = refiner.refine(views)
    report = GroupReport.of(ids, res, detect_info)
    if res.ok and res.consensus is not None and outcome_log is not None:
        outcome_log(f"group {ids}: {outcome_line(report)}")
    return (estimates_of(scene, plan.obj_id, ids, res, report) if res.ok else []), report


def outcome_line(report: GroupReport) -> str:
    """What won in a group refined from given poses, and why: the consensus's support, the
    contest's winner, how far the refinement moved and the judge's verdict."""
    c = report.consensus
    text = (f"consensus of {c['support']} of {c['hypotheses']} start(s) (medoid image {c['medoid']}, clusters "
            f"{c['clusters']})")
    if report.loss == "consensus" or report.contest is None:
        return text + ", no renders"
    k = report.contest
    text += f"; contest won by {k['winner']} (image cost {min(k['costs']):.3f}"
    text += ")" if len(k["costs"]) == 1 else f" against {sorted(k['costs'])[1]:.3f})"
    a = report.acceptance
    if a is not None and not a["accepted"]:
        return text + (f"; the judge kept it: the refined pose costs less in {a['views_better']} of "
                       f"{len(a['views_start'])} views")
    return text + f"; refined, {100 * k['moved']:.1f}% of the diameter from it, " \
        f"{100 * k['from_consensus']:.1f}% from the consensus"


def object_refiner(models: BopModels, obj_id: int, config: RefineConfig) -> tuple[MultiViewRefiner, object]:
    """``(refiner, model)`` for ``obj_id``: its mesh, and a refiner with its symmetries (models_info)."""
    model = models.load(obj_id)
    symmetries = symmetries_for(models.info_of(obj_id), config.symmetry_steps)
    return MultiViewRefiner(model, config, symmetries=symmetries), model


def refine_scene(models: BopModels, scene: BopScene, obj_id: int, run: SceneRunConfig = SceneRunConfig(),
                 config: RefineConfig = RefineConfig(), pred_dir=None, init_poses: dict | None = None, im_ids=None,
                 refiner: MultiViewRefiner | None = None, group_detector=None, progress: bool = False,
                 shards: GroupShards | None = None, done: dict | None = None, log=print, masks_dir=None):
    """Refine ``obj_id`` in every image of ``scene`` in the groups of ``run`` (:class:`SceneRunConfig`).

    Args:
        config: the refiner's settings (unless ``refiner`` is given: its own).
        pred_dir: prediction folder (default ``SCENE/pred``).
        init_poses: ``{im_id: (4, 4)}`` initial poses from another method; PnP where absent.
        im_ids: restrict to these images.
        group_detector: a :class:`mirefine.nets.group_detect.GroupDetector`: per group, the object's
            centre is voted from the views' detection heatmaps (kept in the prediction files) and
            each view's crop around it is offered to the joint PnP as one more candidate; the
            views also get the detector's re-crop at the joint pose (``RefineConfig.recrop``).
            Neither for a group whose views span less than its ``min_spread_deg`` (default 0).
        shards: keep each finished group there as it finishes (:class:`GroupShards`); ``done``: the
            groups an interrupted run kept (``GroupShards.open``), taken as they are instead of refined
            again. The relative-pose noise of every group is drawn in order either way, so a resumed
            run gives the rows of an uninterrupted one.
        masks_dir: object masks from elsewhere for the image loss (:func:`object_mask_path`).

    With ``config.loss`` ``image`` or ``consensus`` (the refiner's) the groups are made of the
    images with a starting pose in ``init_poses`` (needed; with ``run.fill_views`` the other images
    too, which get the group's pose) and refined from their photographs (or, ``consensus``, given
    the robust consensus of the starts); no prediction is read.

    Returns ``(estimates, reports)``: a :class:`PoseEstimate` per image of every group that got
    a pose, and a :class:`GroupReport` per group.
    """
    refiner, model = object_refiner(models, obj_id, config) if refiner is None else (refiner, models.load(obj_id))
    image_loss = refiner.config.loss in START_LOSSES
    if image_loss and not init_poses:
        raise InputError(f"the {refiner.config.loss} loss needs starting poses (init_poses; on the command line --init "
                         "START.csv, a BOP results CSV of any estimator): it starts from them, without predictions")
    if image_loss and group_detector is not None:
        raise InputError("the multi-view detection (--group-detect) works on the network's predictions; the "
                         f"{refiner.config.loss} loss has none")
    plan = plan_scene(scene, obj_id, run, pred_dir, im_ids, log, starts=init_poses if image_loss else None)
    rng = np.random.default_rng(run.seed)
    estimates, reports = [], []
    warned = [False]

    def warn_once(message):
        if not warned[0]:
            warned[0] = True
            log(message)

    groups, say = plan.groups, log
    if progress:
        import sys

        from tqdm import tqdm

        groups = tqdm(groups, desc=f"obj {obj_id}: groups of {run.views}", unit="group", initial=0)

        def say(message):
            tqdm.write(message, file=sys.stderr)
    done = done or {}
    for k, ids in enumerate(groups):
        check_interrupt()                                         # a Ctrl-C that native code swallowed
        cameras = group_cameras(plan, ids, run, model, rng)       # every group: the noise stream stays the same
        if k in done:
            if list(done[k]["im_ids"]) != list(ids):
                raise OutputExists(f"finished group {k} holds images {done[k]['im_ids']} but the plan's group {k} is "
                                   f"{ids} (the predictions changed since the run started)", "to start afresh")
            group_estimates = [estimate_of(row) for row in done[k]["estimates"]]
            report = GroupReport.from_json(done[k]["report"])
        else:
            group_estimates, report = refine_group(refiner, scene, plan, ids, cameras, model, init_poses,
                                                   group_detector, warn_once, masks_dir, outcome_log=say)
            if shards is not None:
                shards.write(k, scene.scene_id, obj_id, ids, group_estimates, report.to_json())
        reports.append(report)
        if not group_estimates:
            log(f"group {ids}: no view had an initial pose; no estimate written")
        estimates += group_estimates
    return estimates, reports
