"""One refined group's entry of results.json (:class:`GroupReport`): what the scene driver and
the batch record per group, and read back when an interrupted run resumes."""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from mirefine.refine.types import RefineResult


@dataclass
class GroupReport:
    """One group's entry of results.json."""

    im_ids: list
    ref_im_id: int | None
    ref_scores: dict
    loss_init: float
    loss_final: float
    iterations: int
    time_s: float
    init_time_s: float
    views: list = field(default_factory=list)
    start: str | None = None          # the starting pose: "view" (reference's own PnP) or "joint"
    group_detect: dict | None = None  # the multi-view detection vote: score, evidence per view, detect_time_s
    start_rank: int | None = None     # "joint": 0 the joint PnP's winner, k its k-th runner-up
    kept_start: bool = False          # the refined pose agreed less with the predictions than the start did,
    agreement_start: float | None = None    # so the start was returned (RefineConfig.keep_better);
    agreement_refined: float | None = None  # the agreements (Scorer.agreement) of both
    loss: str = "nocs"                # the loss minimized (RefineConfig.loss)
    contest: dict | None = None       # the start contest's image costs: candidates, costs, winner
    acceptance: dict | None = None    # nocs+image: the image costs of the start and the refined pose, accepted
    consensus: dict | None = None     # image / consensus: the robust consensus of the starts (by im_id)
    start_poses: list | None = None   # per view the descent's start (model to camera, 4x4, model units)
    poses: list | None = None         # per view the returned pose (model to camera, 4x4); None: no pose
    loss_history: list = field(default_factory=list)   # the loss (image cost) per iteration
    solver: str | None = None         # the solver that ran the descent (None: no descent, e.g. --loss consensus)

    @classmethod
    def of(cls, ids: list, res: RefineResult, detect_info: dict | None = None) -> "GroupReport":
        """The report of ``res``, the refinement of the images ``ids``."""
        init_time = res.timings.get("init", 0.0)
        views = [{"im_id": ids[k], "status": rep.status, "pnp": None if rep.pnp is None else (rep.pnp.reason or "ok"),
                  "score": rep.score, "iou": rep.iou, "candidate": rep.candidate, "recropped": rep.recropped,
                  "residual_median_mm": _num(rep.residual_median), "flagged_at": rep.flagged_at}
                 for k, rep in enumerate(res.views)]
        choice = res.reference_choice
        ref_scores = {}
        if choice is not None:
            ref_scores = {str(ids[k]): _num(s) for k, s in enumerate(choice.scores)}
            if res.joint is not None:
                ref_scores["joint"] = _num(choice.joint_score)
        return cls(im_ids=ids, ref_im_id=ids[res.reference] if res.ok else None, ref_scores=ref_scores,
                   loss_init=res.loss_init, loss_final=res.loss_final, iterations=res.iterations,
                   time_s=res.timings.get("total", 0.0) - init_time, init_time_s=init_time, views=views,
                   start=None if choice is None else choice.source, group_detect=detect_info,
                   start_rank=choice.joint_rank if choice is not None and choice.source == "joint" else None,
                   kept_start=bool(res.kept_initial), agreement_start=res.agreement_init,
                   agreement_refined=res.agreement_final, loss=res.loss, contest=res.contest, acceptance=res.acceptance,
                   consensus=_by_im_id(res.consensus, ids), start_poses=_poses(res.start_poses),
                   poses=_poses(res.poses) if res.ok else None,
                   loss_history=[_num(v) for v in res.loss_history], solver=res.solver)

    @classmethod
    def from_json(cls, doc: dict) -> "GroupReport":
        """The report :meth:`to_json` wrote (a finished group kept by an interrupted run)."""
        nan = float("nan")
        return cls(im_ids=list(doc["im_ids"]), ref_im_id=doc["ref_im_id"], ref_scores=dict(doc["ref_scores"]),
                   loss_init=nan if doc["loss_init"] is None else doc["loss_init"],
                   loss_final=nan if doc["loss_final"] is None else doc["loss_final"], iterations=doc["iterations"],
                   time_s=doc["time_s"], init_time_s=doc["init_time_s"], views=list(doc["views"]), start=doc["start"],
                   group_detect=doc["group_detect"], start_rank=doc["start_rank"], kept_start=doc["kept_start"],
                   agreement_start=doc["agreement_start"], agreement_refined=doc["agreement_refined"],
                   loss=doc.get("loss", "nocs"), contest=doc.get("contest"), acceptance=doc.get("acceptance"),
                   consensus=doc.get("consensus"), start_poses=doc.get("start_poses"), poses=doc.get("poses"),
                   loss_history=list(doc.get("loss_history", [])), solver=doc.get("solver"))

    def to_json(self) -> dict:
        return {"im_ids": self.im_ids, "ref_im_id": self.ref_im_id, "ref_scores": self.ref_scores,
                "loss_init": _num(self.loss_init), "loss_final": _num(self.loss_final), "iterations": self.iterations,
                "time_s": self.time_s, "init_time_s": self.init_time_s, "start": self.start,
                "start_rank": self.start_rank, "kept_start": self.kept_start,
                "agreement_start": _num(self.agreement_start), "agreement_refined": _num(self.agreement_refined),
                "group_detect": self.group_detect, "loss": self.loss, "contest": self.contest,
                "acceptance": self.acceptance, "consensus": self.consensus, "views": self.views,
                "start_poses": self.start_poses, "poses": self.poses, "loss_history": self.loss_history,
                "solver": self.solver}


def _by_im_id(record: dict | None, ids: list) -> dict | None:
    """A consensus record with its view indices (medoid, inliers) as the group's im_ids."""
    if record is None:
        return None
    return {**record, "medoid": ids[record["medoid"]], "inliers": [ids[k] for k in record["inliers"]]}


def _poses(poses) -> list | None:
    """``(V, 4, 4)`` poses as nested lists at 9 significant digits (sub-micrometre for metre-scale
    scenes), or None."""
    if poses is None:
        return None
    return [[[float(f"{v:.9g}") for v in row] for row in np.asarray(T, np.float64)] for T in poses]


def _num(x):
    return None if x is None or not np.isfinite(x) else float(x)
