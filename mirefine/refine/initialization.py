"""The group's initial poses (the paper's step 3, and beyond it the joint PnP): each view's own PnP
(or the caller's pose), the joint multi-view PnP's winner and runners-up, each with the prediction
it chose per view, and the views' re-crops at the joint pose."""
from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Sequence

import numpy as np

from mirefine.core.geometry import as_rigid, invert_rigid
from mirefine.init.multiview_pnp import (
    JointHypothesis,
    MultiViewPnPResult,
    multiview_pnp,
)
from mirefine.init.pnp import PnPResult, pnp_from_nocs


def initial_poses(views: Sequence, model, pnp_config) -> list:
    """Per view: a :class:`PnPResult` of its given ``init_pose`` or of its own PnP, None without
    prediction."""
    out = []
    for v in views:
        if not np.asarray(v.mask, bool).any():
            out.append(None)
        elif v.init_pose is not None:
            T = as_rigid(v.init_pose, f"view {v.name} init_pose")
            out.append(PnPResult(T, "", 0, 0, float("nan")))
        else:
            out.append(pnp_from_nocs(v.nocs, v.mask, model, v.intrinsics, pnp_config))
    return out


def joint_pose(views: Sequence, inits: list, model, config, symmetries=None, hypotheses: Sequence = ()):
    """The group's joint PnP (:func:`mirefine.init.multiview_pnp.multiview_pnp`), or None when
    ``config.joint_init`` is off, for a single view, or when the caller gave initial poses; each
    view's own successful PnP is one of its hypotheses, and so is each of ``hypotheses``
    (model-to-world)."""
    with_pred = [i for i, r in enumerate(inits) if r is not None]
    if not config.joint_init or len(with_pred) < 2 or any(v.init_pose is not None for v in views):
        return None
    w2c = [np.asarray(v.world_to_camera, dtype=np.float64) for v in views]
    hyps = [invert_rigid(w2c[i]) @ inits[i].pose for i in with_pred if inits[i].ok] + list(hypotheses)
    return multiview_pnp([v.nocs for v in views], [v.mask for v in views], [v.intrinsics for v in views],
                         w2c, model, config.joint_pnp, hyps, [list(v.candidates) for v in views], symmetries)


def with_recrops(views: Sequence, model_to_world: np.ndarray) -> list:
    """``views`` with each view's ``recrop`` prediction at ``model_to_world`` appended to its
    candidates (views without one, or whose re-crop finds nothing, stay as they are)."""
    out = []
    for v in views:
        new = None if v.recrop is None else v.recrop(np.asarray(v.world_to_camera, np.float64) @ model_to_world)
        out.append(v if new is None else replace(v, candidates=tuple(v.candidates) + (new,)))
    return out


@dataclass
class Initialization:
    """The group's initial poses.

    Attributes:
        main_views: the views, each with its own main prediction (after the re-crops were
            added to its candidates).
        inits: per view its own :class:`PnPResult` (or the given pose), None without prediction.
        joint: the joint PnP, None when it did not run.
        hypotheses: the joint PnP's winner, then its runners-up (:class:`JointHypothesis`), each
            with its choice of prediction per view; empty without a joint pose.
        timings: seconds: ``pnp`` (the views' own) and ``joint_pnp``.
    """

    main_views: list
    inits: list
    joint: MultiViewPnPResult | None = None
    hypotheses: list = field(default_factory=list)
    timings: dict = field(default_factory=dict)

    def with_choice(self, choice) -> list:
        """The views, each with the prediction ``choice`` picks (0 its main one, k its candidate k - 1)."""
        return [v if c <= 0 else replace(v, nocs=v.candidates[c - 1][0], mask=v.candidates[c - 1][1])
                for v, c in zip(self.main_views, choice)]

    @property
    def views(self) -> list:
        """The views as the joint PnP's winner reads them (the main views without a joint pose)."""
        return self.with_choice(self.hypotheses[0].choice) if self.hypotheses else list(self.main_views)

    def statuses(self) -> list:
        """Per view ``used``, ``pnp_failed`` or ``no_prediction``; a view whose own PnP failed is
        used when its correspondences (or a candidate's) took part in the joint pose."""
        joint_ok = self.joint is not None and self.joint.ok
        out = []
        for i, r in enumerate(self.inits):
            status = "no_prediction" if r is None else ("used" if r.ok else "pnp_failed")
            if status != "used" and joint_ok and self.joint.points[i] > 0:
                status = "used"
            out.append(status)
        return out


def hypotheses_of(joint) -> list:
    """The joint PnP's winner and runners-up as :class:`JointHypothesis` (empty when it failed)."""
    if joint is None or not joint.ok:
        return []
    return [JointHypothesis(joint.pose, joint.choice, joint.inlier_fraction, joint.reprojection_rmse,
                            joint.cost)] + list(joint.alternatives)
