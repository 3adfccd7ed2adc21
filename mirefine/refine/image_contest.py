"""The image loss's start contest: the candidates made of the views' starts (the robust consensus
and the group's other clusters, :mod:`mirefine.init.consensus`; or the earlier means), their image
costs on crops of the photographs that frame them, and ``nocs+image``'s pick among the NOCS
contest's candidates (:func:`image_pick`)."""
from __future__ import annotations

from typing import Sequence

import numpy as np

from mirefine.core.errors import InputError
from mirefine.core.geometry import Cameras, mean_pose, pose_change
from mirefine.core.rotations import rotation_angle
from mirefine.init.consensus import robust_consensus
from mirefine.refine.image_terms import ImageTerms
from mirefine.refine.photo import frames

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


def contest_candidates(world_starts: dict, model, symmetries, icfg, intrinsics=None,
                       world_to_camera=None) -> tuple[list, object]:
    """The contest's candidates ``[(label, (4, 4) model-to-world)]`` from the views' own starts
    ``{view index: model-to-world}`` and the group's robust consensus
    (:class:`mirefine.init.consensus.Consensus`). ``icfg.consensus == "robust"``: ``consensus``
    (the robust consensus) and ``cluster k`` for each further cluster of at least two agreeing
    starts, each made of its starts as ``icfg.fusion`` says (``reprojection`` needs the views'
    ``intrinsics`` (3x3) and ``world_to_camera``, per view index); ``"mean"``:
    :func:`start_candidates`' means. With ``icfg.contest_all`` (``always``, or ``unagreed``: where
    no two starts agree) also ``all``: every start, in the consensus's symmetric frame, made into
    one pose as ``icfg.fusion`` says (where the starts are all right but too noisy to agree within
    0.1 d, the consensus is one of them); with
    ``icfg.contest_loose`` the robust consensus at that looser agreement threshold (``consensus
    loose``), where its inliers differ. With
    ``icfg.contest_views`` each view's own start too (``view k``)."""
    from mirefine.init.consensus import reprojection_fusion

    cons = robust_consensus(world_starts, model.vertices, model.diameter, symmetries, model.center)
    if icfg.consensus == "mean":
        return start_candidates(world_starts, model.center, model.diameter, symmetries, icfg.contest_views), cons

    if icfg.fusion == "reprojection" and (intrinsics is None or world_to_camera is None):
        raise InputError("contest_candidates: fusion='reprojection' needs the views' intrinsics and world_to_camera")

    def pose_of(cluster):
        if icfg.fusion == "mean" or cluster.support < 2:
            return cluster.pose
        return reprojection_fusion(cluster, intrinsics, world_to_camera, model.vertices, model.center)

    out = [("consensus", pose_of(cons.clusters[0]))]
    out += [(f"cluster {j}", pose_of(c)) for j, c in enumerate(cons.clusters) if j > 0 and c.support >= 2]
    if len(cons.clusters) > 1 and (icfg.contest_all == "always" or (icfg.contest_all == "unagreed" and
                                                                     cons.support < 2)):
        from mirefine.init.consensus import Cluster

        keys = cons.keys
        every = Cluster(mean_pose([cons.aligned[k] for k in keys], centre=model.center), cons.medoid, keys, cons.aligned)
        out.append(("all", pose_of(every)))
    if icfg.contest_loose > 0:
        loose = robust_consensus(world_starts, model.vertices, model.diameter, symmetries, model.center,
                                 threshold=icfg.contest_loose).clusters[0]
        if loose.support >= 2 and set(loose.members) != set(cons.inliers):
            out.append(("consensus loose", pose_of(loose)))
    if len(world_starts) > 1 and icfg.contest_views:
        out += [(f"view {k}", world_starts[k]) for k in sorted(world_starts)]
    return out, cons


#: Candidates whose framing crops differ by less than this fraction of the crop's side (centre and
#: side, in every view) share one set of photograph crops in :func:`candidate_costs`.
SHARED_CROP = 0.1


def candidate_costs(views: Sequence, world_to_camera, poses: Sequence, renderer, render_model, size: int,
                    icfg, per_view: bool = False) -> np.ndarray:
    """The image cost (per view, at the contest's edge scale) of each pose in ``poses`` (model to
    world, in the frame of ``world_to_camera`` ``(V, 4, 4)``) in ``views`` (with ``rgb``), each on
    crops of the photographs that frame it: candidates from different detections lie apart; those
    that nearly agree share their crops (:data:`SHARED_CROP`: the edge maps are the costly part). A
    candidate that some view cannot frame (behind its camera, or off its image:
    :func:`mirefine.refine.photo.frames`) costs ``inf``. ``per_view``: ``(P, V)`` each view's
    cost per rim point instead of ``(P,)`` their mean. The photometric term is left out: each
    candidate is linearized at its own render (:meth:`mirefine.refine.image_terms.ImageTerms.linearize`)."""
    import torch

    from mirefine.refine.photo import framing_crop

    w2c = np.asarray(world_to_camera, dtype=np.float64)
    costs, made = [], []                                   # made: (per-view crops, ImageTerms)
    for T in poses:
        T = np.asarray(T, dtype=np.float64)
        cams_T = [w2c[f] @ T for f in range(len(views))]
        if not all(frames(render_model, M, v.intrinsics) for M, v in zip(cams_T, views)):
            costs.append(np.full(len(views), np.inf) if per_view else float("inf"))
            continue
        crops = [framing_crop(render_model, M, v.intrinsics, size, icfg.crop_margin) for M, v in zip(cams_T, views)]
        terms = next((t for c, t in made if all(_close(a, b) for a, b in zip(c, crops))), None)
        if terms is None:
            terms = ImageTerms.for_views(views, cams_T, renderer, render_model, size, icfg)
            made.append((crops, terms))
        cams = Cameras(terms.photos.intrinsics, w2c)
        with torch.no_grad():
            Tt = torch.as_tensor(T)
            cost = terms.evaluate(Tt, cams, terms.linearize(Tt, cams, photometric=False), icfg.contest_scale)
            costs.append(np.asarray(cost.per_view, np.float64) if per_view else float(cost.total) / len(views))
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
