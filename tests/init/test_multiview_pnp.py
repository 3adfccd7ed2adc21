"""mirefine.init.multiview_pnp: ground-truth recovery, robustness to noisy and wrong views, detection
candidates, symmetric frames, support first, runners-up, bad input."""
from dataclasses import replace

import numpy as np
import pytest

from mirefine.core.errors import InputError
from mirefine.core.geometry import invert_rigid
from mirefine.eval.metrics import add, rotation_error_deg, translation_error
from mirefine.init.multiview_pnp import MultiViewPnPConfig, multiview_pnp
from mirefine.init.pnp import pnp_from_nocs
from mirefine.refine.config import RefineConfig
from mirefine.refine.refiner import MultiViewRefiner
from mirefine.refine.types import views_from_arrays
from mirefine.synth.scenarios import CameraRig, Corruption, make_scenario
from tests.helpers import HEAVY, MILD, distractor_candidates


def run(sc, config=MultiViewPnPConfig(), views=None, hypotheses=()):
    views = range(len(sc.gt_poses)) if views is None else views
    return multiview_pnp([sc.pred_nocs[i] for i in views], [sc.pred_mask[i] for i in views],
                         [sc.cameras.intrinsics[i] for i in views], [sc.cameras.world_to_camera[i] for i in views],
                         sc.model, config, hypotheses)


def in_camera(sc, pose, i):
    return sc.cameras.world_to_camera[i] @ pose


def test_recovers_the_ground_truth_from_clean_predictions(default_model):
    sc = make_scenario(default_model, CameraRig(views=4), MILD, seed=3)
    res = run(sc)
    assert res.ok, res.reason
    assert res.points == [600] * 4 and min(res.inlier_fraction) > 0.9
    assert 0 <= res.best_view < 4 and res.hypotheses == MultiViewPnPConfig().iterations + 4   # + each view's own RANSAC
    for i in range(4):
        est, gt = in_camera(sc, res.pose, i), sc.gt_poses[i]
        assert rotation_error_deg(est[:3, :3], gt[:3, :3]) < 0.5
        assert translation_error(est[:3, 3], gt[:3, 3]) < 2.0


def test_noisy_predictions_joint_beats_every_single_view(default_model):
    """Noisy NOCS: each view's own PnP is far off (mostly in depth); the group's joint pose is
    within 20% of the diameter (measured: 8-16 mm ADD on the 102 mm ape with the default 600
    points per view; 7-10 mm with 1,500) on 3 seeded groups."""
    for seed in range(3):
        sc = make_scenario(default_model, CameraRig(views=4), HEAVY, seed=40 + seed)
        res = run(sc)
        assert res.ok, res.reason
        joint, single = [], []
        for i in range(4):
            gt = sc.gt_poses[i]
            est = in_camera(sc, res.pose, i)
            joint.append(add(est[:3, :3], est[:3, 3], gt[:3, :3], gt[:3, 3], default_model.vertices))
            own = pnp_from_nocs(sc.pred_nocs[i], sc.pred_mask[i], default_model, sc.cameras.intrinsics[i])
            single.append(np.inf if not own.ok else
                          add(own.pose[:3, :3], own.pose[:3, 3], gt[:3, :3], gt[:3, 3], default_model.vertices))
        assert max(joint) < 0.2 * default_model.diameter, (seed, joint)
        assert max(joint) < np.median(single), (seed, joint, single)


def test_a_wholly_wrong_view_is_outvoted(default_model):
    sc = make_scenario(default_model, CameraRig(views=4), Corruption(wrong_views=1), seed=103)
    res = run(sc)
    assert res.ok, res.reason
    wrong = sc.wrong[0]
    assert res.inlier_fraction[wrong] < 0.2 < min(f for i, f in enumerate(res.inlier_fraction) if i != wrong)
    for i in range(4):
        if i != wrong:
            est, gt = in_camera(sc, res.pose, i), sc.gt_poses[i]       # measured 6.7 mm: ADD success
            assert add(est[:3, :3], est[:3, 3], gt[:3, :3], gt[:3, 3], default_model.vertices) < 0.1 * default_model.diameter


def test_views_without_correspondences_are_left_out_and_hypotheses_are_scored(default_model):
    sc = make_scenario(default_model, CameraRig(views=2), MILD, seed=5)
    sc.pred_mask[1][:] = False
    # no minimal samples: the given hypothesis (view 0's PnP, carried) is all there is
    own = pnp_from_nocs(sc.pred_nocs[0], sc.pred_mask[0], default_model, sc.cameras.intrinsics[0])
    hyp = invert_rigid(sc.cameras.world_to_camera[0]) @ own.pose
    res = run(sc, MultiViewPnPConfig(iterations=0, subview_ransac=0), hypotheses=[hyp])
    assert res.ok and res.points[1] == 0 and res.inlier_fraction[1] == 0.0 and res.best_view == 0
    assert res.hypotheses == 1
    sc.pred_mask[0][:] = False
    empty = run(sc)
    assert not empty.ok and "no view has 20 or more correspondences" in empty.reason


def test_bad_input_names_what_is_wrong(default_model):
    sc = make_scenario(default_model, CameraRig(views=2), MILD, seed=5)
    with pytest.raises(InputError, match="equally long"):
        multiview_pnp(sc.pred_nocs, sc.pred_mask[:1], sc.cameras.intrinsics, sc.cameras.world_to_camera, default_model)
    with pytest.raises(InputError, match=r"view 1: nocs must have shape"):
        multiview_pnp([sc.pred_nocs[0], sc.pred_nocs[1][:, :, :2]], sc.pred_mask, sc.cameras.intrinsics,
                      sc.cameras.world_to_camera, default_model)
    with pytest.raises(InputError, match="view 0 world_to_camera"):
        multiview_pnp(sc.pred_nocs, sc.pred_mask, sc.cameras.intrinsics, [np.ones((4, 4))] * 2, default_model)
    with pytest.raises(InputError, match="reprojection_error must be > 0"):
        MultiViewPnPConfig(reprojection_error=0)
    with pytest.raises(InputError, match="sample_size must be an integer >= 4"):
        MultiViewPnPConfig(sample_size=3)
    with pytest.raises(InputError, match="min_inlier_fraction must be in"):
        MultiViewPnPConfig(min_inlier_fraction=1.5)


def test_each_view_counts_with_the_detection_candidate_that_agrees(default_model):
    """A view whose main prediction is wholly wrong but whose other candidate is right: the joint
    PnP takes the candidate there (choice 1), and keeps the main prediction where the candidate
    is the wrong one."""
    sc = make_scenario(default_model, CameraRig(views=4), Corruption(wrong_views=1), seed=103)
    wrong = sc.wrong[0]
    right = (wrong + 1) % 4
    cands = [[] for _ in range(4)]
    cands[wrong] = [(sc.gt_nocs[wrong], sc.gt_mask[wrong])]
    cands[right] = [(sc.pred_nocs[wrong], sc.pred_mask[wrong])]       # another view's wrong map: clutter here
    res = multiview_pnp(list(sc.pred_nocs), list(sc.pred_mask), list(sc.cameras.intrinsics),
                        list(sc.cameras.world_to_camera), default_model, candidates=cands)
    assert res.ok and res.choice[wrong] == 1 and res.choice[right] == 0
    assert [c for i, c in enumerate(res.choice) if i not in (wrong, right)] == [0, 0]
    assert min(res.inlier_fraction) > 0.5
    est, gt = in_camera(sc, res.pose, wrong), sc.gt_poses[wrong]
    assert add(est[:3, :3], est[:3, 3], gt[:3, :3], gt[:3, 3], default_model.vertices) < 0.05 * default_model.diameter
    # the refiner uses the chosen candidate's maps for that view
    views = [replace(v, candidates=tuple(cands[i])) for i, v in enumerate(views_from_arrays(sc.pred_nocs, sc.pred_mask, sc.cameras))]
    out = MultiViewRefiner(default_model, RefineConfig(iterations=5)).refine(views)
    assert out.views[wrong].candidate == 1 and out.views[wrong].status == "used"
    assert [v.candidate for i, v in enumerate(out.views) if i != wrong] == [0, 0, 0]
    with pytest.raises(InputError, match=r"candidates must hold one list per view \(4\), got 2"):
        multiview_pnp(list(sc.pred_nocs), list(sc.pred_mask), list(sc.cameras.intrinsics),
                      list(sc.cameras.world_to_camera), default_model, candidates=cands[:2])


def test_the_pose_more_views_support_beats_a_cheaper_one_that_one_view_supports(default_model):
    """The real LM-O failure (a static neighbour that one view's detector mistakes for the object):
    one view carries a clean candidate of the object at a wrong pose, a diameter away, which fits
    it perfectly; every view's own prediction is noisy. That view's MSAC cost (0.75: three views at
    the cap) is lower than the truth's (0.82), so ranking by cost alone takes the wrong pose;
    ranking first by the number of views with ``support_fraction`` inliers takes the truth, which
    all 4 views support."""
    from mirefine.core.geometry import Cameras
    from mirefine.core.rotations import axis_angle_to_matrix
    from mirefine.synth.scenarios import render_truth

    sc = make_scenario(default_model, CameraRig(views=4), Corruption(noise=8.0, smooth_noise=6.0, occlusion=0.25),
                       seed=3)
    wrong = np.eye(4)
    wrong[:3, :3] = axis_angle_to_matrix(np.array([0.0, 2.5, 0.0]))
    c = default_model.center
    wrong[:3, 3] = c - wrong[:3, :3] @ c + np.array([1.0, 0.3, 0.0]) * default_model.diameter
    nocs, mask = render_truth(default_model, Cameras(tuple(sc.cameras.intrinsics[:1]),
                                                     sc.cameras.world_to_camera[:1] @ wrong))
    cands = [[(nocs[0], mask[0])], [], [], []]

    def solve(need):
        res = multiview_pnp(list(sc.pred_nocs), list(sc.pred_mask), list(sc.cameras.intrinsics),
                            list(sc.cameras.world_to_camera), default_model, MultiViewPnPConfig(min_support_views=need),
                            candidates=cands)
        est, gt = in_camera(sc, res.pose, 0), sc.gt_poses[0]
        return res, add(est[:3, :3], est[:3, 3], gt[:3, :3], gt[:3, 3], default_model.vertices) / default_model.diameter

    by_cost, err = solve(1)
    assert by_cost.choice[0] == 1 and err > 1.0 and by_cost.cost < 0.78              # measured 1.09, 0.75
    by_support, err = solve(MultiViewPnPConfig().min_support_views)
    assert by_support.choice == [0, 0, 0, 0] and min(by_support.inlier_fraction) > 0.2   # measured 0.25-0.41
    assert err < 0.08 and by_support.cost > by_cost.cost                                # measured 0.04, 0.82
    with pytest.raises(InputError, match="min_support_views must be an integer >= 1"):
        MultiViewPnPConfig(min_support_views=0)
    with pytest.raises(InputError, match=r"support_fraction must be in \[0, 1\]"):
        MultiViewPnPConfig(support_fraction=1.5)


def test_each_view_may_predict_in_another_symmetric_frame(default_model):
    """Predictions of a symmetric object in a different symmetric frame per view (as a network
    trained on it does): read in every frame, all views agree with the true pose; read in one
    frame only, the flipped views are outvoted."""
    c = default_model.center
    flip = np.eye(4)
    flip[:3, :3] = np.diag([-1.0, -1.0, 1.0])               # 180 deg about z through the box centre
    flip[:3, 3] = c - flip[:3, :3] @ c
    sym = np.stack([np.eye(4), flip])
    sc = make_scenario(default_model, CameraRig(views=4), MILD, seed=21, symmetries=sym, flip_probability=0.5)
    flipped = [i for i in range(4) if not np.allclose(sc.pred_nocs[i][sc.pred_mask[i]], sc.gt_nocs[i][sc.pred_mask[i]],
                                                      atol=0.05)]
    assert 0 < len(flipped) < 4, flipped                     # the seed flips some views, not all
    res = multiview_pnp(list(sc.pred_nocs), list(sc.pred_mask), list(sc.cameras.intrinsics),
                        list(sc.cameras.world_to_camera), default_model, symmetries=sym)
    assert res.ok and min(res.inlier_fraction) > 0.9
    for i in range(4):           # right up to the symmetry (ADD-S-like: the model is the ape, the flip is fake)
        gt = sc.gt_poses[i]
        err = min(add(E[:3, :3], E[:3, 3], gt[:3, :3], gt[:3, 3], default_model.vertices)
                  for E in (in_camera(sc, res.pose, i), in_camera(sc, res.pose @ flip, i)))
        assert err < 0.02 * default_model.diameter
    plain = run(sc)
    assert min(plain.inlier_fraction) < 0.5, plain.inlier_fraction      # one frame only: some views outvoted
    with pytest.raises(InputError, match=r"symmetries must be \(S, 4, 4\)"):
        multiview_pnp(list(sc.pred_nocs), list(sc.pred_mask), list(sc.cameras.intrinsics),
                      list(sc.cameras.world_to_camera), default_model, symmetries=np.zeros((2, 3, 3)))


def test_a_view_with_only_a_candidate_takes_part(default_model):
    """A view whose main prediction is empty but whose candidate shows the object is used
    through the joint PnP (with that candidate's maps)."""
    sc = make_scenario(default_model, CameraRig(views=3), MILD, seed=9)
    views = views_from_arrays(sc.pred_nocs, sc.pred_mask, sc.cameras)
    views[1] = replace(views[1], nocs=np.zeros_like(sc.pred_nocs[1]), mask=np.zeros_like(sc.pred_mask[1]),
                       candidates=((sc.pred_nocs[1], sc.pred_mask[1]),))
    res = MultiViewRefiner(default_model, RefineConfig(iterations=5)).refine(views)
    assert res.ok and res.views[1].status == "used" and res.views[1].candidate == 1 and res.joint.choice[1] == 1
    assert res.views[1].iou > 0.8


def test_the_joint_pnp_keeps_distinct_runners_up(default_model):
    """Two poses that the views support: the truth (each view's main prediction) and a clean
    candidate in every view at another pose. The winner and its runner-up are those two, each
    with its own choice of predictions per view; near-duplicates of the winner are not kept."""
    from mirefine.core.geometry import Cameras
    from mirefine.init.multiview_pnp import _pose_distance
    from mirefine.synth.scenarios import render_truth

    sc = make_scenario(default_model, CameraRig(views=4), MILD, seed=5)
    wrong, cands = distractor_candidates(sc, default_model)
    nocs, mask = render_truth(default_model, Cameras(tuple(sc.cameras.intrinsics), sc.cameras.world_to_camera @ wrong))
    clean = [[(n, m)] for n, m in zip(nocs, mask)]
    truth = invert_rigid(sc.cameras.world_to_camera[0]) @ sc.gt_poses[0]
    res = multiview_pnp(list(sc.pred_nocs), list(sc.pred_mask), list(sc.cameras.intrinsics),
                        list(sc.cameras.world_to_camera), default_model, candidates=clean)
    assert res.ok and len(res.alternatives) >= 1
    poses = [res.pose] + [a.pose for a in res.alternatives]
    choices = [res.choice] + [a.choice for a in res.alternatives]
    d = lambda T, U: _pose_distance(T, U, default_model.center, default_model.diameter)
    near_truth = [k for k, T in enumerate(poses) if d(T, truth) < 0.05]
    near_wrong = [k for k, T in enumerate(poses) if d(T, wrong) < 0.05]
    assert len(near_truth) == 1 and len(near_wrong) == 1, [(d(T, truth), d(T, wrong)) for T in poses]
    assert choices[near_truth[0]] == [0] * 4 and choices[near_wrong[0]] == [1] * 4
    assert all(d(poses[a], poses[b]) > MultiViewPnPConfig().alternative_distance
               for a in range(len(poses)) for b in range(a))
    none = multiview_pnp(list(sc.pred_nocs), list(sc.pred_mask), list(sc.cameras.intrinsics),
                         list(sc.cameras.world_to_camera), default_model, MultiViewPnPConfig(alternatives=0),
                         candidates=clean)
    assert none.alternatives == [] and np.allclose(none.pose, res.pose)
    with pytest.raises(InputError, match="alternatives must be an integer >= 0"):
        MultiViewPnPConfig(alternatives=-1)
    with pytest.raises(InputError, match="alternative_distance must be >= 0"):
        MultiViewPnPConfig(alternative_distance=float("nan"))
