"""mirefine.refine.start: the joint start where every view fails alone, each start scored with its own
predictions, runners-up, every view's own pose, the re-crop of a view the start misses."""
from dataclasses import replace

import numpy as np
import pytest

from mirefine.core.geometry import invert_rigid
from mirefine.eval.metrics import add
from mirefine.init.pnp import PnPConfig
from mirefine.refine.config import RefineConfig
from mirefine.refine.refiner import MultiViewRefiner
from mirefine.refine.types import views_from_arrays
from mirefine.synth.scenarios import CameraRig, make_scenario
from tests.helpers import HEAVY, MILD, distractor_candidates


def _fake_joint(refiner, winner, choice, alternatives, n_views):
    """The refiner's joint PnP replaced by a fixed outcome (winner pose and its choice, runners-up)."""
    from mirefine.init.multiview_pnp import MultiViewPnPResult

    res = MultiViewPnPResult(winner, "", [500] * n_views, [0.9] * n_views, [1.0] * n_views, 10, list(choice), 0.3,
                             list(alternatives))
    refiner.joint_initial_pose = lambda views, inits, hypotheses=(): res
    return res


def test_refiner_starts_from_the_joint_pose_when_every_single_view_fails(default_model):
    """Per-view PnP made to fail everywhere: the joint PnP still gives the group a start, the
    views are used, and the refined pose is right."""
    sc = make_scenario(default_model, CameraRig(views=3), MILD, seed=9)
    refiner = MultiViewRefiner(default_model, RefineConfig(pnp=PnPConfig(min_inliers=10 ** 6), iterations=10))
    res = refiner.refine(views_from_arrays(sc.pred_nocs, sc.pred_mask, sc.cameras))
    assert res.ok and res.reference_choice.source == "joint" and res.joint.ok
    assert all(v.status == "used" and v.pnp is not None and not v.pnp.ok for v in res.views)
    assert np.isfinite(res.reference_choice.joint_score) and np.isnan(res.reference_choice.scores).all()
    for i in range(3):
        est, gt = res.poses[i], sc.gt_poses[i]
        assert add(est[:3, :3], est[:3, 3], gt[:3, :3], gt[:3, 3], default_model.vertices) < 0.02 * default_model.diameter
    off = MultiViewRefiner(default_model, RefineConfig(pnp=PnPConfig(min_inliers=10 ** 6), joint_init=False,
                                                       iterations=0)).refine(views_from_arrays(sc.pred_nocs, sc.pred_mask, sc.cameras))
    assert not off.ok and off.joint is None and all(v.status == "pnp_failed" for v in off.views)


def test_refining_from_the_joint_pose_recovers_what_the_paper_start_cannot(default_model):
    """Noisy predictions (each view's own PnP 60-770 mm off): started from the joint PnP, the
    refinement lands within 5% of the diameter in all 4 views (measured 1.2-3.9 mm on the 102 mm
    ape); started as the paper does, from the best view's own PnP, it fails every group."""
    joint = MultiViewRefiner(default_model)
    paper = MultiViewRefiner(default_model, RefineConfig(joint_init=False))
    for seed in range(3):
        sc = make_scenario(default_model, CameraRig(views=4), HEAVY, seed=40 + seed)
        res = joint.refine(views_from_arrays(sc.pred_nocs, sc.pred_mask, sc.cameras))
        rc = res.reference_choice
        assert rc.source == "joint" and rc.agreement_joint > rc.agreement_view, (seed, rc)
        errs = [add(res.poses[i][:3, :3], res.poses[i][:3, 3], sc.gt_poses[i][:3, :3], sc.gt_poses[i][:3, 3],
                    default_model.vertices) for i in range(4)]
        assert max(errs) < 0.05 * default_model.diameter, (seed, errs)
        old = paper.refine(views_from_arrays(sc.pred_nocs, sc.pred_mask, sc.cameras))
        assert old.joint is None and old.reference_choice.source == "view"
        gt = sc.gt_poses[0]
        assert add(old.poses[0][:3, :3], old.poses[0][:3, 3], gt[:3, :3], gt[:3, 3],
                   default_model.vertices) > 0.1 * default_model.diameter


def test_each_start_is_scored_with_its_own_predictions(default_model):
    """The real LM-O ape failure: the joint PnP's winner is wrong, fitted to a candidate in every
    view that no render explains (another object), and every view's own prediction is right.
    - The paper's start (the best view's own PnP) is scored with the main predictions, so it beats
      the wrong winner, and the refinement uses the main predictions (candidate 0 everywhere).
      Scored with the winner's choice of candidates, as before, it explained nothing either and
      the tie went to the joint pose.
    - With the truth among the joint PnP's runners-up (and the views' own PnP failing) the
      runner-up wins by rendering: ``joint_rank`` 1."""
    from mirefine.init.multiview_pnp import JointHypothesis

    sc = make_scenario(default_model, CameraRig(views=4), MILD, seed=5)
    wrong, cands = distractor_candidates(sc, default_model)
    truth = invert_rigid(sc.cameras.world_to_camera[0]) @ sc.gt_poses[0]
    views = [replace(v, candidates=(cands[i],)) for i, v in enumerate(views_from_arrays(sc.pred_nocs, sc.pred_mask, sc.cameras))]

    def err(res):
        est, gt = res.poses[0], sc.gt_poses[0]
        return add(est[:3, :3], est[:3, 3], gt[:3, :3], gt[:3, 3], default_model.vertices) / default_model.diameter

    refiner = MultiViewRefiner(default_model, RefineConfig(iterations=5))
    _fake_joint(refiner, wrong, [1, 1, 1, 1], [], 4)
    res = refiner.refine(views)
    rc = res.reference_choice
    assert rc.source == "view" and rc.joint_rank == -1, rc
    assert rc.agreement_view > 0.8 and rc.agreement_joint < 0.1, rc       # measured 0.99 and 0.00
    assert [v.candidate for v in res.views] == [0] * 4 and all(v.status == "used" for v in res.views)
    assert err(res) < 0.05

    lost = MultiViewRefiner(default_model, RefineConfig(iterations=5, pnp=PnPConfig(min_inliers=10 ** 6)))
    _fake_joint(lost, wrong, [1, 1, 1, 1], [JointHypothesis(truth, [0] * 4, [0.5] * 4, [2.0] * 4, 0.5)], 4)
    res = lost.refine(views)
    rc = res.reference_choice
    assert rc.source == "joint" and rc.joint_rank == 1, rc
    assert rc.agreement_alternatives[0] > 0.8 > 0.1 > rc.agreement_joint, rc
    assert [v.candidate for v in res.views] == [0] * 4 and err(res) < 0.05


def test_every_views_own_pose_enters_the_contest(default_model):
    """The paper's score sums each frame's loss and leaves out the frames a pose misses, so a
    wrong pose that explains one view exactly and no other can win it. Here view 0's prediction
    is the object at a pose nearer to its camera (a clean render: its own PnP fits it exactly,
    and carried into the other views it misses their predictions), the paper's pick; the joint
    PnP is wrong as well (scrambled candidates). Every view's own pose enters the contest by
    rendering: one of views 1-3 (the truth, explaining three views of four) wins over the
    paper's pick (one of four). With ``every_view_start=False`` the paper's pick refines."""
    from mirefine.core.geometry import Cameras
    from mirefine.synth.scenarios import render_truth

    sc = make_scenario(default_model, CameraRig(views=4), MILD, seed=5)
    wrong, cands = distractor_candidates(sc, default_model)
    near = sc.gt_poses[0].copy()
    near[:3, 3] *= 0.6                         # nearer to camera 0 on its ray: far from the object in the others
    near = invert_rigid(sc.cameras.world_to_camera[0]) @ near
    nocs, mask = render_truth(default_model, Cameras(tuple(sc.cameras.intrinsics), sc.cameras.world_to_camera @ near))
    views = [replace(v, candidates=(cands[i],)) for i, v in enumerate(views_from_arrays(sc.pred_nocs, sc.pred_mask, sc.cameras))]
    views[0] = replace(views[0], nocs=nocs[0], mask=mask[0])

    def err(res):
        est, gt = res.poses[0], sc.gt_poses[0]
        return add(est[:3, :3], est[:3, 3], gt[:3, :3], gt[:3, 3], default_model.vertices) / default_model.diameter

    results = {}
    for every in (True, False):
        refiner = MultiViewRefiner(default_model, RefineConfig(iterations=5, every_view_start=every))
        _fake_joint(refiner, wrong, [1, 1, 1, 1], [], 4)
        results[every] = refiner.refine(views)
    rc = results[True].reference_choice
    # measured: paper scores [24.6, 858, 859, 802], agreements [0.25, 0.68, 0.70, 0.75]
    assert rc.paper_index == 0 and rc.scores[0] < 0.1 * rc.scores[1:].min(), rc
    assert rc.source == "view" and rc.index == int(np.nanargmax(rc.agreement_views)) != 0, rc
    assert rc.agreement_views[0] < 0.3 < 0.6 < rc.agreement_views[1:].min() and rc.agreement_joint < 0.05, rc
    assert err(results[True]) < 0.05                            # measured 0.004
    off = results[False].reference_choice
    assert off.source == "view" and off.index == off.paper_index == 0, off
    assert np.isnan(off.agreement_views[1:]).all() and off.agreement_view == pytest.approx(rc.agreement_views[0])
    assert err(results[False]) > 1.0                            # measured 2.3 diameters off


def test_a_view_the_start_misses_predicts_again_where_the_start_puts_the_object(default_model):
    """The real LM-O single-view failure: views 1-3 detected another object (the distractor, its
    NOCS scrambled), so the start (view 0's own pose; the joint PnP is faked wrong) misses their
    predictions and the refinement would rest on view 0 alone. With ``recrop_missed`` each of
    them predicts again on the crop where the start puts the object (here an ideal network that
    finds the object when the crop's centre is within a third of a diameter of it) and refines
    with that; view 0, which the start explains, is not asked. Without it they keep the
    distractor's maps."""
    sc = make_scenario(default_model, CameraRig(views=4), MILD, seed=5)
    wrong, cands = distractor_candidates(sc, default_model)
    asked = []

    def recrop_for(i):
        def recrop(model_to_camera):
            gt = sc.gt_poses[i]
            centre = lambda T: T[:3, :3] @ default_model.center + T[:3, 3]
            asked.append(i)
            near = np.linalg.norm(centre(model_to_camera) - centre(gt)) < default_model.diameter / 3
            return (sc.gt_nocs[i], sc.gt_mask[i]) if near else None
        return recrop

    views = [replace(v, recrop=recrop_for(i)) for i, v in enumerate(views_from_arrays(sc.pred_nocs, sc.pred_mask, sc.cameras))]
    for i in (1, 2, 3):
        views[i] = replace(views[i], nocs=cands[i][0], mask=cands[i][1])

    def err(res):
        est, gt = res.poses[0], sc.gt_poses[0]
        return add(est[:3, :3], est[:3, 3], gt[:3, :3], gt[:3, 3], default_model.vertices) / default_model.diameter

    results = {}
    for on in (True, False):
        refiner = MultiViewRefiner(default_model, RefineConfig(iterations=30, recrop=False, recrop_missed=on))
        _fake_joint(refiner, wrong, [0, 0, 0, 0], [], 4)
        asked.clear()
        results[on] = (refiner.refine(views), sorted(asked))
    res, asked_on = results[True]
    assert res.ok and res.reference_choice.source == "view" and res.reference == 0, res.reference_choice
    assert asked_on == [1, 2, 3]
    assert [v.recropped for v in res.views] == [False, True, True, True]
    assert all(v.status == "used" and v.iou > 0.8 for v in res.views), [(v.status, v.iou) for v in res.views]
    assert err(res) < 0.01                                       # measured 0.0018
    off, asked_off = results[False]
    assert err(off) > 5 * err(res)                               # measured 0.018: view 0 alone
    assert asked_off == [] and not any(v.recropped for v in off.views)
    assert [v.status for v in off.views] == ["used"] + ["dropped_wrong"] * 3 and max(v.iou for v in off.views[1:]) < 0.25
