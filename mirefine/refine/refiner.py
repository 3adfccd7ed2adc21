"""Multi-view pose refinement with the differentiable renderer (the paper's steps 3-5).

    refiner = MultiViewRefiner(model)                   # full model: its box defines NOCS
    result = refiner.refine([View(nocs, mask, K, world_to_camera), ...])
    result.pose_reference, result.poses, result.views, result.loss_history

Per group of views of one static object:

1. **Initial poses**: per view, EPnP + RANSAC on the predicted dense correspondences
   (:mod:`mirefine.init.pnp`), or a pose given by the caller. A view without prediction or
   whose PnP fails is reported and skipped.
2. **Crops**: per view a square crop around the predicted mask resampled to ``render_size``
   (intrinsics recomputed, maps resampled with nearest neighbour).
3. **Reference frame** (:func:`select_reference`): each view's initial pose is carried into every
   view by the relative camera transforms and scored by the paper's criterion. Beyond the
   paper, the group's joint PnP (:mod:`mirefine.init.multiview_pnp`: one RANSAC over every
   view's correspondences) gives its winner and distinct runners-up; the views' own poses (the
   paper's pick among them) and those are rendered, each against its own predictions (the views'
   main ones for the views' poses, the detection candidates a joint pose chose), and the one
   that explains most of the views' predicted pixels starts the refinement (:class:`ReferenceChoice`).
4. **Wrong views**: a view whose residual at the reference pose is far above the reference
   view's (or whose masks barely overlap) is dropped (weight 0) and flagged; checked again
   during the optimization, so a view can come back.
5. **Optimization** of ``T_delta`` (6D rotation + translation, about the object's centre in the
   reference camera) with Adam on the paper's robust loss (:mod:`mirefine.refine.loss`).

Frames: the optimization's world frame is the reference camera. ``Xi_ref->f`` maps reference
camera coordinates to view f's: ``Xi = world_to_camera_f @ inv(world_to_camera_ref)``. The pose
update is ``T(delta) = [R_d, (I - R_d) c + t_d] @ T_pr`` with ``c`` the model's box centre in the
reference camera: rotating about the object itself decouples rotation from translation (about
the camera origin a small rotation would swing the object by its distance, ~10x its size).
The translation is optimized in units of the model's diameter so that one learning rate fits
every object size.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field, replace
from typing import Sequence

import numpy as np

from mirefine.core.errors import InputError
from mirefine.core.geometry import Cameras, Intrinsics, as_rigid, invert_rigid, pose_change
from mirefine.init.multiview_pnp import JointHypothesis, MultiViewPnPConfig, MultiViewPnPResult, multiview_pnp
from mirefine.init.pnp import PnPConfig, PnPResult, pnp_from_nocs
from mirefine.models import DEFAULT_FACE_COUNT, ObjectModel
from mirefine.core.crop import crop_around_mask
from mirefine.render.softras import SoftRasConfig
from mirefine.refine.loss import multiview_nocs_loss

#: Renderer backends of the refiner.
BACKENDS = ("mitsuba", "softras")


@dataclass(frozen=True)
class RefineConfig:
    """Settings of the refiner (one place for every default).

    Attributes:
        iterations: maximum optimization steps (the paper: 50).
        lr_rotation: Adam step size of the 6D rotation parameters (about radians per step).
        lr_translation: Adam step size of the translation, in model diameters per step.
        lr_final_fraction: cosine schedule from the learning rates down to this fraction of them.
        scale_factor: the loss scale ``c = scale_factor * median(e)`` (the paper: 2).
        reference_scale: fixed ``c`` for scoring reference candidates, as a fraction of the
            diameter. With the median-based ``c`` the mean rho is nearly the same for every
            candidate (it normalizes itself), so it cannot rank them. At 5% of the diameter rho
            saturates near 1 for any candidate off by ~10%, and a wholly wrong view won the
            reference in 1 of 12 four-view groups; 15% ranked all 12 right (benchmark seeds).
        wrong_view_checks: iterations at which views are checked (dropped or re-admitted). Not at
            0: the reference's initial pose, carried into the other views, can be off enough to
            make good views look wrong.
        score_scale: a view's reported ``score`` counts predicted pixels whose residual is below
            this fraction of the diameter.
        render_size: crop and render resolution in pixels (the paper: 128).
        crop_margin: the crop's side is the predicted mask box's longer side times 1 + this.
        faces: the rendered mesh is decimated to about this many faces (the paper: 1000).
        wrong_view_ratio: a view is dropped as wrong when its median 3D residual is above this
            many times the reference view's ...
        wrong_view_floor: ... and above this fraction of the diameter,
        wrong_view_min_iou: or when its predicted and rendered masks have an IoU below this.
        early_stop_tol: stop when the pose moved less than this (fraction of the diameter, at
            the object's surface) for ``early_stop_patience`` consecutive iterations.
        early_stop_patience: see ``early_stop_tol``.
        keep_better: return the initial (reference) pose instead of the refined one when it
            agrees better with the predictions (see :meth:`MultiViewRefiner.agreement`): a
            safeguard for single views, where depth is weakly constrained.
        every_view_start: when the joint PnP ran, every view's own PnP pose (each scored with
            the main predictions) enters the start's contest by agreement, not only the paper's
            pick. The paper's score sums each frame's loss and leaves out the frames a pose misses,
            so a wrong pose that fits one view exactly and no other can win it. Off by default:
            on the real LM-O frames (DR4 random, 8 objects x 3 seeds, about 300 groups) it
            changed the result of one group, which it lost (the ape's), and on another set of
            predictions it cost the ape another; it renders 3 more poses per 4-view group. The
            synthetic case it guards against is ``test_every_views_own_pose_enters_the_contest``.
        symmetry_steps: continuous symmetries are discretized into this many rotations for the
            loss's symmetric variants.
        pnp: settings of the initial PnP.
        joint_init: also score the group's joint multi-view PnP as a starting pose (not when
            the caller gives initial poses, nor for a single view). A view whose own PnP failed
            but that has correspondences then takes part too.
        joint_pnp: settings of the joint PnP.
        recrop: where views carry a ``recrop`` (a network that predicts on a crop of the image,
            e.g. :meth:`mirefine.nets.group_detect.GroupDetector.predict_at`), crop each view
            again where the joint PnP's pose puts the object and run the joint PnP once more with
            those predictions as further candidates (and the first pose as a hypothesis). Real
            LM-O (``benchmarks/joint_pnp.py``): joint PnP success, mean of 8 objects, 31.0% ->
            33.0% (duck 59.9 -> 65.3, holepuncher 68.0 -> 73.3, glue 2.7 -> 8.0, the rest equal).
        recrop_missed: a view whose prediction the start misses (predicted and rendered masks'
            IoU below ``wrong_view_min_iou``, so the refinement would drop it) and that carries a
            ``recrop`` predicts again on the crop where the start puts the object, and refines with
            that prediction instead. Such a view's detection found another object; without it the
            refinement often rested on one view, where depth is weakly constrained.
        backend: the renderer: ``"mitsuba"`` (Mitsuba 3 through Dr.Jit, the default) or
            ``"softras"`` (the PyTorch soft rasterizer baseline, :mod:`mirefine.render.softras`).
            Same loss, initialization and optimizer for both.
        softras: settings of the soft rasterizer (its sigma and gamma).
        mask_gradient: let gradients flow through the rendered mask in the loss's indicator
            ``S~ S(T)`` (only the soft rasterizer's mask has any). Off by default: through it
            the loss falls by shrinking the overlap where residuals are large (the paper's
            degenerate solution). Measured with the soft rasterizer on 6 four-view ape groups:
            with it 83% success and 5.9 mm median translation error, without 100% and 1.5 mm.
    """

    iterations: int = 50
    lr_rotation: float = 0.02
    lr_translation: float = 0.01
    lr_final_fraction: float = 0.1
    scale_factor: float = 2.0
    reference_scale: float = 0.15
    score_scale: float = 0.05
    render_size: int = 128
    crop_margin: float = 0.25
    faces: int = DEFAULT_FACE_COUNT
    wrong_view_ratio: float = 3.0
    wrong_view_floor: float = 0.15
    wrong_view_min_iou: float = 0.25
    wrong_view_checks: tuple = (10, 25)
    early_stop_tol: float = 2e-4
    keep_better: bool = True
    every_view_start: bool = False
    early_stop_patience: int = 5
    symmetry_steps: int = 36
    pnp: PnPConfig = PnPConfig()
    joint_init: bool = True
    joint_pnp: MultiViewPnPConfig = MultiViewPnPConfig()
    recrop: bool = True
    recrop_missed: bool = True
    backend: str = "mitsuba"
    softras: SoftRasConfig = SoftRasConfig()
    mask_gradient: bool = False

    def __post_init__(self):
        if int(self.iterations) != self.iterations or self.iterations < 0:
            raise InputError(f"iterations must be an integer >= 0, got {self.iterations!r}")
        for name in ("lr_rotation", "lr_translation", "scale_factor", "reference_scale"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v > 0):
                raise InputError(f"RefineConfig.{name} must be > 0, got {v!r}")
        if int(self.render_size) != self.render_size or self.render_size < 8:
            raise InputError(f"render_size must be an integer >= 8, got {self.render_size!r}")
        if self.backend not in BACKENDS:
            raise InputError(f"RefineConfig.backend must be one of {BACKENDS}, got {self.backend!r}")


@dataclass(frozen=True)
class View:
    """One image of the group.

    Attributes:
        nocs: ``(H, W, 3)`` predicted NOCS in [0, 1] (full image).
        mask: ``(H, W)`` predicted mask.
        intrinsics: the full image's intrinsics.
        world_to_camera: ``(4, 4)`` camera extrinsics in any common world frame (model units).
        init_pose: ``(4, 4)`` model-to-camera initial pose, or None for PnP.
        name: a label for reports (e.g. the im_id).
        candidates: other ``(nocs, mask)`` predictions of the view (the detector's other
            candidates); the joint PnP may pick one of them instead (see ``ViewReport.candidate``).
        recrop: None, or a callable ``model_to_camera (4, 4) -> (nocs, mask) or None``: a new
            image-sized prediction of the view on the crop that frames the object at that pose
            (see ``RefineConfig.recrop``); it becomes the view's last candidate.
    """

    nocs: np.ndarray
    mask: np.ndarray
    intrinsics: Intrinsics
    world_to_camera: np.ndarray
    init_pose: np.ndarray | None = None
    name: object = None
    candidates: tuple = ()
    recrop: object = None


@dataclass
class ViewReport:
    """Per-view diagnostics.

    ``status``: ``used``, ``pnp_failed``, ``no_prediction`` or ``dropped_wrong``.
    ``residual_median``: median 3D residual (model units) over the overlap at the final pose;
    ``mean_rho``: mean rho at the fixed reference scale; ``iou``: predicted vs rendered mask;
    ``score``: agreement in [0, 1], the fraction of the predicted mask where the render overlaps
    and the residual is below ``RefineConfig.score_scale`` (5% of the diameter).
    ``candidate``: the prediction used, 0 for the view's main one, k for ``View.candidates[k - 1]``
    (chosen by the joint PnP). ``recropped``: the start missed that prediction and the view's
    re-crop at the start replaced it (``RefineConfig.recrop_missed``).
    """

    index: int
    name: object
    status: str
    pnp: PnPResult | None = None
    residual_median: float = float("nan")
    mean_rho: float = float("nan")
    iou: float = 0.0
    overlap: int = 0
    score: float = 0.0
    flagged_at: list = field(default_factory=list)
    candidate: int = 0
    recropped: bool = False


@dataclass
class ReferenceChoice:
    """Outcome of the reference selection: ``index`` into the group's views, the per-candidate
    ``scores`` (nan for non-candidates), and per candidate x frame the ``losses`` and ``ious``.
    ``source``: where the starting pose came from, ``"view"`` (the reference view's own PnP)
    or ``"joint"`` (a pose of the joint PnP, whose score is ``joint_score``; nan when it was not
    run): ``joint_rank`` 0 its winner, k its k-th runner-up (``MultiViewPnPResult.alternatives``),
    -1 for a view's pose. Among the views' own poses (scored with each view's main prediction)
    and the joint poses (each with the predictions it chose) the largest agreement (mean over the
    views of the fraction of their predicted pixels explained, :meth:`MultiViewRefiner.view_agreement`)
    decides: ``agreement_view`` (the best view's pose), ``agreement_joint`` (the winner's),
    ``agreement_alternatives`` (the runners-up's); nan when there was no such choice.
    ``agreement_views``: per view the agreement of its own pose (nan where it was not rendered;
    only the paper's pick's unless ``RefineConfig.every_view_start``); ``paper_index``: the
    paper's pick (the view with the best ``scores``), -1 when no view had a pose of its own."""

    index: int
    scores: np.ndarray
    losses: np.ndarray
    ious: np.ndarray
    source: str = "view"
    joint_score: float = float("nan")
    agreement_view: float = float("nan")
    agreement_joint: float = float("nan")
    joint_rank: int = -1
    agreement_alternatives: list = field(default_factory=list)
    agreement_views: np.ndarray | None = None
    paper_index: int = -1


@dataclass
class RefineResult:
    """What :meth:`MultiViewRefiner.refine` returns.

    Attributes:
        ok: a pose was found (False when no view had an initial pose).
        reference: index of the reference view.
        pose_reference: ``(4, 4)`` refined model-to-camera pose in the reference view.
        poses: ``(V, 4, 4)`` refined pose in every view of the group (carried by ``Xi``).
        initial_poses: per view the initial pose (PnP or given), None where there was none.
        joint: the joint multi-view PnP (:class:`MultiViewPnPResult`), None when not run.
        reference_choice: the reference scores (see :class:`ReferenceChoice`).
        loss_history: loss per iteration; ``scale_history``: the scale c per iteration;
            ``residual_history``: median 3D residual (model units) over the used views' overlap.
            The paper's loss is not comparable across iterations (c follows the residuals and
            the overlap grows as the pose improves); the median residual is.
        loss_init, loss_final: loss before the first and after the last step.
        iterations: steps taken; ``converged``: stopped early by the tolerance.
        views: per-view :class:`ViewReport`.
        timings: seconds: ``init`` (PnP), ``reference``, ``refine`` (optimization), ``total``.
        agreement_init, agreement_final: :meth:`MultiViewRefiner.agreement` of the reference's
            initial and refined pose; ``kept_initial``: the initial pose was returned.
    """

    ok: bool
    reference: int = -1
    pose_reference: np.ndarray | None = None
    poses: np.ndarray | None = None
    initial_poses: list = field(default_factory=list)
    joint: MultiViewPnPResult | None = None
    reference_choice: ReferenceChoice | None = None
    loss_history: list = field(default_factory=list)
    scale_history: list = field(default_factory=list)
    residual_history: list = field(default_factory=list)
    loss_init: float = float("nan")
    loss_final: float = float("nan")
    iterations: int = 0
    converged: bool = False
    views: list = field(default_factory=list)
    timings: dict = field(default_factory=dict)
    agreement_init: float = float("nan")
    agreement_final: float = float("nan")
    kept_initial: bool = False


def compose_update(d6, tau, T_pr, centre, diameter: float):
    """``[R_d, (I - R_d) c + diameter * tau] @ T_pr`` as a (4, 4) float64 torch tensor."""
    import torch

    from mirefine.core.rotations import rotation_6d_to_matrix

    R = rotation_6d_to_matrix(d6)
    c = torch.as_tensor(centre, dtype=torch.float64)
    upd = torch.eye(4, dtype=torch.float64)
    upd = upd.clone()
    upd[:3, :3] = R
    upd[:3, 3] = c - R @ c + diameter * tau
    return upd @ torch.as_tensor(T_pr, dtype=torch.float64)


class MultiViewRefiner:
    """Refines the pose of one object from a group of views (see the module docstring).

    Args:
        model: the object; the full model, whose box defines the NOCS (it is decimated to
            ``config.faces`` for rendering; the box and diameter are kept).
        config: :class:`RefineConfig`.
        symmetries: ``(S, 4, 4)`` model-frame symmetry transforms (identity first), e.g. from
            :func:`mirefine.eval.metrics.symmetry_transformations`; None for none.
        variant: Mitsuba variant (``config.backend == "mitsuba"``).

    The renderer (for Mitsuba: one scene per number of views) is built once and reused across
    groups.
    """

    def __init__(self, model: ObjectModel, config: RefineConfig = RefineConfig(), symmetries=None,
                 variant: str | None = None):
        from mirefine.render import MitsubaRenderer
        from mirefine.render.softras import SoftRasRenderer

        if not isinstance(model, ObjectModel):
            raise InputError(f"model must be an ObjectModel, got {type(model).__name__}")
        self.model = model
        self.config = config
        self.render_model = model.decimated(config.faces)
        size = config.render_size
        if config.backend == "mitsuba":
            self.renderer = MitsubaRenderer(self.render_model, size, size, variant=variant)
        else:
            self.renderer = SoftRasRenderer(self.render_model, size, size, config.softras)
        self.symmetries = None if symmetries is None or len(symmetries) <= 1 else np.asarray(symmetries, dtype=np.float64)

    # ------------------------------------------------------------------ building blocks
    def initial_poses(self, views: Sequence[View]) -> list:
        """Per view: the given ``init_pose`` or a :class:`PnPResult` (None without prediction)."""
        out = []
        for v in views:
            if not np.asarray(v.mask, bool).any():
                out.append(None)
            elif v.init_pose is not None:
                T = as_rigid(v.init_pose, f"view {v.name} init_pose")
                out.append(PnPResult(T, "", 0, 0, float("nan")))
            else:
                out.append(pnp_from_nocs(v.nocs, v.mask, self.model, v.intrinsics, self.config.pnp))
        return out

    def joint_initial_pose(self, views: Sequence[View], inits: list,
                           hypotheses: Sequence = ()) -> MultiViewPnPResult | None:
        """The group's joint PnP (None when ``joint_init`` is off, for a single view, or when
        the caller gave initial poses); each view's own successful PnP is one of its hypotheses,
        and so is each of ``hypotheses`` (model-to-world)."""
        cfg = self.config
        with_pred = [i for i, r in enumerate(inits) if r is not None]
        if not cfg.joint_init or len(with_pred) < 2 or any(v.init_pose is not None for v in views):
            return None
        w2c = [np.asarray(v.world_to_camera, dtype=np.float64) for v in views]
        hyps = [invert_rigid(w2c[i]) @ inits[i].pose for i in with_pred if inits[i].ok] + list(hypotheses)
        return multiview_pnp([v.nocs for v in views], [v.mask for v in views], [v.intrinsics for v in views],
                             w2c, self.model, cfg.joint_pnp, hyps, [list(v.candidates) for v in views],
                             self.symmetries)

    def recropped(self, views: Sequence[View], model_to_world: np.ndarray) -> list:
        """``views`` with each view's :attr:`View.recrop` prediction at ``model_to_world`` appended
        to its candidates (views without one, or whose re-crop finds nothing, stay as they are)."""
        out = []
        for v in views:
            new = None if v.recrop is None else v.recrop(np.asarray(v.world_to_camera, np.float64) @ model_to_world)
            out.append(v if new is None else replace(v, candidates=tuple(v.candidates) + (new,)))
        return out

    def recrop_missed(self, views: Sequence[View], active: Sequence[int], ref_local: int, T_ref: np.ndarray,
                      world):
        """``views`` where each active view whose prediction the start ``T_ref`` (model to the
        camera of ``active[ref_local]``) misses takes its :attr:`View.recrop` prediction at the
        start instead (``RefineConfig.recrop_missed``). ``world`` is :meth:`_world` of the active
        views. Returns the views, the active views' world (rebuilt when a view changed) and the
        indices of the views that changed."""
        import torch

        if not any(views[i].recrop is not None for i in active):
            return list(views), world, []
        crops, intr, pred_points, pred_mask, w2c = world
        T_world = invert_rigid(w2c[ref_local]) @ np.asarray(T_ref, dtype=np.float64)
        with torch.no_grad():
            terms, _ = self.evaluate(torch.as_tensor(T_world), Cameras(intr, w2c), pred_points, pred_mask)
        iou = terms.iou.numpy()
        views, swapped = list(views), []
        for k, i in enumerate(active):
            v = views[i]
            if v.recrop is None or iou[k] >= self.config.wrong_view_min_iou:
                continue
            new = v.recrop(np.asarray(v.world_to_camera, dtype=np.float64) @ T_world)
            if new is None or not np.asarray(new[1], bool).any():
                continue
            views[i] = replace(v, nocs=new[0], mask=new[1])
            swapped.append(i)
        if swapped:
            world = self._world([views[i] for i in active])
        return views, world, swapped

    def prepare_crops(self, views: Sequence[View]):
        """Crops, crop intrinsics and cropped predictions (torch) of ``views``: predicted points
        ``(V, H, W, 3)``, or ``(S, V, H, W, 3)`` symmetric variants for a symmetric object."""
        import torch

        size = self.config.render_size
        crops, intr, points, masks = [], [], [], []
        for v in views:
            crop = crop_around_mask(v.mask, size, self.config.crop_margin)
            crops.append(crop)
            intr.append(crop.intrinsics(v.intrinsics))
            m = crop.sample(np.asarray(v.mask, bool), fill=False)
            n = crop.sample(np.asarray(v.nocs, np.float32), fill=0.0)
            points.append(self.model.from_nocs(n) * m[..., None])
            masks.append(m)
        pred_points = torch.as_tensor(np.stack(points), dtype=torch.float32)
        if self.symmetries is not None:          # (S, V, H, W, 3), once per group
            from mirefine.refine.loss import symmetric_variants

            pred_points = symmetric_variants(pred_points, self.symmetries)
        return crops, tuple(intr), pred_points, torch.as_tensor(np.stack(masks), dtype=torch.float32)

    def _world(self, views: Sequence[View]):
        """:meth:`prepare_crops` of ``views`` and their ``(V, 4, 4)`` world-to-camera transforms."""
        crops, intr, pred_points, pred_mask = self.prepare_crops(views)
        return crops, intr, pred_points, pred_mask, np.stack([np.asarray(v.world_to_camera, np.float64) for v in views])

    def evaluate(self, model_to_world, cameras: Cameras, pred_points, pred_mask, scale=None, weights=None):
        """Render at ``model_to_world`` and evaluate the loss (with grad if the pose has one)."""
        out = self.renderer.render(model_to_world, cameras)
        mask = out.mask if self.config.mask_gradient else out.mask.detach()
        return multiview_nocs_loss(out.points(self.render_model), mask, pred_points, pred_mask,
                                   scale=scale, scale_factor=self.config.scale_factor, view_weights=weights), out

    # ------------------------------------------------------------------------- refine
    def refine(self, views: Sequence[View]) -> RefineResult:
        """Refine the object's pose from ``views`` (see the module docstring)."""
        import torch

        t_start = time.perf_counter()
        views = list(views)
        if not views:
            raise InputError("refine: at least one view is needed")
        for i, v in enumerate(views):
            mask = np.asarray(v.mask)
            if mask.ndim != 2 or np.asarray(v.nocs).shape != mask.shape + (3,):
                raise InputError(f"view {v.name if v.name is not None else i}: nocs must be (H, W, 3) and mask "
                                 f"(H, W), got {np.asarray(v.nocs).shape} and {mask.shape}")
            if (mask.shape[1], mask.shape[0]) != v.intrinsics.size:
                raise InputError(f"view {v.name if v.name is not None else i}: maps are {mask.shape[1]}x"
                                 f"{mask.shape[0]} but its intrinsics are for {v.intrinsics.width}x{v.intrinsics.height}")
            as_rigid(v.world_to_camera, f"view {v.name if v.name is not None else i} world_to_camera")
        cfg = self.config
        diameter = self.model.diameter
        ref_scale = cfg.reference_scale * diameter

        inits = self.initial_poses(views)
        joint = self.joint_initial_pose(views, inits)
        if cfg.recrop and joint is not None and joint.ok and any(v.recrop is not None for v in views):
            views = self.recropped(views, joint.pose)
            joint = self.joint_initial_pose(views, inits, [joint.pose])
        joint_ok = joint is not None and joint.ok
        main_views = list(views)           # each view's own (main) prediction: the paper's start's world
        # the joint PnP's winner and its runners-up, each with the predictions it chose per view
        hyps = [] if not joint_ok else [JointHypothesis(joint.pose, joint.choice, joint.inlier_fraction,
                                                        joint.reprojection_rmse, joint.cost)] + list(joint.alternatives)

        def with_choice(choice):
            return [v if c <= 0 else replace(v, nocs=v.candidates[c - 1][0], mask=v.candidates[c - 1][1])
                    for v, c in zip(main_views, choice)]

        if hyps:               # a view whose other detection candidate agrees with the group takes it
            views = with_choice(hyps[0].choice)
        t_init = time.perf_counter()
        reports = []
        for i, (v, r) in enumerate(zip(views, inits)):
            status = "no_prediction" if r is None else ("used" if r.ok else "pnp_failed")
            if status != "used" and joint_ok and joint.points[i] > 0:
                status = "used"                      # its correspondences (or a candidate's) took part in the joint PnP
            reports.append(ViewReport(i, v.name, status, r))
        active = [i for i, r in enumerate(reports) if r.status == "used"]
        result = RefineResult(ok=False, initial_poses=[None if r is None or not r.ok else r.pose for r in inits],
                              views=reports, joint=joint)
        if not active:
            result.timings = {"init": t_init - t_start, "reference": 0.0, "refine": 0.0,
                              "total": time.perf_counter() - t_start}
            return result

        # ---- reference frame: the views' own PnP poses (the paper's start) and the joint PnP's
        # poses, each scored with its own predictions: the views' own poses with each view's main
        # prediction, a joint pose with the candidates it chose. Scored with the joint winner's
        # choice, a right own pose lost to a wrong joint pose whose candidates (another object,
        # consistently mistaken in all 4 views) it could not explain (real LM-O, the ape).
        swapped = any(c > 0 for h in hyps for i, c in enumerate(h.choice) if i in active)
        paper_active = [i for i in active if np.asarray(main_views[i].mask, bool).any()] if swapped else active
        paper_world = self._world([main_views[i] for i in paper_active]) if paper_active else None
        own = [k for k, i in enumerate(paper_active) if inits[i] is not None and inits[i].ok]
        n = len(active)
        scores_v, losses_v, ious_v = np.full(n, np.nan), np.full((n, n), np.nan), np.full((n, n), np.nan)
        paper = None
        if own:
            p_crops, p_intr, p_points, p_mask, p_w2c = paper_world
            own_poses = {k: invert_rigid(p_w2c[k]) @ inits[paper_active[k]].pose for k in own}   # model-to-world
            cand_scores, cand_losses, cand_ious = score_candidates(
                self, [own_poses[k] for k in own], p_w2c, p_intr, p_points, p_mask, ref_scale)
            rows = [active.index(paper_active[k]) for k in own]
            cols = [active.index(i) for i in paper_active]
            scores_v[rows] = cand_scores
            losses_v[np.ix_(rows, cols)], ious_v[np.ix_(rows, cols)] = cand_losses, cand_ious
            # the paper's pick among the views' own poses (index into paper_active)
            paper = own[int(np.argmin(cand_scores))] if np.isfinite(cand_scores).any() else own[0]
        # then, beyond the paper, the pose that agrees with more of each view's predicted pixels
        # (mean over the views, all counted alike, a view without a main prediction explaining
        # nothing for the paper's pose: the paper's score leaves out the frames a candidate
        # misses, which favours a pose that explains one view and no other); ties go to the joint
        # winner, then to the better ranked runner-up
        agree_view = joint_score = float("nan")
        agree_hyps = []
        source, rank, world = "view", -1, paper_world
        worlds = {(0,) * n: paper_world} if paper_active == active else {}   # by the choice on the active views
        for k, h in enumerate(hyps):
            key = tuple(max(h.choice[i], 0) for i in active)
            if key not in worlds:
                worlds[key] = self._world([with_choice(h.choice)[i] for i in active])
            w = worlds[key]
            agree_hyps.append(float(self.view_agreement(h.pose, Cameras(w[1], w[4]), w[2], w[3]).mean()))
            if rank < 0 or agree_hyps[-1] > agree_hyps[rank]:
                rank, world = k, w
        agree_views = np.full(n, np.nan)
        start_view = paper                   # the view whose own pose starts (index into paper_active)
        if paper is not None and hyps:
            p_crops, p_intr, p_points, p_mask, p_w2c = paper_world
            p_cams = Cameras(p_intr, p_w2c)
            slot = {k: active.index(paper_active[k]) for k in own}        # index into agree_views
            rendered = own if cfg.every_view_start else [paper]
            for k in rendered:
                agree_views[slot[k]] = float(self.view_agreement(own_poses[k], p_cams, p_points, p_mask).sum() / n)
            # the best agreeing view's own pose; ties go to the paper's pick
            start_view = max(rendered, key=lambda k: (agree_views[slot[k]], k == paper))
            agree_view = float(agree_views[slot[start_view]])
        if hyps and (paper is None or agree_hyps[rank] >= agree_view):
            source = "joint"
        if source == "joint":
            h = hyps[rank]
            views = with_choice(h.choice)
            for i in active:
                reports[i].candidate = max(h.choice[i], 0)
            crops, intr, pred_points, pred_mask, w2c = world
            joint_score = float(score_candidates(self, [h.pose], w2c, intr, pred_points, pred_mask, ref_scale)[0][0])
            ref_local = active.index(h.best_view)
            T_pr = w2c[ref_local] @ h.pose
        else:
            views = main_views                       # the paper's start refines with the main predictions
            if swapped:
                keep = [active.index(i) for i in paper_active]
                scores_v, losses_v, ious_v = scores_v[keep], losses_v[np.ix_(keep, keep)], ious_v[np.ix_(keep, keep)]
                agree_views = agree_views[keep]
                for i in active:
                    if i not in paper_active:
                        reports[i].status = "no_prediction"
                active = paper_active
            crops, intr, pred_points, pred_mask, w2c = paper_world
            ref_local = start_view
            T_pr = inits[active[ref_local]].pose
        if cfg.recrop_missed:
            views, world_now, swapped = self.recrop_missed(views, active, ref_local, T_pr,
                                                           (crops, intr, pred_points, pred_mask, w2c))
            crops, intr, pred_points, pred_mask, w2c = world_now
            for i in swapped:
                reports[i].recropped = True
        sub = [views[i] for i in active]
        choice = ReferenceChoice(ref_local, scores_v, losses_v, ious_v, source, joint_score, agree_view,
                                 agree_hyps[0] if hyps else float("nan"), max(rank, 0) if source == "joint" else -1,
                                 agree_hyps[1:], agree_views, -1 if paper is None else paper_active[paper])
        ref = active[ref_local]
        t_ref = time.perf_counter()

        # ---- optimization in the reference camera frame
        xi = np.stack([w2c[f] @ invert_rigid(w2c[ref_local]) for f in range(len(sub))])   # ref -> f
        cams = Cameras(intr, xi)
        T_final, weights = self.optimize(T_pr, cams, pred_points, pred_mask, ref_local,
                                         [reports[i] for i in active], result)
        t_opt = time.perf_counter()
        with torch.no_grad():
            terms, out = self.evaluate(torch.as_tensor(T_final), cams, pred_points, pred_mask, weights=weights)
            fixed, _ = self.evaluate(torch.as_tensor(T_final), cams, pred_points, pred_mask, scale=ref_scale)
        result.loss_final = float(terms.total)
        result.loss_init = result.loss_history[0] if result.loss_history else result.loss_final
        for k, i in enumerate(active):
            rep = reports[i]
            on = fixed.residuals[k][(pred_mask[k] * out.mask[k]) > 0]
            rep.overlap = int(fixed.overlap[k])
            rep.iou = float(fixed.iou[k])
            rep.residual_median = float(on.median()) if on.numel() else float("nan")
            rep.mean_rho = float(fixed.per_view[k] / max(rep.overlap, 1))
            seen = float((pred_mask[k] > 0).sum())
            rep.score = float((on < cfg.score_scale * diameter).sum()) / seen if seen > 0 else 0.0
            if weights[k] == 0:
                rep.status = "dropped_wrong"
        # carry the refined pose into every view of the group, those skipped included
        w2c_all = np.stack([np.asarray(v.world_to_camera, dtype=np.float64) for v in views])
        ref_from_world = w2c_all[ref]
        poses = np.stack([w2c_all[f] @ invert_rigid(ref_from_world) @ T_final for f in range(len(views))])
        scores = np.full(len(views), np.nan)
        scores[active] = choice.scores
        agreements = np.full(len(views), np.nan)
        agreements[active] = choice.agreement_views
        losses = np.full((len(views), len(views)), np.nan)
        ious = np.full((len(views), len(views)), np.nan)
        losses[np.ix_(active, active)] = choice.losses
        ious[np.ix_(active, active)] = choice.ious
        result.ok = True
        result.reference = ref
        result.pose_reference = T_final
        result.poses = poses
        result.reference_choice = replace(choice, index=ref, scores=scores, losses=losses, ious=ious,
                                          agreement_views=agreements)
        result.timings = {"init": t_init - t_start, "reference": t_ref - t_init, "refine": t_opt - t_ref,
                          "total": time.perf_counter() - t_start}
        return result

    def optimize(self, T_pr: np.ndarray, cams: Cameras, pred_points, pred_mask, ref_local: int,
                 reports: Sequence, result: RefineResult):
        """Gradient descent on ``T_delta`` from the start ``T_pr`` (model-to-reference-camera),
        ``cams`` carrying the reference camera into each view. Fills ``result``'s histories,
        ``iterations``, ``converged`` and agreements; flags wrong views in ``reports``.
        Returns the refined model-to-reference pose and the final view weights."""
        import torch

        cfg = self.config
        diameter = self.model.diameter
        ref_scale = cfg.reference_scale * diameter
        centre = T_pr[:3, :3] @ self.model.center + T_pr[:3, 3]
        d6 = torch.tensor([1.0, 0, 0, 0, 1.0, 0], dtype=torch.float64, requires_grad=True)
        tau = torch.zeros(3, dtype=torch.float64, requires_grad=True)
        opt = torch.optim.Adam([{"params": [d6], "lr": cfg.lr_rotation}, {"params": [tau], "lr": cfg.lr_translation}])
        n_it = int(cfg.iterations)
        final = cfg.lr_final_fraction
        sched = torch.optim.lr_scheduler.LambdaLR(
            opt, lambda k: final + (1 - final) * 0.5 * (1 + np.cos(np.pi * min(k, n_it) / max(n_it, 1))))
        weights = np.ones(len(cams.intrinsics))
        radius = 0.5 * diameter
        still = 0
        prev_T = None
        for it in range(n_it + 1):
            T = compose_update(d6, tau, T_pr, centre, diameter)
            if it in cfg.wrong_view_checks:
                weights = self._check_views(T.detach(), cams, pred_points, pred_mask, ref_local, ref_scale,
                                            weights, reports, it)
            if it == n_it:
                break
            terms, _ = self.evaluate(T, cams, pred_points, pred_mask, weights=weights)
            result.loss_history.append(float(terms.total.detach()))
            result.scale_history.append(terms.scale)
            inside = terms.residuals[(terms.residuals > 0) & (torch.as_tensor(weights)[:, None, None] > 0)]
            result.residual_history.append(float(inside.median()) if inside.numel() else float("nan"))
            opt.zero_grad()
            terms.total.backward()
            grads_ok = all(torch.isfinite(p.grad).all() for p in (d6, tau) if p.grad is not None)
            if not grads_ok:
                raise FloatingPointError(f"non-finite gradient at iteration {it}")
            opt.step()
            sched.step()
            result.iterations = it + 1
            Tn = T.detach().numpy()
            if prev_T is not None:
                move = pose_change(prev_T, Tn, radius) / diameter
                still = still + 1 if move < cfg.early_stop_tol else 0
                if still >= cfg.early_stop_patience:
                    result.converged = True
                    break
            prev_T = Tn
        T_final = compose_update(d6, tau, T_pr, centre, diameter).detach().numpy()
        if cfg.keep_better:
            agree = [self.agreement(T, cams, pred_points, pred_mask, weights) for T in (T_pr, T_final)]
            result.agreement_init, result.agreement_final = agree
            if agree[0] > agree[1]:
                T_final = T_pr.copy()
                result.kept_initial = True
        return T_final, weights

    def agreement(self, model_to_world, cams, pred_points, pred_mask, weights) -> float:
        """Fraction of the used views' predicted pixels that the render overlaps with a residual
        below ``score_scale`` x diameter (higher is better; comparable across poses)."""
        import torch

        with torch.no_grad():
            terms, out = self.evaluate(torch.as_tensor(model_to_world), cams, pred_points, pred_mask, weights=weights)
        w = torch.as_tensor(weights, dtype=torch.float32)[:, None, None]
        good = ((terms.residuals > 0) & (terms.residuals < self.config.score_scale * self.model.diameter)).float()
        seen = (pred_mask * w).sum()
        return float((good * w).sum() / seen) if seen > 0 else 0.0

    def view_agreement(self, model_to_world, cams, pred_points, pred_mask) -> np.ndarray:
        """Per view, :meth:`agreement`'s fraction of its own predicted pixels (0 for an empty mask)."""
        import torch

        with torch.no_grad():
            terms, _ = self.evaluate(torch.as_tensor(model_to_world), cams, pred_points, pred_mask)
        good = ((terms.residuals > 0) & (terms.residuals < self.config.score_scale * self.model.diameter)).float()
        seen = pred_mask.sum(dim=(1, 2))
        return (good.sum(dim=(1, 2)) / seen.clamp(min=1)).numpy()

    def _check_views(self, T, cams, pred_points, pred_mask, ref_local, ref_scale, weights, reports, it):
        """Drop (weight 0) views whose residual is far above the reference view's; re-admit the others."""
        import torch

        with torch.no_grad():
            terms, _ = self.evaluate(T, cams, pred_points, pred_mask, scale=ref_scale)
        iou = terms.iou.numpy()
        res = terms.residuals                                  # 0 outside the overlap
        median = np.array([float(res[k][res[k] > 0].median()) if (res[k] > 0).any() else np.inf
                           for k in range(len(weights))])
        cfg = self.config
        limit = max(cfg.wrong_view_ratio * median[ref_local], cfg.wrong_view_floor * self.model.diameter)
        new = np.ones_like(weights)
        for k in range(len(weights)):
            if k == ref_local:
                continue
            if iou[k] < cfg.wrong_view_min_iou or median[k] > limit:
                new[k] = 0.0
                reports[k].flagged_at.append(it)
        return new


def score_candidates(refiner: MultiViewRefiner, model_to_world, world_to_camera, intrinsics, pred_points,
                     pred_mask, scale: float):
    """The paper's reference-frame criterion for candidate model-to-world poses:

        score(T) = (1/K) sum_f [ L_f(T) / IoU(S~_f, S(T)) ]

    ``L_f`` is view f's loss (sum of rho at the fixed ``scale``) with the candidate carried into
    view f; frames with zero loss (no overlap: degenerate) are left out and K counts the others.
    A candidate with no counted frame scores inf. Returns ``scores (C,)``, ``losses (C, V)`` and
    ``ious (C, V)``.
    """
    import torch

    n = len(model_to_world)
    cams = Cameras(tuple(intrinsics), world_to_camera)
    scores = np.full(n, np.inf)
    losses = np.zeros((n, len(world_to_camera)))
    ious = np.zeros((n, len(world_to_camera)))
    with torch.no_grad():
        for r, T in enumerate(model_to_world):
            terms, _ = refiner.evaluate(torch.as_tensor(T), cams, pred_points, pred_mask, scale=scale)
            losses[r] = terms.per_view.numpy()
            ious[r] = terms.iou.numpy()
            counted = (losses[r] > 0) & (ious[r] > 0)
            if counted.any():
                scores[r] = float(np.mean(losses[r][counted] / ious[r][counted]))
    return scores, losses, ious


def select_reference(refiner: MultiViewRefiner, candidate_poses, world_to_camera, intrinsics, pred_points,
                     pred_mask, scale: float) -> ReferenceChoice:
    """The paper's reference-frame choice among the views' own poses (:func:`score_candidates`):
    candidate r is ``candidate_poses[r]``, model-to-camera in view r."""
    m2w = [invert_rigid(world_to_camera[r]) @ T_r for r, T_r in enumerate(candidate_poses)]
    scores, losses, ious = score_candidates(refiner, m2w, world_to_camera, intrinsics, pred_points, pred_mask, scale)
    index = int(np.argmin(scores)) if np.isfinite(scores).any() else 0
    return ReferenceChoice(index, scores, losses, ious, paper_index=index)
