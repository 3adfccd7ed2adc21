"""Multi-view pose refinement with the differentiable renderer (the paper's steps 3-5).

    refiner = MultiViewRefiner(model)                   # full model: its box defines NOCS
    result = refiner.refine([View(nocs, mask, K, world_to_camera), ...])
    result.pose_reference, result.poses, result.views, result.loss_history

Per group of views of one static object, each step in its own module:

1. **Initial poses** (:mod:`mirefine.refine.initialization`): per view EPnP + RANSAC on the
   predicted dense correspondences, or a pose given by the caller; the group's joint multi-view
   PnP, its winner and runners-up. A view without prediction or whose PnP fails is reported.
2. **Crops** (:mod:`mirefine.refine.crops`): per view a square crop around the predicted mask.
3. **The start** (:mod:`mirefine.refine.start`): the paper's reference-frame pick among the views'
   own poses and the joint poses, each rendered against its own predictions; the one that explains
   most of the views' predicted pixels starts.
4. **The descent** (:mod:`mirefine.refine.descent`): Adam on the pose update with the paper's
   robust loss (:mod:`mirefine.refine.loss`), wrong views dropped and re-admitted, the safeguard.

With ``RefineConfig.loss == "image"`` the views need photographs and starting poses instead of
predictions, and :mod:`mirefine.refine.image_refine` takes steps 2-4 with the image terms; with
``nocs+image`` (or ``auto`` where every view has its photograph) the descent adds the image terms
to the paper's loss.

Frames: the descent's world frame is the reference camera. ``Xi_ref->f`` maps reference camera
coordinates to view f's: ``Xi = world_to_camera_f @ inv(world_to_camera_ref)``.
"""
from __future__ import annotations

import time
from dataclasses import replace
from typing import Sequence

import numpy as np

from mirefine.core.errors import InputError
from mirefine.core.geometry import invert_rigid
from mirefine.models import ObjectModel
from mirefine.refine.config import RefineConfig
from mirefine.refine.crops import crop_views
from mirefine.refine.descent import ImageLoss, descend
from mirefine.refine.gauss_newton import solve as solve_gauss_newton
from mirefine.refine.image_refine import image_pick, refine_with_images
from mirefine.refine.image_terms import ImageTerms
from mirefine.refine.initialization import (
    Initialization,
    hypotheses_of,
    initial_poses,
    joint_pose,
    with_recrops,
)
from mirefine.refine.scoring import Scorer
from mirefine.refine.start import Start, choose_start, recrop_missed
from mirefine.refine.types import RefineResult, ViewReport
from mirefine.render.backends import make_renderer


class MultiViewRefiner:
    """Refines the pose of one object from a group of views (see the module docstring).

    Args:
        model: the object; the full model, whose box defines the NOCS (it is decimated to
            ``config.faces`` for rendering; the box and diameter are kept).
        config: :class:`RefineConfig`.
        symmetries: ``(S, 4, 4)`` model-frame symmetry transforms (identity first), e.g. from
            :func:`mirefine.models.symmetry.symmetries_for`; None for none.
        variant: Mitsuba variant (``config.backend == "mitsuba"``).

    The renderer (for Mitsuba: one scene per number of views) is built once and reused across
    groups.
    """

    def __init__(self, model: ObjectModel, config: RefineConfig = RefineConfig(), symmetries=None,
                 variant: str | None = None):
        if not isinstance(model, ObjectModel):
            raise InputError(f"model must be an ObjectModel, got {type(model).__name__}")
        self.model = model
        self.config = config
        self.render_model = model.decimated(config.faces)
        self.renderer = make_renderer(config.backend, self.render_model, config.render_size, config.render_size,
                                      variant=variant, softras=config.softras)
        self.symmetries = None if symmetries is None or len(symmetries) <= 1 else np.asarray(symmetries, dtype=np.float64)

    def initial_poses(self, views: Sequence) -> list:
        """Per view its own PnP (or its given pose), None without prediction."""
        return initial_poses(views, self.model, self.config.pnp)

    def joint_initial_pose(self, views: Sequence, inits: list, hypotheses: Sequence = ()):
        """The group's joint PnP (:func:`mirefine.refine.initialization.joint_pose`)."""
        return joint_pose(views, inits, self.model, self.config, self.symmetries, hypotheses)

    def initialize(self, views: Sequence) -> Initialization:
        """Each view's own PnP and the joint PnP, again with the views' re-crops at the joint pose
        (``RefineConfig.recrop``) where the views carry them."""
        t0 = time.perf_counter()
        inits = self.initial_poses(views)
        t1 = time.perf_counter()
        joint = self.joint_initial_pose(views, inits)
        if self.config.recrop and joint is not None and joint.ok and any(v.recrop is not None for v in views):
            views = with_recrops(views, joint.pose)
            joint = self.joint_initial_pose(views, inits, [joint.pose])
        return Initialization(list(views), inits, joint, hypotheses_of(joint),
                              timings={"pnp": t1 - t0, "joint_pnp": time.perf_counter() - t1})

    def crop(self, views: Sequence):
        """:func:`mirefine.refine.crops.crop_views` of ``views`` with this refiner's settings."""
        return crop_views(views, self.model, self.config.render_size, self.config.crop_margin, self.symmetries)

    def scorer(self) -> Scorer:
        return Scorer(self.renderer, self.render_model, self.config, self.model.diameter)

    def refine(self, views: Sequence) -> RefineResult:
        """Refine the object's pose from ``views`` (see the module docstring)."""
        t_start = time.perf_counter()
        views = list(views)
        if not views:
            raise InputError("refine: at least one view is needed")
        for i, v in enumerate(views):
            v.check(i)
        loss = self.loss_for(views)
        if loss in ("image", "consensus"):
            return refine_with_images(views, self.model, self.render_model, self.renderer, self.config,
                                      self.symmetries)
        missing = [v.name if v.name is not None else i for i, v in enumerate(views) if not v.has_prediction]
        if missing:
            raise InputError(f"refine: views {missing} have no prediction (nocs and mask), which the '{self.config.loss}' "
                             "loss needs; give their predictions, or use loss='image' with photographs and starts")
        init = self.initialize(views)
        t_init = time.perf_counter()
        reports = [ViewReport(i, v.name, status, r)
                   for i, (v, r, status) in enumerate(zip(init.views, init.inits, init.statuses()))]
        active = [i for i, r in enumerate(reports) if r.status == "used"]
        result = RefineResult(ok=False, initial_poses=[None if r is None or not r.ok else r.pose for r in init.inits],
                              views=reports, joint=init.joint)
        if not active:
            result.timings = {"init": t_init - t_start, "reference": 0.0, "refine": 0.0,
                              "total": time.perf_counter() - t_start}
            return result
        scorer = self.scorer()
        contest, pick = {}, None
        if loss == "nocs+image":
            views_on = [init.views[i] for i in active]
            pick = image_pick(views_on, np.stack([v.world_to_camera for v in views_on]), self.renderer,
                              self.render_model, self.config.render_size, self.config.image, contest)
        start = choose_start(scorer, init, active, reports, self.crop, pick=pick)
        if self.config.recrop_missed:
            start = recrop_missed(scorer, start, self.crop, reports)
        t_ref = time.perf_counter()
        cameras = start.cropped.relative_cameras(start.reference)
        image = None
        if loss == "nocs+image" and self._frames(start, cameras):
            image = self.image_loss(start, cameras)
        elif loss == "nocs+image":
            loss = "nocs"             # a start that some view cannot frame: no photograph crops, the paper's loss
        if self.config.solver == "gauss_newton":
            descent = solve_gauss_newton(scorer, start.pose, cameras, start.cropped, start.reference,
                                         [reports[i] for i in start.active], self.model.center, image=image)
            result.solver = "gauss_newton"
        else:
            descent = descend(scorer, start.pose, cameras, start.cropped, start.reference,
                              [reports[i] for i in start.active], self.model.center, image=image)
            result.solver = "adam"
        if image is not None and (self.config.image.accept
                                  or (self.config.image.overrule and descent.set_aside is not None)):
            result.acceptance = self._judge(start, cameras, descent)
        result.loss = loss
        result.contest = contest or None
        for name in ("loss_history", "scale_history", "residual_history", "pose_history", "iterations", "converged",
                     "agreement_init", "agreement_final", "kept_initial"):
            setattr(result, name, getattr(descent, name))
        t_opt = time.perf_counter()
        self._finish(result, scorer, start, cameras, descent, reports)
        result.timings = {"init": t_init - t_start, "reference": t_ref - t_init, "refine": t_opt - t_ref,
                          "total": time.perf_counter() - t_start, **init.timings}
        return result

    def loss_for(self, views: Sequence) -> str:
        """The loss this group is refined with: ``RefineConfig.loss``, ``auto`` resolved (nocs+image
        when every view carries its photograph, nocs otherwise)."""
        loss = self.config.loss
        if loss == "auto":
            return "nocs+image" if all(v.rgb is not None for v in views) else "nocs"
        if loss == "nocs+image":
            missing = [v.name if v.name is not None else i for i, v in enumerate(views) if v.rgb is None]
            if missing:
                raise InputError(f"refine: views {missing} have no photograph (View.rgb), which loss='nocs+image' "
                                 "needs; give them, or use loss='auto' (nocs where a photograph is missing)")
        return loss

    def image_loss(self, start: Start, cameras) -> ImageLoss:
        """The image terms of ``nocs+image`` for the active views of ``start``: their photographs
        cropped around the start (``ImageTermsConfig.crop_margin``), in the frame of ``cameras``."""
        from mirefine.core.geometry import Cameras

        cfg = self.config
        views = [start.views[i] for i in start.active]
        terms = ImageTerms.for_views(views, [cameras.world_to_camera[f] @ start.pose for f in range(len(views))],
                                     self.renderer, self.render_model, cfg.render_size, cfg.image,
                                     color_model=self.model)
        return ImageLoss(terms, Cameras(terms.photos.intrinsics, cameras.world_to_camera), cfg.image_weight, cfg.image)

    def _judge(self, start: Start, cameras, descent) -> dict:
        """The photographs judge the descent (each pose's image cost on crops and a render of its
        own, at the contest's scale). Where the safeguard returned the start in place of the
        refined pose (``ImageTermsConfig.overrule``), the refined pose is restored if it costs
        less; else (``ImageTermsConfig.accept``) the start is returned if the refined pose costs
        more. The record names the ``test`` and both costs."""
        from mirefine.refine.image_refine import candidate_costs

        cfg = self.config
        views = [start.views[i] for i in start.active]
        overrule = cfg.image.overrule and descent.set_aside is not None
        refined = descent.set_aside if overrule else descent.pose
        costs = candidate_costs(views, cameras.world_to_camera, [start.pose, refined], self.renderer,
                                self.render_model, cfg.render_size, cfg.image)
        if overrule:
            accepted = bool(costs[1] < costs[0])
            if accepted:
                descent.pose, descent.kept_initial, descent.render = refined, False, None
        else:
            accepted = not costs[1] > costs[0]
            if not accepted:
                descent.pose, descent.kept_initial, descent.render = start.pose.copy(), True, None
        return {"test": "overrule" if overrule else "accept", "cost_start": _finite(costs[0]),
                "cost_refined": _finite(costs[1]), "accepted": bool(accepted)}

    def _frames(self, start: Start, cameras) -> bool:
        """Whether every active view's photograph can be cropped around the start."""
        from mirefine.refine.photo import frames

        views = [start.views[i] for i in start.active]
        return all(frames(self.render_model, cameras.world_to_camera[f] @ start.pose, v.intrinsics)
                   for f, v in enumerate(views))

    def _finish(self, result: RefineResult, scorer: Scorer, start: Start, cameras, descent, reports) -> None:
        """The per-view statistics at the refined pose, the pose carried into every view of the
        group (the skipped ones included) and the contest's scores over the whole group."""
        import torch

        cfg = self.config
        c, T_final, weights = start.cropped, descent.pose, descent.weights
        with torch.no_grad():                       # one render for both scales (the solver's, if it has it)
            terms, out = scorer.evaluate(torch.as_tensor(T_final), cameras, c.points, c.mask, weights=weights,
                                         out=descent.render)
            fixed, _ = scorer.evaluate(torch.as_tensor(T_final), cameras, c.points, c.mask,
                                       scale=cfg.reference_scale * self.model.diameter, out=out)
        result.loss_final = float(terms.total)
        result.loss_init = result.loss_history[0] if result.loss_history else result.loss_final
        for k, i in enumerate(start.active):
            rep = reports[i]
            on = fixed.residuals[k][(c.mask[k] * out.mask[k]) > 0]
            rep.overlap = int(fixed.overlap[k])
            rep.iou = float(fixed.iou[k])
            rep.residual_median = float(on.median()) if on.numel() else float("nan")
            rep.mean_rho = float(fixed.per_view[k] / max(rep.overlap, 1))
            seen = float((c.mask[k] > 0).sum())
            rep.score = float((on < cfg.score_scale * self.model.diameter).sum()) / seen if seen > 0 else 0.0
            if weights[k] == 0:
                rep.status = "dropped_wrong"
        active, n = start.active, len(start.views)
        ref = active[start.reference]
        w2c_all = np.stack([np.asarray(v.world_to_camera, dtype=np.float64) for v in start.views])
        result.poses = np.stack([w2c_all[f] @ invert_rigid(w2c_all[ref]) @ T_final for f in range(n)])
        result.start_poses = np.stack([w2c_all[f] @ invert_rigid(w2c_all[ref]) @ start.pose for f in range(n)])
        choice = start.choice
        scores, agreements = np.full(n, np.nan), np.full(n, np.nan)
        losses, ious = np.full((n, n), np.nan), np.full((n, n), np.nan)
        scores[active], agreements[active] = choice.scores, choice.agreement_views
        losses[np.ix_(active, active)], ious[np.ix_(active, active)] = choice.losses, choice.ious
        result.ok = True
        result.reference = ref
        result.pose_reference = T_final
        result.reference_choice = replace(choice, index=ref, scores=scores, losses=losses, ious=ious,
                                          agreement_views=agreements)


def _finite(x) -> float | None:
    """``x`` as a float, None where it is not finite (a pose some view cannot frame)."""
    return float(x) if np.isfinite(x) else None
