"""The start contest: which pose the descent starts from, in which reference view, with which
predictions.

Candidates: each view's own PnP pose (the paper's pick among them, by the paper's score
``(1/K) sum_f L_f / IoU_f`` at a fixed scale; with ``RefineConfig.every_view_start`` every view's
own pose) and, beyond the paper, the joint PnP's winner and runners-up. Each is rendered against
its own predictions (a view's own pose against the views' main predictions, a joint pose against
the detection candidates it chose per view), and the one whose renders explain most of the views'
predicted pixels (the agreement, each view counted alike) starts; ties go to the joint winner,
then to the better ranked runner-up. The paper's score alone cannot make this choice: it leaves
out the frames a candidate does not overlap, so a pose that explains its own view and misses the
others scores well.

A caller may rank the candidates by other evidence (``pick``: with ``loss="nocs+image"`` the
refiner ranks them by their image cost, :func:`mirefine.refine.image_refine.image_pick`).

Before the descent, a view whose prediction the start misses (IoU below ``wrong_view_min_iou``)
and that carries a re-crop predicts again where the start puts the object
(:func:`recrop_missed`, ``RefineConfig.recrop_missed``).
"""
from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Callable

import numpy as np

from mirefine.core.geometry import invert_rigid
from mirefine.refine.crops import CroppedViews
from mirefine.refine.initialization import Initialization
from mirefine.refine.scoring import Scorer
from mirefine.refine.types import ReferenceChoice


@dataclass
class Start:
    """The start of the descent.

    Attributes:
        views: the group's views, each with the prediction the descent uses.
        active: indices of the views that take part.
        reference: the reference view, an index into ``active``.
        pose: ``(4, 4)`` model to the reference view's camera.
        cropped: the active views' :class:`CroppedViews`.
        choice: the contest's scores over the active views (:class:`ReferenceChoice`, its
            ``index`` into ``active``).
    """

    views: list
    active: list
    reference: int
    pose: np.ndarray
    cropped: CroppedViews
    choice: ReferenceChoice


@dataclass(frozen=True)
class StartCandidate:
    """One candidate of the contest, for a caller's ``pick``.

    Attributes:
        label: ``"joint"``, ``"joint runner-up K"`` or ``"view I"`` (I the group's view index).
        pose: ``(4, 4)`` model to world (the views' ``world_to_camera`` frame).
        agreement: the share of the views' predicted pixels its renders explain.
    """

    label: str
    pose: np.ndarray
    agreement: float


@dataclass
class _PaperPick:
    """The paper's pick among the views' own poses, scored with the views' main predictions."""

    active: list                  # the active views that have a main prediction
    cropped: CroppedViews | None  # their crops
    own: list                     # indices into ``active`` of those with a pose of their own
    poses: dict                   # own index -> model-to-world pose
    pick: int | None              # the paper's pick, an index into ``active`` (None: no own pose)


def _paper_pick(scorer: Scorer, init: Initialization, active: list, swapped: bool, crop: Callable, scale: float,
                scores, losses, ious) -> _PaperPick:
    """Score the views' own poses (the paper's criterion) into ``scores``, ``losses`` and ``ious``
    (indexed by ``active``) and return the paper's pick."""
    main = init.main_views
    paper_active = [i for i in active if np.asarray(main[i].mask, bool).any()] if swapped else active
    cropped = crop([main[i] for i in paper_active]) if paper_active else None
    own = [k for k, i in enumerate(paper_active) if init.inits[i] is not None and init.inits[i].ok]
    poses, pick = {}, None
    if own:
        poses = {k: invert_rigid(cropped.world_to_camera[k]) @ init.inits[paper_active[k]].pose for k in own}
        cand_scores, cand_losses, cand_ious = scorer.paper_scores([poses[k] for k in own], cropped, scale)
        rows = [active.index(paper_active[k]) for k in own]
        cols = [active.index(i) for i in paper_active]
        scores[rows] = cand_scores
        losses[np.ix_(rows, cols)], ious[np.ix_(rows, cols)] = cand_losses, cand_ious
        pick = own[int(np.argmin(cand_scores))] if np.isfinite(cand_scores).any() else own[0]
    return _PaperPick(paper_active, cropped, own, poses, pick)


def choose_start(scorer: Scorer, init: Initialization, active: list, reports: list, crop: Callable,
                 pick: Callable | None = None) -> Start:
    """The contest (module docstring) among the views ``active`` (indices into the group, each of
    which has a prediction). ``crop(views)`` gives a list of views' :class:`CroppedViews`. Sets each
    active view's ``candidate`` in ``reports`` (and ``no_prediction`` on the views a view's pose
    leaves out). ``pick(candidates, default)``: the index of the starting candidate among a list of
    :class:`StartCandidate` (every view's own pose rendered), ``default`` the agreement's pick;
    None: the agreement's pick."""
    cfg = scorer.config
    hyps = init.hypotheses
    ref_scale = cfg.reference_scale * scorer.diameter
    n = len(active)
    scores, losses, ious = np.full(n, np.nan), np.full((n, n), np.nan), np.full((n, n), np.nan)
    swapped = any(c > 0 for h in hyps for i, c in enumerate(h.choice) if i in active)
    paper = _paper_pick(scorer, init, active, swapped, crop, ref_scale, scores, losses, ious)

    # the joint poses, each rendered against the predictions it chose (crops made once per choice)
    agree_hyps, rank, hyp_crops = [], -1, []
    by_choice = {(0,) * n: paper.cropped} if paper.active == active else {}
    for k, h in enumerate(hyps):
        key = tuple(max(h.choice[i], 0) for i in active)
        if key not in by_choice:
            by_choice[key] = crop([init.with_choice(h.choice)[i] for i in active])
        c = by_choice[key]
        hyp_crops.append(c)
        agree_hyps.append(float(scorer.view_agreement(h.pose, c.cameras(), c.points, c.mask).mean()))
        if rank < 0 or agree_hyps[-1] > agree_hyps[rank]:
            rank = k
    # the views' own poses: the paper's pick (or every view's, with every_view_start)
    agree_views, agree_view, start_view = np.full(n, np.nan), float("nan"), paper.pick
    if paper.pick is not None and hyps:
        p = paper.cropped
        slot = {k: active.index(paper.active[k]) for k in paper.own}
        rendered = paper.own if cfg.every_view_start or pick is not None else [paper.pick]
        for k in rendered:
            agree_views[slot[k]] = float(scorer.view_agreement(paper.poses[k], p.cameras(), p.points, p.mask).sum() / n)
        chosen = paper.own if cfg.every_view_start else [paper.pick]
        start_view = max(chosen, key=lambda k: (agree_views[slot[k]], k == paper.pick))   # ties: the paper's pick
        agree_view = float(agree_views[slot[start_view]])
    joint_starts = bool(hyps) and (paper.pick is None or agree_hyps[rank] >= agree_view)
    if pick is not None and hyps:                # hyps and the views' own poses rendered above
        own = [k for k in paper.own if np.isfinite(agree_views[slot[k]])] if paper.pick is not None else []
        cands = [StartCandidate("joint" if k == 0 else f"joint runner-up {k}", h.pose, agree_hyps[k])
                 for k, h in enumerate(hyps)]
        cands += [StartCandidate(f"view {paper.active[k]}", paper.poses[k], float(agree_views[slot[k]])) for k in own]
        chosen = int(pick(cands, rank if joint_starts else len(hyps) + own.index(start_view)))
        joint_starts = chosen < len(hyps)
        if joint_starts:
            rank = chosen
        else:
            start_view = own[chosen - len(hyps)]
            agree_view = float(agree_views[slot[start_view]])

    joint_score = float("nan")
    if joint_starts:
        h, cropped = hyps[rank], hyp_crops[rank]
        views = init.with_choice(h.choice)
        for i in active:
            reports[i].candidate = max(h.choice[i], 0)
        joint_score = float(scorer.paper_scores([h.pose], cropped, ref_scale)[0][0])
        reference = active.index(h.best_view)
        pose = cropped.world_to_camera[reference] @ h.pose
    else:
        views = list(init.main_views)            # the paper's start refines with the main predictions
        if swapped:
            keep = [active.index(i) for i in paper.active]
            scores, losses, ious = scores[keep], losses[np.ix_(keep, keep)], ious[np.ix_(keep, keep)]
            agree_views = agree_views[keep]
            for i in active:
                if i not in paper.active:
                    reports[i].status = "no_prediction"
            active = paper.active
        cropped = paper.cropped
        reference = start_view
        pose = init.inits[active[reference]].pose
    choice = ReferenceChoice(
        index=reference, scores=scores, losses=losses, ious=ious, source="joint" if joint_starts else "view",
        joint_score=joint_score, agreement_view=agree_view,
        agreement_joint=agree_hyps[0] if hyps else float("nan"), joint_rank=max(rank, 0) if joint_starts else -1,
        agreement_alternatives=agree_hyps[1:], agreement_views=agree_views,
        paper_index=-1 if paper.pick is None else paper.active[paper.pick])
    return Start(views, active, reference, pose, cropped, choice)


def recrop_missed(scorer: Scorer, start: Start, crop: Callable, reports: list) -> Start:
    """``start`` where each active view whose prediction the start pose misses (predicted and
    rendered masks' IoU below ``wrong_view_min_iou``) takes its ``recrop`` prediction at the start
    instead (flagged ``recropped`` in ``reports``); the crops are made again when a view changed."""
    import torch

    views, active = start.views, start.active
    if not any(views[i].recrop is not None for i in active):
        return start
    c = start.cropped
    T_world = invert_rigid(c.world_to_camera[start.reference]) @ np.asarray(start.pose, dtype=np.float64)
    with torch.no_grad():
        terms, _ = scorer.evaluate(torch.as_tensor(T_world), c.cameras(), c.points, c.mask)
    iou = terms.iou.numpy()
    views, swapped = list(views), []
    for k, i in enumerate(active):
        v = views[i]
        if v.recrop is None or iou[k] >= scorer.config.wrong_view_min_iou:
            continue
        new = v.recrop(np.asarray(v.world_to_camera, dtype=np.float64) @ T_world)
        if new is None or not np.asarray(new[1], bool).any():
            continue
        views[i] = replace(v, nocs=new[0], mask=new[1])
        swapped.append(i)
    if not swapped:
        return replace(start, views=views)
    for i in swapped:
        reports[i].recropped = True
    return replace(start, views=views, cropped=crop([views[i] for i in active]))
