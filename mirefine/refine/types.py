"""What goes into the refiner and what comes out: the views of a group, per-view reports, the start
contest's outcome and the result."""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from mirefine.core.errors import InputError
from mirefine.core.geometry import Intrinsics, as_rigid
from mirefine.init.multiview_pnp import MultiViewPnPResult
from mirefine.init.pnp import PnPResult


@dataclass(frozen=True)
class View:
    """One image of the group.

    Attributes:
        nocs: ``(H, W, 3)`` predicted NOCS in [0, 1] (full image); None without a network (the
            image-only refinement, ``RefineConfig.loss == "image"``).
        mask: ``(H, W)`` predicted mask; None with ``nocs``.
        intrinsics: the full image's intrinsics.
        world_to_camera: ``(4, 4)`` camera extrinsics in any common world frame (model units).
        init_pose: ``(4, 4)`` model-to-camera initial pose, or None for PnP.
        name: a label for reports (e.g. the im_id).
        candidates: other ``(nocs, mask)`` predictions of the view (the detector's other
            candidates); the joint PnP may pick one of them instead (see ``ViewReport.candidate``).
        recrop: None, or a callable ``model_to_camera (4, 4) -> (nocs, mask) or None``: a new
            image-sized prediction of the view on the crop that frames the object at that pose
            (see ``RefineConfig.recrop``); it becomes the view's last candidate.
        rgb: ``(H, W, 3)`` the photograph (uint8, or float in [0, 1]) for the image terms; None
            without.
        object_mask: ``(H, W)`` an object mask from elsewhere (e.g. a segmentation method; nonzero
            = object) that the image terms use instead of their colour model; None without.
    """

    nocs: np.ndarray
    mask: np.ndarray
    intrinsics: Intrinsics
    world_to_camera: np.ndarray
    init_pose: np.ndarray | None = None
    name: object = None
    candidates: tuple = ()
    recrop: object = None
    rgb: np.ndarray | None = None
    object_mask: np.ndarray | None = None

    @property
    def has_prediction(self) -> bool:
        return self.nocs is not None

    def check(self, index: int) -> None:
        """Raise :class:`InputError` naming the view when its maps, intrinsics or camera do not fit."""
        label = self.name if self.name is not None else index
        w, h = self.intrinsics.size
        if (self.nocs is None) != (self.mask is None):
            raise InputError(f"view {label}: give both nocs and mask (a prediction) or neither (image terms only)")
        if self.nocs is not None:
            mask = np.asarray(self.mask)
            if mask.ndim != 2 or np.asarray(self.nocs).shape != mask.shape + (3,):
                raise InputError(f"view {label}: nocs must be (H, W, 3) and mask (H, W), got "
                                 f"{np.asarray(self.nocs).shape} and {mask.shape}")
            if (mask.shape[1], mask.shape[0]) != (w, h):
                raise InputError(f"view {label}: maps are {mask.shape[1]}x{mask.shape[0]} but its intrinsics are for "
                                 f"{w}x{h}")
        if self.rgb is not None and np.shape(self.rgb) != (h, w, 3):
            raise InputError(f"view {label}: rgb must be ({h}, {w}, 3) for its {w}x{h} intrinsics, got "
                             f"{np.shape(self.rgb)}")
        if self.object_mask is not None and np.shape(self.object_mask) != (h, w):
            raise InputError(f"view {label}: object_mask must be ({h}, {w}) for its {w}x{h} intrinsics, got "
                             f"{np.shape(self.object_mask)}")
        as_rigid(self.world_to_camera, f"view {label} world_to_camera")


def views_from_arrays(nocs, masks, cameras, init_poses=None, names=None) -> list[View]:
    """One :class:`View` per image from stacked arrays: ``nocs`` ``(V, H, W, 3)``, ``masks``
    ``(V, H, W)``, ``cameras`` a :class:`mirefine.core.geometry.Cameras` of the full images,
    ``init_poses`` None or per view a ``(4, 4)`` model-to-camera pose (or None), ``names`` the views'
    labels (default 0, 1, ...)."""
    n = len(cameras)
    if len(nocs) != n or len(masks) != n:
        raise InputError(f"views_from_arrays: {n} cameras need {n} NOCS maps and masks, got {len(nocs)} and {len(masks)}")
    names = list(range(n)) if names is None else list(names)
    return [View(nocs[i], masks[i], cameras.intrinsics[i], cameras.world_to_camera[i],
                 None if init_poses is None else init_poses[i], name=names[i]) for i in range(n)]


@dataclass
class ViewReport:
    """Per-view diagnostics.

    ``status``: ``used``, ``pnp_failed``, ``no_prediction``, ``dropped_wrong`` or, with the losses
    that start from given poses, ``out_of_view`` (a view without a start where the consensus puts
    the object off its image or behind its camera: it takes no part in the image terms and still
    gets the group's pose).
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
    """The start contest's outcome (:mod:`mirefine.refine.start`).

    Attributes:
        index: the reference view, an index into the group's views.
        scores: per view the paper's score of its own pose (nan for views without one).
        losses, ious: per candidate x frame, the losses and mask IoUs behind ``scores``.
        source: where the starting pose came from: ``"view"`` (a view's own PnP) or ``"joint"``
            (a pose of the joint PnP).
        joint_score: the paper's score of the joint pose that started (nan when none did).
        joint_rank: for ``"joint"`` 0 its winner, k its k-th runner-up
            (``MultiViewPnPResult.alternatives``); -1 for a view's pose.
        agreement_view: the agreement (mean over the views of the fraction of their predicted
            pixels explained, :meth:`mirefine.refine.scoring.Scorer.view_agreement`) of the best
            view's own pose; ``agreement_joint``: of the joint winner; ``agreement_alternatives``:
            of the runners-up; nan when there was no such choice.
        agreement_views: per view the agreement of its own pose (nan where it was not rendered:
            only the paper's pick's unless ``RefineConfig.every_view_start``).
        paper_index: the paper's pick (the view with the best ``scores``), -1 when no view had a
            pose of its own.
    """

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
    """What :meth:`mirefine.refine.refiner.MultiViewRefiner.refine` returns.

    Attributes:
        ok: a pose was found (False when no view had an initial pose).
        reference: index of the reference view.
        pose_reference: ``(4, 4)`` refined model-to-camera pose in the reference view.
        poses: ``(V, 4, 4)`` refined pose in every view of the group (carried by ``Xi``).
        initial_poses: per view the initial pose (PnP or given), None where there was none.
        start_poses: ``(V, 4, 4)`` the start of the descent (the start contest's winner) carried into
            every view of the group; None when there was no start.
        joint: the joint multi-view PnP (:class:`MultiViewPnPResult`), None when not run.
        reference_choice: the start contest (see :class:`ReferenceChoice`).
        loss_history: loss per iteration; ``scale_history``: the scale c per iteration;
            ``residual_history``: median 3D residual (model units) over the used views' overlap.
            The paper's loss is not comparable across iterations (c follows the residuals and
            the overlap grows as the pose improves); the median residual is. ``pose_history``: per
            iteration the pose in the reference view (model-to-camera).
        loss_init, loss_final: loss before the first and after the last step.
        iterations: steps taken; ``converged``: stopped early by the tolerance.
        views: per-view :class:`ViewReport`.
        timings: seconds: ``init`` (PnP; of which ``pnp``, the views' own, and ``joint_pnp``),
            ``reference`` (the start contest), ``refine`` (the descent), ``total``.
        agreement_init, agreement_final: :meth:`mirefine.refine.scoring.Scorer.agreement` of the
            start and of the refined pose; ``kept_initial``: the start was returned.
        contest: the start contest's image costs (:mod:`mirefine.refine.image_refine`):
            ``candidates`` (labels), their image ``costs`` and the ``winner``; with ``nocs+image``
            also their ``agreements`` and the ``agreement_winner`` (the pick without the image
            terms); None for ``nocs``.
        loss: the loss the descent minimized (``RefineConfig.loss``).
        acceptance: with ``nocs+image``, where the photographs judged the descent
            (``ImageTermsConfig.accept``, or ``overrule`` where the safeguard returned the start):
            the ``test`` (``accept`` or ``overrule``), the image ``cost_start`` and
            ``cost_refined`` and whether the refined pose was ``accepted`` (else the start was
            returned); None otherwise.
        consensus: with the losses that start from given poses (``image``, ``consensus``), the
            robust consensus of the views' starts (:meth:`mirefine.init.consensus.Consensus.record`:
            its medoid and inliers as view indices, its support, every cluster's size); None otherwise.
        solver: the solver that ran the descent (``adam`` or ``gauss_newton``); None where none
            ran (``loss == "consensus"``, or no view had a start).
    """

    ok: bool
    reference: int = -1
    pose_reference: np.ndarray | None = None
    poses: np.ndarray | None = None
    initial_poses: list = field(default_factory=list)
    start_poses: np.ndarray | None = None
    joint: MultiViewPnPResult | None = None
    reference_choice: ReferenceChoice | None = None
    loss_history: list = field(default_factory=list)
    scale_history: list = field(default_factory=list)
    residual_history: list = field(default_factory=list)
    pose_history: list = field(default_factory=list)
    loss_init: float = float("nan")
    loss_final: float = float("nan")
    iterations: int = 0
    converged: bool = False
    views: list = field(default_factory=list)
    timings: dict = field(default_factory=dict)
    agreement_init: float = float("nan")
    agreement_final: float = float("nan")
    kept_initial: bool = False
    contest: dict | None = None
    loss: str = "nocs"
    acceptance: dict | None = None
    consensus: dict | None = None
    solver: str | None = None
