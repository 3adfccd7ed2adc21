"""Refinement from the photographs alone (``RefineConfig.loss == "image"``): no network, the starts
from any estimator.

Per group of views, each with a photograph and (most of them) a starting pose from elsewhere:

1. **Candidates** (:func:`start_candidates`): the consensus of the views' starts (their mean pose
   in the common frame, after bringing symmetric objects' starts to one symmetric frame) and the
   consensus of the starts that agree with each other, carried into every view; with
   ``ImageTermsConfig.contest_views`` also each view's own start.
2. **The contest**: each candidate is rendered once and its image cost (the image terms at a fixed
   edge scale, :mod:`mirefine.refine.image_terms`) compared over all views; the lowest starts.
3. **The descent**: Adam on the same pose update as the NOCS descent
   (:func:`mirefine.refine.descent.compose_update`), re-rendering every few steps, the edge
   term's scale shrinking from coarse to fine; at the wrong-view checks a view whose cost stays far
   above the group's (occluded, or a wrong camera) gets weight 0 until it fits again.

The world frame of the descent is the first view's camera, as in the NOCS refiner.
"""
from __future__ import annotations

import time
from typing import Sequence

import numpy as np

from mirefine.core.errors import InputError
from mirefine.core.geometry import Cameras, invert_rigid, mean_pose, pose_change
from mirefine.core.rotations import rotation_angle
from mirefine.refine.config import RefineConfig
from mirefine.refine.descent import compose_update
from mirefine.refine.image_terms import ImageTerms
from mirefine.refine.photo import frames
from mirefine.refine.types import ReferenceChoice, RefineResult, ViewReport

#: A start agrees with the consensus when it is within this fraction of the diameter of it
#: (:func:`mirefine.core.geometry.pose_change` at the object's radius).
AGREEMENT = 0.25


def to_symmetric_frame(pose, reference, symmetries) -> np.ndarray:
    """``pose @ S`` for the model symmetry ``S`` (``(S, 4, 4)``, or None) that brings its rotation
    nearest to ``reference``'s: the same physical pose, comparable with ``reference``."""
    if symmetries is None or len(symmetries) <= 1:
        return np.asarray(pose, dtype=np.float64)
    options = np.asarray(pose, dtype=np.float64)[None] @ np.asarray(symmetries)
    angles = [rotation_angle(o[:3, :3], reference[:3, :3]) for o in options]
    return options[int(np.argmin(angles))]


def start_candidates(world_starts: dict, centre, diameter: float, symmetries=None, views: bool = True) -> list:
    """The starting candidates ``[(label, (4, 4) model-to-world)]`` from the views' own starts
    ``{view index: model-to-world}``: ``consensus`` (the mean of all), ``consensus_agreeing``
    (the mean of the starts within :data:`AGREEMENT` of the start that most others are that near,
    where those are a strict subset of at least two: a wrong start left out) and ``view k`` for
    each view's own start (with ``views``)."""
    keys = sorted(world_starts)
    first = world_starts[keys[0]]
    aligned = {k: to_symmetric_frame(world_starts[k], first, symmetries) for k in keys}
    consensus = mean_pose([aligned[k] for k in keys], centre=centre)
    out = [("consensus", consensus)]
    radius = 0.5 * diameter
    apart = np.array([[pose_change(aligned[a], aligned[b], radius, centre) for b in keys] for a in keys])
    support = (apart <= AGREEMENT * diameter).sum(1)
    medoid = int(np.lexsort((apart.sum(1), -support))[0])       # the start most others agree with
    near = [k for k, d in zip(keys, apart[medoid]) if d <= AGREEMENT * diameter]
    if 2 <= len(near) < len(keys):
        out.append(("consensus_agreeing", mean_pose([aligned[k] for k in near], centre=centre)))
    if len(keys) > 1 and views:
        out += [(f"view {k}", world_starts[k]) for k in keys]
    return out


#: Candidates whose framing crops differ by less than this fraction of the crop's side (centre and
#: side, in every view) share one set of photograph crops in :func:`candidate_costs`.
SHARED_CROP = 0.1


def candidate_costs(views: Sequence, world_to_camera, poses: Sequence, renderer, render_model, size: int,
                    icfg) -> np.ndarray:
    """The image cost (per view, at the contest's edge scale) of each pose in ``poses`` (model to
    world, in the frame of ``world_to_camera`` ``(V, 4, 4)``) in ``views`` (with ``rgb``), each on
    crops of the photographs that frame it: candidates from different detections lie apart; those
    that nearly agree share their crops (:data:`SHARED_CROP`: the edge maps are the costly part). A
    candidate that some view cannot frame (behind its camera, or off its image:
    :func:`mirefine.refine.photo.frames`) costs ``inf``."""
    import torch

    from mirefine.refine.photo import framing_crop

    w2c = np.asarray(world_to_camera, dtype=np.float64)
    costs, made = [], []                                   # made: (per-view crops, ImageTerms)
    for T in poses:
        T = np.asarray(T, dtype=np.float64)
        cams_T = [w2c[f] @ T for f in range(len(views))]
        if not all(frames(render_model, M, v.intrinsics) for M, v in zip(cams_T, views)):
            costs.append(float("inf"))
            continue
        crops = [framing_crop(render_model, M, v.intrinsics, size, icfg.crop_margin) for M, v in zip(cams_T, views)]
        terms = next((t for c, t in made if all(_close(a, b) for a, b in zip(c, crops))), None)
        if terms is None:
            terms = ImageTerms.for_views(views, cams_T, renderer, render_model, size, icfg)
            made.append((crops, terms))
        cams = Cameras(terms.photos.intrinsics, w2c)
        with torch.no_grad():
            Tt = torch.as_tensor(T)
            costs.append(float(terms.evaluate(Tt, cams, terms.linearize(Tt, cams), icfg.contest_scale).total)
                         / len(views))
    return np.array(costs)


def _close(a, b) -> bool:
    """Two crops differ by less than :data:`SHARED_CROP` of their side in centre and side."""
    side = max(a.side, b.side)
    ca = np.array([a.x0 + a.side / 2, a.y0 + a.side / 2])
    cb = np.array([b.x0 + b.side / 2, b.y0 + b.side / 2])
    return bool(np.abs(ca - cb).max() < SHARED_CROP * side and abs(a.side - b.side) < SHARED_CROP * side)


def image_pick(views: Sequence, world_to_camera, renderer, render_model, size: int, icfg, record: dict):
    """A ``pick`` for :func:`mirefine.refine.start.choose_start`: among the candidates whose
    agreement with the predictions is at least ``icfg.start_agreement`` of the best one's, the one
    of lowest image cost (:func:`candidate_costs`; ties go to the agreement's pick). ``record``
    receives the candidates' labels, agreements and costs, the winner and the agreement's pick."""
    def pick(candidates: list, default: int) -> int:
        costs = candidate_costs(views, world_to_camera, [c.pose for c in candidates], renderer, render_model, size,
                                icfg)
        agreements = np.array([c.agreement for c in candidates], dtype=np.float64)
        floor = icfg.start_agreement * np.nanmax(agreements) if np.isfinite(agreements).any() else -np.inf
        eligible = [k for k in range(len(candidates)) if not agreements[k] < floor and np.isfinite(costs[k])]
        winner = min(eligible, key=lambda k: (costs[k], k != default)) if eligible else default
        record.update(candidates=[c.label for c in candidates], agreements=agreements.tolist(),
                      costs=costs.tolist(), winner=candidates[winner].label,
                      agreement_winner=candidates[default].label)
        return winner
    return pick


def refine_with_images(views: Sequence, model, render_model, renderer, config: RefineConfig,
                       symmetries=None) -> RefineResult:
    """Refine the pose of ``model`` from ``views`` (:class:`mirefine.refine.types.View` with
    ``rgb``; ``init_pose`` where the view has a start) with the image terms (module docstring);
    ``renderer`` renders ``render_model`` at ``config.render_size``."""
    import torch

    t_start = time.perf_counter()
    cfg, icfg = config, config.image
    views = list(views)
    for i, v in enumerate(views):
        if v.rgb is None:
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
    ref = 0
    rel = np.stack([w2c[f] @ invert_rigid(w2c[ref]) for f in range(n)])          # reference camera -> view f
    candidates = [(label, w2c[ref] @ T) for label, T in
                  start_candidates(world_starts, model.center, model.diameter, symmetries, icfg.contest_views)]
    t_init = time.perf_counter()

    # The contest, on crops framing the consensus.
    terms = ImageTerms.for_views(views, [rel[f] @ candidates[0][1] for f in range(n)], renderer, render_model,
                                 cfg.render_size, icfg)
    cams = Cameras(terms.photos.intrinsics, rel)
    costs = []
    with torch.no_grad():
        for _, T in candidates:
            Tt = torch.as_tensor(T)
            costs.append(float(terms.evaluate(Tt, cams, terms.linearize(Tt, cams), icfg.contest_scale).total) / n)
    best = int(np.argmin(costs))
    label, T_start = candidates[best]
    if best != 0:                         # crop again around the winner
        terms = ImageTerms.for_views(views, [rel[f] @ T_start for f in range(n)], renderer, render_model,
                                     cfg.render_size, icfg)
        cams = Cameras(terms.photos.intrinsics, rel)
    t_ref = time.perf_counter()

    weights, history = _descend(terms, T_start, cams, model, cfg, reports)
    T_final = history["pose"]
    with torch.no_grad():
        Tt = torch.as_tensor(T_final)
        lin = terms.linearize(Tt, cams)
        final = terms.evaluate(Tt, cams, lin, icfg.edge_scale_end, weights=weights, near_px=icfg.near_px)
    t_opt = time.perf_counter()
    for k, rep in enumerate(reports):
        rep.score = float(final.near[k])
        rep.mean_rho = float(final.per_view[k])
        if weights[k] == 0:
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
    result.contest = {"candidates": [lab for lab, _ in candidates], "costs": costs, "winner": label}
    result.timings = {"init": t_init - t_start, "reference": t_ref - t_init, "refine": t_opt - t_ref,
                      "total": time.perf_counter() - t_start}
    return result


def _descend(terms: ImageTerms, T_start, cams, model, cfg: RefineConfig, reports) -> tuple:
    """Adam on the pose update from ``T_start`` (module docstring): the final view weights and the
    histories."""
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
        hist["pose_history"].append(T.detach().numpy().copy())
        hist["loss_history"].append(float(cost.total.detach()))
        hist["scale_history"].append(scale)
        hist["residual_history"].append(float(np.nanmedian(cost.edge_px[weights > 0]))
                                        if np.any(np.isfinite(cost.edge_px[weights > 0])) else float("nan"))
        opt.zero_grad()
        cost.total.backward()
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
