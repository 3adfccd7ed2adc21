"""Joint initial pose of a group: one RANSAC over the dense correspondences of every view.

Per-view PnP (:mod:`mirefine.init.pnp`) must fix the object's depth from one image, which is
where noisy NOCS predictions hurt most: a few centimetres of NOCS error move the PnP pose by
far more along the optical axis than across it. With the relative camera transforms known, all
views' 2D-3D correspondences constrain one model-to-world pose, and one view's depth is
another's lateral position. This goes beyond the paper (which starts from the best single
view's PnP) and gives the differentiable refinement a start inside its basin more often.

Algorithm (LO-RANSAC over a generalized camera):

1. Per view, the masked pixels and their de-normalized predicted NOCS (subsampled, seeded).
2. Hypotheses: the caller's poses (e.g. each view's own PnP carried into the world), each
   prediction's own RANSAC PnP (``subview_ransac`` iterations; every detection candidate too)
   and ``iterations`` minimal samples, each ``sample_size`` correspondences from one view,
   solved by EPnP and carried into the world.
3. Score (MSAC, every view weighted alike, :class:`mirefine.init.correspondence_group.CorrespondenceGroup`):
   per view the mean of ``min(e, thr)^2 / thr^2`` over its points, ``e`` the reprojection error in
   pixels; lower is better. A view may bring several predictions (the detector's other
   candidates): it counts with its best one, so the group picks, per view, the detection that
   agrees with the others. **Support first**: a hypothesis pays 1 for each view short of
   ``min_support_views`` (at most the group's used views) in which ``support_fraction`` of the
   points are inliers, so a pose that more views support ranks before a cheaper one that fewer
   views support: a neighbour the network mistakes for the object can fit one or two views'
   candidates almost perfectly, at a lower MSAC cost than the truth that every view supports
   partly.
4. Local optimization of the ``local_optimizations`` best hypotheses (:mod:`mirefine.init.pose_lm`):
   Levenberg-Marquardt on the inliers' reprojection errors in all views (every view weighted
   alike), in rounds that re-select the inliers; the lowest ranked cost after it wins.
5. **Runners-up** (``alternatives``): the next best hypotheses that are distinct from those
   (``alternative_distance``) are optimized too, and the distinct optimized poses after the
   winner are returned with their own choice of predictions per view. The ranked cost cannot
   tell every wrong pose from the truth (a neighbour that the network takes for the object in
   all views fits them); the refiner renders each of them and keeps the one that explains most
   of the views' predicted pixels (:mod:`mirefine.refine.start`).
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from mirefine.core.errors import InputError
from mirefine.core.geometry import Intrinsics, as_rigid, pose_change
from mirefine.init.correspondence_group import CorrespondenceGroup
from mirefine.init.pnp import checked_correspondences
from mirefine.init.pose_lm import local_optimization
from mirefine.models import ObjectModel


@dataclass(frozen=True)
class MultiViewPnPConfig:
    """Settings of the joint PnP.

    Attributes:
        reprojection_error: inlier threshold in pixels (also the MSAC cap).
        iterations: minimal-sample hypotheses.
        sample_size: correspondences per minimal sample (EPnP needs >= 4; 6 is steadier).
        local_optimizations: best hypotheses that get the local optimization.
        lm_rounds: inlier re-selection rounds of the local optimization.
        min_points: views with fewer finite correspondences are left out.
        min_inlier_fraction: the winner fails ("no consensus") below this fraction of inliers
            over the used views (each view weighted alike).
        max_points_per_view: correspondences per view are subsampled to this many (more points
            and more iterations gave the same success in twice the time).
        max_symmetries: a symmetric object's predictions are also read in up to this many of
            its other symmetric frames (see :func:`multiview_pnp`).
        subview_ransac: RANSAC iterations of each prediction's own PnP (each view's and each
            detection candidate's), whose pose is one more hypothesis (0: none). The minimal
            samples alone rarely draw an all-inlier sample from a right candidate among the 20-30
            predictions of a 4-view group with candidates.
        min_support_views, support_fraction: a hypothesis ranks after every hypothesis that more
            views support, up to this many views (1: by MSAC cost alone), a view supporting it
            when this fraction of its points are inliers (see the module docstring).
        alternatives: at most this many runners-up kept beside the winner: locally optimized
            poses (of the best hypotheses and of up to this many next ones that are distinct
            from them), each at least ``alternative_distance`` diameters from the winner and from
            each other and passing ``min_inlier_fraction``; the refiner scores them by rendering
            (:attr:`MultiViewPnPResult.alternatives`).
        alternative_distance: see ``alternatives`` (centre shift plus rotation angle times the
            radius, in diameters).
        seed: seeds the subsampling and the minimal samples.
    """

    reprojection_error: float = 8.0
    iterations: int = 100
    sample_size: int = 6
    local_optimizations: int = 4
    lm_rounds: int = 3
    min_points: int = 20
    min_inlier_fraction: float = 0.1
    max_points_per_view: int = 600
    max_symmetries: int = 7
    subview_ransac: int = 50
    min_support_views: int = 2
    support_fraction: float = 0.2
    alternatives: int = 3
    alternative_distance: float = 0.1
    seed: int = 0

    def __post_init__(self):
        if not (np.isfinite(self.reprojection_error) and self.reprojection_error > 0):
            raise InputError(f"MultiViewPnPConfig.reprojection_error must be > 0 pixels, got {self.reprojection_error!r}")
        for name, low in (("iterations", 0), ("sample_size", 4), ("local_optimizations", 1), ("lm_rounds", 1),
                          ("min_points", 4), ("max_points_per_view", 4), ("max_symmetries", 0),
                          ("subview_ransac", 0), ("min_support_views", 1), ("alternatives", 0)):
            v = getattr(self, name)
            if isinstance(v, bool) or int(v) != v or v < low:
                raise InputError(f"MultiViewPnPConfig.{name} must be an integer >= {low}, got {v!r}")
        if not 0 <= self.support_fraction <= 1:
            raise InputError(f"MultiViewPnPConfig.support_fraction must be in [0, 1], got {self.support_fraction!r}")
        if not (np.isfinite(self.alternative_distance) and self.alternative_distance >= 0):
            raise InputError(f"MultiViewPnPConfig.alternative_distance must be >= 0, got {self.alternative_distance!r}")
        if not 0 <= self.min_inlier_fraction <= 1:
            raise InputError(f"MultiViewPnPConfig.min_inlier_fraction must be in [0, 1], got {self.min_inlier_fraction!r}")


@dataclass
class JointHypothesis:
    """One model-to-world ``pose`` of the joint PnP with, per view, the prediction that counted
    (``choice``: 0 the main one, k its candidate k - 1, -1 left out), its ``inlier_fraction`` and
    ``reprojection_rmse`` (px), and the MSAC ``cost``."""

    pose: np.ndarray
    choice: list
    inlier_fraction: list
    reprojection_rmse: list
    cost: float

    @property
    def best_view(self) -> int:
        """The view with the largest inlier fraction."""
        return int(np.argmax(self.inlier_fraction))


@dataclass
class MultiViewPnPResult:
    """Outcome of :func:`multiview_pnp`.

    Attributes:
        pose: ``(4, 4)`` model-to-world pose, or None on failure.
        reason: empty on success, else why it failed.
        points: per view the correspondences used (0 for a view left out).
        inlier_fraction: per view the fraction of its points within the threshold at ``pose``.
        reprojection_rmse: per view the RMS reprojection error of its inliers, px (nan if none).
        hypotheses: hypotheses scored.
        choice: per view the prediction that counted: 0 the main one, k its candidate k - 1;
            -1 for a view left out.
        cost: the winner's MSAC cost (see the module docstring; lower is better; nan when no
            hypothesis was scored).
        alternatives: the locally optimized runners-up (:class:`JointHypothesis`, best ranked
            first; see ``MultiViewPnPConfig.alternatives``); empty on failure.
    """

    pose: np.ndarray | None
    reason: str
    points: list = field(default_factory=list)
    inlier_fraction: list = field(default_factory=list)
    reprojection_rmse: list = field(default_factory=list)
    hypotheses: int = 0
    choice: list = field(default_factory=list)
    cost: float = float("nan")
    alternatives: list = field(default_factory=list)

    @property
    def ok(self) -> bool:
        return self.pose is not None

    @property
    def best_view(self) -> int:
        """The view with the largest inlier fraction (-1 on failure)."""
        return int(np.argmax(self.inlier_fraction)) if self.ok else -1


def multiview_pnp(nocs_maps, masks, intrinsics, world_to_camera, model: ObjectModel,
                  config: MultiViewPnPConfig = MultiViewPnPConfig(), hypotheses=(),
                  candidates=None, symmetries=None) -> MultiViewPnPResult:
    """One model-to-world pose from the predicted NOCS maps and masks of several views.

    Args:
        nocs_maps, masks: per view ``(H, W, 3)`` NOCS in [0, 1] and ``(H, W)`` mask.
        intrinsics: per view :class:`Intrinsics`.
        world_to_camera: per view ``(4, 4)`` extrinsics in a common world frame (model units).
        hypotheses: extra model-to-world poses to score (e.g. per-view PnP poses carried).
        candidates: per view a list of other ``(nocs, mask)`` predictions (the detector's
            other candidates); each view counts with whichever of its predictions agrees best
            with the pose, and the result says which (``choice``).
        symmetries: ``(S, 4, 4)`` model-frame symmetry transforms (identity first). A network
            may predict a symmetric object's coordinates in a different symmetric frame in each
            view; each view then counts in whichever frame agrees best (at most
            ``max_symmetries`` of them, evenly spaced).

    Never raises for a group that cannot be solved: the result says why (``reason``).
    """
    import cv2

    n_views = len(masks)
    if not (len(nocs_maps) == len(intrinsics) == len(world_to_camera) == n_views) or n_views == 0:
        raise InputError(f"multiview_pnp: nocs_maps, masks, intrinsics and world_to_camera must be equally long "
                         f"and non-empty, got {len(nocs_maps)}, {n_views}, {len(intrinsics)}, {len(world_to_camera)}")
    if candidates is not None and len(candidates) != n_views:
        raise InputError(f"multiview_pnp: candidates must hold one list per view ({n_views}), got {len(candidates)}")
    rng = np.random.default_rng(config.seed)
    frames = [np.eye(4)]
    if symmetries is not None and len(symmetries) > 1:
        sym = np.asarray(symmetries, dtype=np.float64)
        if sym.ndim != 3 or sym.shape[1:] != (4, 4):
            raise InputError(f"multiview_pnp: symmetries must be (S, 4, 4), got {sym.shape}")
        keep = np.unique(np.linspace(1, len(sym) - 1, min(config.max_symmetries, len(sym) - 1)).round().astype(int))
        frames += list(sym[keep])
    xyz, uv, view, Ks, w2cs, owner, alt, used, points, frame_of = [], [], [], [], [], [], [], [], [], []
    for f in range(n_views):
        intr = intrinsics[f]
        if not isinstance(intr, Intrinsics):
            raise InputError(f"view {f}: intrinsics must be an Intrinsics, got {type(intr).__name__}")
        T = as_rigid(world_to_camera[f], f"view {f} world_to_camera")
        options = [(nocs_maps[f], masks[f])] + list(candidates[f] if candidates is not None else [])
        n_before = len(Ks)
        for a, (nocs, mask) in enumerate(options):
            where = f"view {f}" + (f" candidate {a}" if a else "") + ": "
            p2, p3 = checked_correspondences(nocs, mask, model, intr, where)
            if len(p2) < config.min_points:
                continue
            if len(p2) > config.max_points_per_view:
                pick = rng.choice(len(p2), config.max_points_per_view, replace=False)
                p2, p3 = p2[pick], p3[pick]
            for j, S in enumerate(frames):           # the prediction read in each symmetric frame
                frame_of.append(j)
                xyz.append(p3 @ S[:3, :3].T + S[:3, 3])
                uv.append(p2)
                view.append(np.full(len(p2), len(Ks)))
                Ks.append(intr.matrix)
                w2cs.append(T)
                owner.append(len(used))
                alt.append(a)
        if len(Ks) > n_before:
            used.append(f)
        points.append(int(sum(len(x) for x in xyz[n_before::len(frames)])))
    empty = MultiViewPnPResult(None, "", points, [0.0] * n_views, [float("nan")] * n_views, 0, [-1] * n_views)
    if not used:
        empty.reason = f"no view has {config.min_points} or more correspondences"
        return empty
    g = CorrespondenceGroup(np.concatenate(xyz), np.concatenate(uv), np.concatenate(view), np.stack(Ks), np.stack(w2cs),
               np.array(owner))
    thr = float(config.reprojection_error)

    # ---- hypotheses
    hyps = [as_rigid(h, "hypothesis") for h in hypotheses]
    starts = np.concatenate([[0], np.cumsum(g.counts).astype(int)])
    order = np.argsort(g.view, kind="stable")                  # points of sub-view k: order[starts[k]:starts[k+1]]
    cv2.setRNGSeed(int(config.seed))

    def carried(k, ok, rvec, tvec):
        if not ok or not (np.all(np.isfinite(rvec)) and np.all(np.isfinite(tvec))):
            return
        T_cam = np.eye(4)
        T_cam[:3, :3] = cv2.Rodrigues(rvec)[0]
        T_cam[:3, 3] = np.asarray(tvec).reshape(3)
        if T_cam[2, 3] > 0:
            hyps.append(np.linalg.inv(g.w2c[k]) @ T_cam)

    if config.subview_ransac:                 # each alternative's own PnP (in its identity frame)
        for k in np.flatnonzero(np.asarray(frame_of) == 0):
            idx = order[starts[k]:starts[k + 1]]
            try:
                ok, rvec, tvec, _ = cv2.solvePnPRansac(g.xyz[idx], g.uv[idx], g.K[k], None,
                                                       iterationsCount=int(config.subview_ransac),
                                                       reprojectionError=thr, flags=cv2.SOLVEPNP_EPNP)
            except cv2.error:
                continue
            carried(k, ok, rvec, tvec)
    for _ in range(int(config.iterations)):
        k = int(rng.integers(len(g.K)))
        idx = order[starts[k] + rng.choice(int(g.counts[k]), config.sample_size, replace=False)]
        try:
            ok, rvec, tvec = cv2.solvePnP(g.xyz[idx], g.uv[idx], g.K[k], None, flags=cv2.SOLVEPNP_EPNP)
        except cv2.error:
            continue
        carried(k, ok, rvec, tvec)
    if not hyps:
        empty.reason = "no hypothesis could be formed"
        return empty
    H = np.stack(hyps)
    need = min(int(config.min_support_views), g.n_owners)

    def ranked(poses):
        """MSAC cost plus 1 for each view short of ``need`` that has ``support_fraction`` of its
        points within the threshold (the cost is at most 1, so more support always ranks first)."""
        c, _, support = g.msac(poses, thr)
        return c + np.maximum(need - (support >= config.support_fraction).sum(axis=1), 0)

    cost = np.concatenate([ranked(H[i:i + 64]) for i in range(0, len(H), 64)])

    # ---- local optimization of the best few (the winner is the best of them), and for the
    # runners-up of the next best hypotheses up to ``alternatives`` that are distinct from those
    order = [h for h in np.argsort(cost) if np.isfinite(cost[h])]
    seeds, extra = order[: config.local_optimizations], []
    for h in order[config.local_optimizations:]:
        if len(extra) >= config.alternatives:
            break
        if all(_pose_distance(H[h], H[q], model.center, model.diameter) > config.alternative_distance
               for q in seeds + extra):
            extra.append(h)
    optimized = []
    for k, h in enumerate(seeds + extra):
        pose = local_optimization(g, H[h], thr, config.lm_rounds, model.center)
        if np.all(np.isfinite(pose)):
            optimized.append((k >= len(seeds), float(ranked(pose[None])[0]), k, pose))
    if not any(not extra_ for extra_, *_ in optimized):         # no seed survived
        empty.reason = "no hypothesis survived the local optimization (each put the object behind a camera or was non-finite)"
        empty.hypotheses = len(H)
        return empty
    optimized.sort(key=lambda t: t[:3])       # the best of the seeds first, then by rank
    optimized = optimized[:1] + sorted(optimized[1:], key=lambda t: t[1:3])
    kept = []                                  # the winner first, then distinct runners-up
    for _, _, _, pose in optimized:
        if all(_pose_distance(pose, q.pose, model.center, model.diameter) > config.alternative_distance for q in kept):
            q = _hypothesis(g, pose, thr, used, alt, n_views)
            if not kept or np.mean([q.inlier_fraction[f] for f in used]) >= config.min_inlier_fraction:
                kept.append(q)
    best = kept[0]
    out = MultiViewPnPResult(best.pose, "", points, best.inlier_fraction, best.reprojection_rmse, len(H),
                             best.choice, best.cost, kept[1: 1 + config.alternatives])
    mean_frac = float(np.mean([out.inlier_fraction[f] for f in used]))
    if mean_frac < config.min_inlier_fraction:
        out.pose = None
        out.alternatives = []
        out.reason = f"no consensus (inlier fraction {mean_frac:.3f} < {config.min_inlier_fraction})"
    return out


def _hypothesis(g: CorrespondenceGroup, pose: np.ndarray, thr: float, used: list, alt: list, n_views: int) -> "JointHypothesis":
    """A pose's per-view choice of prediction, inlier fractions and RMS (views left out: -1, 0, nan)."""
    msac, chosen, _ = g.msac(pose[None], thr)
    chosen = chosen[0]                                          # sub-view per used view
    e = g.errors(pose[None])[0]
    inl = e < thr
    frac_sub = g.per_subview_mean(inl[None].astype(np.float64))[0]
    out = JointHypothesis(pose, [-1] * n_views, [0.0] * n_views, [float("nan")] * n_views, float(msac[0]))
    for k, f in enumerate(used):
        sv = chosen[k]
        sel = (g.view == sv) & inl
        out.inlier_fraction[f] = float(frac_sub[sv])
        out.reprojection_rmse[f] = float(np.sqrt(np.mean(e[sel] ** 2))) if sel.any() else float("nan")
        out.choice[f] = int(alt[sv])
    return out


def _pose_distance(T_a: np.ndarray, T_b: np.ndarray, centre, diameter: float) -> float:
    """How far apart two model-to-world poses put the object, in diameters
    (:func:`mirefine.core.geometry.pose_change` about its centre, at its radius)."""
    return pose_change(T_a, T_b, 0.5 * diameter, centre) / diameter
