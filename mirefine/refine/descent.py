"""The descent (the paper's step 5): Adam on the pose update from the start, with the wrong-view
checks and the safeguard.

The pose update is ``T(delta) = [R_d, (I - R_d) c + t_d] @ T_pr`` in the reference camera's frame:
the 6D rotation (Zhou et al. 2019) turns the object about ``c``, its box centre in the reference
camera (about the camera origin a small rotation would swing the object by its distance, about 10x
its size, coupling rotation and translation), and the translation is optimized in units of the
diameter, so that one learning rate fits every object size. The loss is the paper's robust loss
(:mod:`mirefine.refine.loss`) over every used view; the learning rates follow a cosine schedule.

Wrong views: at the iterations ``RefineConfig.wrong_view_checks`` a view whose median residual
exceeds ``max(wrong_view_ratio x the reference view's, wrong_view_floor x diameter)``, or whose
masks overlap with IoU below ``wrong_view_min_iou``, gets weight 0 (and is re-admitted at a later
check when it agrees again). The safeguard (``RefineConfig.keep_better``) returns the start when it
agrees with the predictions better than the refined pose.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Sequence

import numpy as np

from mirefine.core.geometry import Cameras, pose_change
from mirefine.core.rotations import rotation_6d_to_matrix
from mirefine.refine.crops import CroppedViews
from mirefine.refine.scoring import Scorer


def update_about_centre(R, tau, T_pr, centre, diameter: float):
    """``[R, (I - R) c + diameter * tau] @ T_pr`` as a (4, 4) float64 torch tensor: ``R`` turns
    the object about ``c``, ``tau`` moves it in diameters (both solvers' pose update)."""
    import torch

    c = torch.as_tensor(centre, dtype=torch.float64)
    upd = torch.eye(4, dtype=torch.float64)
    upd[:3, :3] = R
    upd[:3, 3] = c - R @ c + diameter * tau
    return upd @ torch.as_tensor(T_pr, dtype=torch.float64)


def pose_update(delta, T, centre, diameter: float):
    """:func:`update_about_centre` with the axis-angle rotation ``delta[:3]`` and the translation
    ``delta[3:]`` (diameters): the Gauss-Newton solvers' step."""
    from mirefine.core.rotations import axis_angle_to_matrix_torch

    return update_about_centre(axis_angle_to_matrix_torch(delta[:3]), delta[3:], T, centre, diameter)


def compose_update(d6, tau, T_pr, centre, diameter: float):
    """:func:`update_about_centre` with the 6D rotation ``d6`` (Adam's parameters)."""
    return update_about_centre(rotation_6d_to_matrix(d6), tau, T_pr, centre, diameter)


@dataclass
class Descent:
    """What the descent did.

    Attributes:
        pose: ``(4, 4)`` the refined model-to-reference pose (the start when the safeguard kept it).
        weights: ``(V,)`` the final view weights (0: dropped as wrong).
        loss_history, scale_history, residual_history: per iteration the loss, its scale ``c`` and
            the median 3D residual over the used views' overlap (model units).
        pose_history: per iteration the ``(4, 4)`` model-to-reference pose the loss was evaluated at.
        iterations: steps taken; ``converged``: stopped early by the tolerance.
        agreement_init, agreement_final: the agreement of the start and of the refined pose (nan
            without the safeguard); ``kept_initial``: the start was returned.
        set_aside: the refined pose where the safeguard returned the start in its place, else None
            (with ``nocs+image`` the photographs may overrule it: ``ImageTermsConfig.overrule``).
        render: the :class:`RenderOutput` at ``pose`` (no gradient) where the solver took it
            last, else None.
    """

    pose: np.ndarray
    weights: np.ndarray
    loss_history: list = field(default_factory=list)
    scale_history: list = field(default_factory=list)
    residual_history: list = field(default_factory=list)
    pose_history: list = field(default_factory=list)
    iterations: int = 0
    converged: bool = False
    agreement_init: float = float("nan")
    agreement_final: float = float("nan")
    kept_initial: bool = False
    set_aside: np.ndarray | None = None
    render: object = None


@dataclass
class ImageLoss:
    """The image terms in a ``nocs+image`` descent: ``terms`` (:class:`ImageTerms` of the views'
    photograph crops), their ``cameras`` in the reference camera's frame, the ``weight`` and the
    settings (:class:`mirefine.refine.config.ImageTermsConfig`). The rim is re-read every
    ``relinearize_every`` steps; the edge scale shrinks as in the image-only descent."""

    terms: object
    cameras: Cameras
    weight: float
    config: object
    history: list = field(default_factory=list)


def check_views(scorer: Scorer, T, cameras: Cameras, cropped: CroppedViews, reference: int, reports: Sequence,
                iteration: int) -> np.ndarray:
    """New view weights at pose ``T``: 0 for the views whose residual is far above the reference
    view's or whose masks barely overlap (flagged in ``reports`` at ``iteration``), 1 for the others."""
    import torch

    cfg = scorer.config
    with torch.no_grad():
        terms, _ = scorer.evaluate(T, cameras, cropped.points, cropped.mask,
                                   scale=cfg.reference_scale * scorer.diameter)
    iou = terms.iou.numpy()
    res = terms.residuals                                  # 0 outside the overlap
    views = len(cameras)
    median = np.array([float(res[k][res[k] > 0].median()) if (res[k] > 0).any() else np.inf for k in range(views)])
    limit = max(cfg.wrong_view_ratio * median[reference], cfg.wrong_view_floor * scorer.diameter)
    new = np.ones(views)
    for k in range(views):
        if k == reference:
            continue
        if iou[k] < cfg.wrong_view_min_iou or median[k] > limit:
            new[k] = 0.0
            reports[k].flagged_at.append(iteration)
    return new


def descend(scorer: Scorer, T_pr: np.ndarray, cameras: Cameras, cropped: CroppedViews, reference: int,
            reports: Sequence, centre_model, image: ImageLoss | None = None) -> Descent:
    """Adam on ``T_delta`` from the start ``T_pr`` (model to the reference camera); ``cameras``
    carry the reference camera into each view (``CroppedViews.relative_cameras``), ``reports`` are
    the active views' :class:`ViewReport` (wrong views are flagged there) and ``centre_model`` the
    model-frame point the rotation turns about (the box centre). With ``image`` the loss is the
    NOCS loss divided by its value at the start plus ``image.weight`` times the image cost per
    view (the view weights apply to both)."""
    import torch

    cfg = scorer.config
    diameter = scorer.diameter
    points, mask = cropped.points, cropped.mask
    centre = T_pr[:3, :3] @ centre_model + T_pr[:3, 3]
    d6 = torch.tensor([1.0, 0, 0, 0, 1.0, 0], dtype=torch.float64, requires_grad=True)
    tau = torch.zeros(3, dtype=torch.float64, requires_grad=True)
    opt = torch.optim.Adam([{"params": [d6], "lr": cfg.lr_rotation}, {"params": [tau], "lr": cfg.lr_translation}])
    n_it = int(cfg.iterations)
    final = cfg.lr_final_fraction
    sched = torch.optim.lr_scheduler.LambdaLR(
        opt, lambda k: final + (1 - final) * 0.5 * (1 + np.cos(np.pi * min(k, n_it) / max(n_it, 1))))
    out = Descent(T_pr, np.ones(len(cameras.intrinsics)))
    radius = 0.5 * diameter
    still = 0
    prev_T = None
    for it in range(n_it + 1):
        T = compose_update(d6, tau, T_pr, centre, diameter)
        if it in cfg.wrong_view_checks:
            out.weights = check_views(scorer, T.detach(), cameras, cropped, reference, reports, it)
        if it == n_it:
            break
        terms, _ = scorer.evaluate(T, cameras, points, mask, weights=out.weights)
        total = terms.total
        if image is not None:
            if it % image.config.relinearize_every == 0:
                lin = image.terms.linearize(T.detach(), image.cameras)
            cost = image.terms.evaluate(T, image.cameras, lin, image.config.edge_scale(it, n_it), weights=out.weights)
            if it == 0:
                norm = max(float(terms.total.detach()), 1e-9)
            total = terms.total / norm + image.weight * cost.total / len(image.cameras)
            image.history.append(float(cost.total.detach()))
        out.pose_history.append(T.detach().numpy().copy())
        out.loss_history.append(float(terms.total.detach()))
        out.scale_history.append(terms.scale)
        inside = terms.residuals[(terms.residuals > 0) & (torch.as_tensor(out.weights)[:, None, None] > 0)]
        out.residual_history.append(float(inside.median()) if inside.numel() else float("nan"))
        opt.zero_grad()
        total.backward()
        if not all(torch.isfinite(p.grad).all() for p in (d6, tau) if p.grad is not None):
            raise FloatingPointError(f"non-finite gradient at iteration {it}")
        opt.step()
        sched.step()
        out.iterations = it + 1
        Tn = T.detach().numpy()
        if prev_T is not None:
            move = pose_change(prev_T, Tn, radius) / diameter
            still = still + 1 if move < cfg.early_stop_tol else 0
            if still >= cfg.early_stop_patience:
                out.converged = True
                break
        prev_T = Tn
    out.pose = compose_update(d6, tau, T_pr, centre, diameter).detach().numpy()
    if cfg.keep_better:
        out.agreement_init, out.agreement_final = (scorer.agreement(T, cameras, points, mask, out.weights)
                                                   for T in (T_pr, out.pose))
        if out.agreement_init > out.agreement_final:
            out.set_aside, out.pose = out.pose, T_pr.copy()
            out.kept_initial = True
    return out
