"""Refinement from the photographs alone (``RefineConfig.loss == "image"``): no network, the starts
from any estimator; and the renderer-free consensus of those starts (``loss == "consensus"``).

Per group of views, each with a photograph and (most of them) a starting pose from elsewhere:

1. **Candidates** (:func:`contest_candidates`): the robust consensus of the views' starts
   (:mod:`mirefine.init.consensus`: the ADD(-S) medoid's inliers averaged in its symmetric frame)
   and the group's other clusters of agreeing starts, carried into every view (or, with
   ``ImageTermsConfig.consensus == "mean"``, the mean of all starts and of those that agree);
   with ``ImageTermsConfig.contest_views`` also each view's own start. ``loss == "consensus"``
   stops here and returns the robust consensus, without a render.
2. **The contest**: each candidate is rendered once and its image cost (the image terms at a fixed
   edge scale, :mod:`mirefine.refine.image_terms`) compared over all views; the lowest starts.
3. **The descent**: Adam on the same pose update as the NOCS descent
   (:func:`mirefine.refine.descent.compose_update`), re-rendering every few steps, the edge
   term's scale shrinking from coarse to fine; at the wrong-view checks a view whose cost stays far
   above the group's (occluded, or a wrong camera) gets weight 0 until it fits again. With
   ``RefineConfig.solver == "gauss_newton"``: Levenberg-Marquardt on the same cost
   (:mod:`mirefine.refine.image_gauss_newton`), one render per iteration.

A view without a start takes part with its photograph, unless the consensus puts the object
outside its image or behind its camera (``out_of_view``); every view gets the group's pose. The
world frame of the descent is the first taking part view's camera.
"""
from __future__ import annotations

import time
from typing import Sequence

import numpy as np

from mirefine.core.errors import InputError
from mirefine.core.geometry import Cameras, invert_rigid
from mirefine.init.consensus import distance_points, pose_distances
from mirefine.refine.config import RefineConfig
from mirefine.refine.descent import compose_update
from mirefine.refine.image_gauss_newton import solve_image
from mirefine.refine.image_contest import (  # noqa: F401  (start_candidates, image_pick, to_symmetric_frame: this API)
    AGREEMENT,
    candidate_costs,
    contest_candidates,
    image_pick,
    start_candidates,
    to_symmetric_frame,
)
from mirefine.refine.image_terms import ImageTerms
from mirefine.refine.photo import frames
from mirefine.refine.start_prior import StartPrior
from mirefine.refine.types import ReferenceChoice, RefineResult, ViewReport


def refine_with_images(views: Sequence, model, render_model, renderer, config: RefineConfig,
                       symmetries=None) -> RefineResult:
    """Refine the pose of ``model`` from ``views`` (:class:`mirefine.refine.types.View` with
    ``rgb``; ``init_pose`` where the view has a start) with the image terms (module docstring);
    ``renderer`` renders ``render_model`` at ``config.render_size``. With ``config.loss ==
    "consensus"`` the robust consensus of the starts is returned (no photograph is needed)."""
    import torch

    t_start = time.perf_counter()
    cfg, icfg = config, config.image
    views = list(views)
    only_consensus = cfg.loss == "consensus"
    for i, v in enumerate(views):
        if v.rgb is None and not only_consensus:
            raise InputError(f"view {v.name if v.name is not None else i}: the image loss needs its photograph "
                             "(View.rgb)")
    n = len(views)
    w2c = np.stack([np.asarray(v.world_to_camera, dtype=np.float64) for v in views])
    world_starts = {k: invert_rigid(w2c[k]) @ np.asarray(v.init_pose, dtype=np.float64)
                    for k, v in enumerate(views) if v.init_pose is not None}
    reports = [ViewReport(k, v.name, "used") for k, v in enumerate(views)]   # a view without a start still sees
    result = RefineResult(ok=False, initial_poses=[None if v.init_pose is None else np.asarray(v.init_pose, float)
                                                   for v in views], views=reports)
    if not world_starts:
        result.timings = {"init": 0.0, "reference": 0.0, "refine": 0.0, "total": time.perf_counter() - t_start}
        for r in reports:
            r.status = "no_prediction"
        return result
    world_candidates, cons = contest_candidates(world_starts, model, symmetries, icfg,
                                                {k: v.intrinsics.matrix for k, v in enumerate(views)},
                                                dict(enumerate(w2c)))
    result.consensus = cons.record()
    seen = [k for k in range(n) if k in world_starts or frames(render_model, w2c[k] @ cons.pose, views[k].intrinsics)]
    for k in range(n):
        if k not in seen:
            reports[k].status = "out_of_view"
    ref = seen[0]
    rel = np.stack([w2c[f] @ invert_rigid(w2c[ref]) for f in range(n)])          # reference camera -> view f
    if only_consensus:
        return _consensus_result(result, cons, world_candidates[0][1], w2c, ref, rel, world_starts, t_start)
    candidates = [(label, w2c[ref] @ T) for label, T in world_candidates]
    on = [views[k] for k in seen]                  # the views that take part
    rel_on = rel[seen]
    t_init = time.perf_counter()

    # The contest, on crops framing the consensus.
    terms = ImageTerms.for_views(on, [rel_on[f] @ candidates[0][1] for f in range(len(on))], renderer, render_model,
                                 cfg.render_size, icfg, color_model=model)
    cams = Cameras(terms.photos.intrinsics, rel_on)
    costs = []
    with torch.no_grad():
        for _, T in candidates:
            Tt = torch.as_tensor(T)
            costs.append(float(terms.evaluate(Tt, cams, terms.linearize(Tt, cams, photometric=False),
                                              icfg.contest_scale).total)
                         / len(on))
    best = int(np.argmin(costs))
    label, T_start = candidates[best]
    if best != 0:                         # crop again around the winner
        terms = ImageTerms.for_views(on, [rel_on[f] @ T_start for f in range(len(on))], renderer, render_model,
                                     cfg.render_size, icfg, color_model=model)
        cams = Cameras(terms.photos.intrinsics, rel_on)
    t_ref = time.perf_counter()

    reports_on = [reports[k] for k in seen]
    prior = None
    if icfg.prior_weight > 0:
        prior = StartPrior.agreeing(T_start, {seen.index(k): w2c[ref] @ P for k, P in world_starts.items()},
                                    model, symmetries, cams, icfg.prior_weight, icfg.prior_scale,
                                    support=icfg.prior_support, precision=icfg.prior_precision)
    if cfg.solver == "gauss_newton":
        weights, history = solve_image(terms, T_start, cams, model, cfg, reports_on, prior, check_views=_check_views)
    else:
        weights, history = _descend(terms, T_start, cams, model, cfg, reports_on, prior)
    result.solver = cfg.solver
    T_final = history["pose"]
    if icfg.judge != "none":
        result.acceptance = _judge(on, rel_on, T_start, T_final, renderer, render_model, cfg.render_size, icfg)
        if not result.acceptance["accepted"]:
            T_final = T_start.copy()
            result.kept_initial = True
    with torch.no_grad():
        Tt = torch.as_tensor(T_final)
        lin = terms.linearize(Tt, cams)
        final = terms.evaluate(Tt, cams, lin, icfg.edge_scale_end, weights=weights, near_px=icfg.near_px)
    t_opt = time.perf_counter()
    for f, rep in enumerate(reports_on):
        rep.score = float(final.near[f])
        rep.mean_rho = float(final.per_view[f])
        if weights[f] == 0:
            rep.status = "dropped_wrong"
    result.ok = True
    result.loss = "image"
    result.reference = ref
    result.pose_reference = T_final
    result.poses = np.stack([rel[f] @ T_final for f in range(n)])
    result.start_poses = np.stack([rel[f] @ T_start for f in range(n)])
    scores = np.full(n, np.nan)
    for j, (lab, _) in enumerate(candidates):
        if lab.startswith("view "):
            scores[int(lab.split()[1])] = costs[j]
    result.reference_choice = ReferenceChoice(
        index=ref, scores=scores, losses=np.full((n, n), np.nan), ious=np.full((n, n), np.nan),
        source="view" if label.startswith("view ") else label)
    for name in ("loss_history", "pose_history", "iterations", "converged"):
        setattr(result, name, history[name])
    result.scale_history = history["scale_history"]
    result.residual_history = history["residual_history"]
    result.loss_init = history["loss_history"][0] if history["loss_history"] else float(final.total)
    result.loss_final = float(final.total)
    d, _ = pose_distances(np.stack([T_final, T_start, candidates[0][1]]), distance_points(model.vertices), symmetries)
    result.contest = {"candidates": [lab for lab, _ in candidates], "costs": costs, "winner": label,
                      "moved": float(d[1, 0] / model.diameter), "from_consensus": float(d[2, 0] / model.diameter),
                      "prior": None if prior is None else prior.record(),
                      "photometric": None if lin.surface is None else
                      {"views": [seen[f] for f in range(len(on)) if lin.surface.counts[f] > 0],
                       "points": [int(c) for c in lin.surface.counts], "cost": [float(c) for c in final.photometric]}}
    result.timings = {"init": t_init - t_start, "reference": t_ref - t_init, "refine": t_opt - t_ref,
                      "total": time.perf_counter() - t_start}
    return result


def _consensus_result(result: RefineResult, cons, world_pose, w2c, ref: int, rel, world_starts: dict,
                      t_start: float):
    """``result`` completed with the robust consensus ``cons`` (its pose ``world_pose``, model to
    world) as every view's pose (no render): a view's score is 1 where its own start is an
    inlier of the consensus, else 0."""
    n = len(w2c)
    T = w2c[ref] @ world_pose
    result.ok = True
    result.loss = "consensus"
    result.reference = ref
    result.pose_reference = T
    result.poses = np.stack([rel[f] @ T for f in range(n)])
    result.start_poses = result.poses.copy()
    inliers = set(cons.inliers)
    for k, rep in enumerate(result.views):
        rep.score = 1.0 if k in inliers else 0.0
        if k not in world_starts and rep.status == "used":
            rep.status = "no_prediction"             # it takes no part; it still gets the group's pose
    result.reference_choice = ReferenceChoice(index=ref, scores=np.full(n, np.nan), losses=np.full((n, n), np.nan),
                                              ious=np.full((n, n), np.nan), source="consensus")
    result.loss_init = result.loss_final = float("nan")
    total = time.perf_counter() - t_start
    result.timings = {"init": total, "reference": 0.0, "refine": 0.0, "total": total}
    return result


def _judge(views, world_to_camera, T_start, T_refined, renderer, render_model, size: int, icfg) -> dict:
    """Start or descent (``ImageTermsConfig.judge``): both poses' image costs, each on crops and a
    render of its own; the record says which won and why."""
    costs = candidate_costs(views, world_to_camera, [T_start, T_refined], renderer, render_model, size, icfg,
                            per_view=True)
    start, refined = costs
    better = int(np.sum(refined < start))
    if icfg.judge == "cost":
        accepted = bool(np.isfinite(refined).all() and not refined.sum() > start.sum())
    else:
        accepted = bool(np.isfinite(refined).all() and better * 2 > len(start))
    return {"test": icfg.judge, "cost_start": _mean_or_none(start), "cost_refined": _mean_or_none(refined),
            "views_start": [None if not np.isfinite(c) else float(c) for c in start],
            "views_refined": [None if not np.isfinite(c) else float(c) for c in refined],
            "views_better": better, "accepted": accepted}


def _mean_or_none(costs) -> float | None:
    return float(np.mean(costs)) if np.isfinite(costs).all() else None


def _descend(terms: ImageTerms, T_start, cams, model, cfg: RefineConfig, reports, prior=None) -> tuple:
    """Adam on the pose update from ``T_start`` (module docstring), with the starts' ``prior``
    (:class:`StartPrior`) where given: the final view weights and the histories."""
    import torch

    icfg = cfg.image
    diameter = model.diameter
    centre = T_start[:3, :3] @ model.center + T_start[:3, 3]
    d6 = torch.tensor([1.0, 0, 0, 0, 1.0, 0], dtype=torch.float64, requires_grad=True)
    tau = torch.zeros(3, dtype=torch.float64, requires_grad=True)
    opt = torch.optim.Adam([{"params": [d6], "lr": cfg.lr_rotation}, {"params": [tau], "lr": cfg.lr_translation}])
    n_it = int(cfg.iterations)
    weights = np.ones(len(cams))
    hist = {"loss_history": [], "scale_history": [], "residual_history": [], "pose_history": [],
            "iterations": 0, "converged": False}
    lin = None
    for it in range(n_it):
        T = compose_update(d6, tau, T_start, centre, diameter)
        if lin is None or it % icfg.relinearize_every == 0:
            lin = terms.linearize(T.detach(), cams)
        scale = icfg.edge_scale(it, n_it)
        if it in cfg.wrong_view_checks and len(cams) > 1:
            weights = _check_views(terms, T.detach(), cams, lin, scale, icfg, reports, it)
        cost = terms.evaluate(T, cams, lin, scale, weights=weights)
        total = cost.total if prior is None else cost.total + prior.cost(T)
        hist["pose_history"].append(T.detach().numpy().copy())
        hist["loss_history"].append(float(total.detach()))
        hist["scale_history"].append(scale)
        hist["residual_history"].append(float(np.nanmedian(cost.edge_px[weights > 0]))
                                        if np.any(np.isfinite(cost.edge_px[weights > 0])) else float("nan"))
        opt.zero_grad()
        total.backward()
        if not all(torch.isfinite(p.grad).all() for p in (d6, tau) if p.grad is not None):
            raise FloatingPointError(f"image refinement: non-finite gradient at iteration {it}")
        opt.step()
        hist["iterations"] = it + 1
    hist["pose"] = compose_update(d6, tau, T_start, centre, diameter).detach().numpy()
    return weights, hist


def _check_views(terms, T, cams, lin, scale, icfg, reports, iteration) -> np.ndarray:
    """New view weights: 0 where a view's cost per rim point is above ``wrong_view_cost`` and
    ``wrong_view_ratio`` times the group's median (flagged in its report), 1 elsewhere."""
    import torch

    with torch.no_grad():
        per_view = terms.evaluate(T, cams, lin, scale).per_view
    median = float(np.median(per_view))
    wrong = (per_view > icfg.wrong_view_cost) & (per_view > icfg.wrong_view_ratio * median)
    if wrong.all():
        wrong[:] = False
    for k in np.flatnonzero(wrong):
        reports[k].flagged_at.append(iteration)
    return np.where(wrong, 0.0, 1.0)
