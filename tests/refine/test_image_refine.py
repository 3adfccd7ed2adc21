"""mirefine.refine.image_refine: the start candidates, the image-only refinement recovering a known
pose from rendered photographs, and its input errors."""
import numpy as np
import pytest
import torch

from mirefine.core.errors import InputError
from mirefine.core.geometry import Intrinsics, invert_rigid, pose_change
from mirefine.refine import MultiViewRefiner, RefineConfig
from mirefine.refine.image_refine import start_candidates, to_symmetric_frame
from mirefine.refine.types import View
from mirefine.render import MitsubaRenderer
from tests.helpers import centred_pose, perturbed, ring_cameras


def test_candidates_are_the_consensus_the_agreeing_consensus_and_each_view(default_model):
    rng = np.random.default_rng(0)
    gt = centred_pose(default_model)
    starts = {k: perturbed(gt, default_model, rng, angle=2.0, shift=2.0) for k in range(3)}
    starts[3] = perturbed(gt, default_model, rng, angle=60.0, shift=80.0)            # a wrong start
    cands = dict(start_candidates(starts, default_model.center, default_model.diameter))
    assert list(cands) == ["consensus", "consensus_agreeing", "view 0", "view 1", "view 2", "view 3"]
    d = default_model.diameter
    assert pose_change(cands["consensus_agreeing"], gt, d / 2, default_model.center) < 0.05 * d
    assert pose_change(cands["consensus"], gt, d / 2, default_model.center) > 0.1 * d
    same = {k: gt for k in range(2)}
    assert np.allclose(start_candidates(same, default_model.center, d)[0][1], gt)


def test_symmetric_starts_are_averaged_in_one_symmetric_frame(default_model):
    """Two starts of a rotationally symmetric object that differ by a symmetry (180 degrees about
    z) are the same physical pose: their consensus is that pose, not a half-way rotation."""
    flip = np.diag([-1.0, -1.0, 1.0, 1.0])
    symmetries = np.stack([np.eye(4), flip])
    gt = centred_pose(default_model)
    other = gt @ flip
    assert np.allclose(to_symmetric_frame(other, gt, symmetries), gt)
    (_, consensus), *_ = start_candidates({0: gt, 1: other}, np.zeros(3), 100.0, symmetries)
    assert np.allclose(consensus, gt, atol=1e-9)


@pytest.fixture(scope="module")
def photographed(default_model):
    """Three views whose photographs are the default object's coloured render at the truth on a
    textured background."""
    K = Intrinsics(520.0, 500.0, 160.0, 120.0, 320, 240)
    cams = ring_cameras(K, 3, distance=420.0, seed=5)
    T_gt = centred_pose(default_model)
    return K, cams, T_gt, _photographs(default_model, K, cams, T_gt)


def _photographs(model, K, cams, T_gt) -> np.ndarray:
    """``(V, H, W, 3)`` uint8: ``model``'s coloured render at ``T_gt`` over a seeded textured background."""
    with torch.no_grad():
        out = MitsubaRenderer(model, K.width, K.height, colors=True).render(torch.as_tensor(T_gt), cams)
    rng = np.random.default_rng(3)
    back = rng.uniform(0.2, 0.7, (len(cams), K.height, K.width, 3)) * np.array([0.4, 0.7, 1.0])
    return (255 * np.where(out.mask.numpy()[..., None] > 0.5, out.color.numpy(), back)).astype(np.uint8)


def test_image_refinement_recovers_the_pose_from_perturbed_starts(default_model, photographed):
    """Starts 6 degrees and 8 mm off per view (about 10% of the diameter): after refinement every
    view's pose is within 2% of the diameter of the truth; the result records the loss and the
    contest."""
    K, cams, T_gt, rgb = photographed
    rng = np.random.default_rng(7)
    views = [View(None, None, K, cams.world_to_camera[k],
                  perturbed(cams.world_to_camera[k] @ T_gt, default_model, rng, angle=6.0, shift=8.0), name=k,
                  rgb=rgb[k]) for k in range(3)]
    res = MultiViewRefiner(default_model, RefineConfig(loss="image")).refine(views)
    assert res.ok and res.loss == "image" and res.contest["winner"] in res.contest["candidates"]
    d = default_model.diameter
    for k in range(3):
        truth = cams.world_to_camera[k] @ T_gt
        assert pose_change(views[k].init_pose, truth, d / 2, default_model.center) > 0.08 * d
        assert pose_change(res.poses[k], truth, d / 2, default_model.center) < 0.02 * d
    assert all(0.8 <= v.score <= 1.0 for v in res.views)
    assert res.residual_history[-1] < res.residual_history[0]      # the median edge distance, px
    world = [invert_rigid(cams.world_to_camera[k]) @ res.poses[k] for k in range(3)]
    assert np.allclose(world[0], world[2])                   # one pose, carried into every view


def test_image_loss_needs_photographs_and_nocs_needs_predictions(default_model, photographed):
    K, cams, T_gt, rgb = photographed
    start = cams.world_to_camera[0] @ T_gt
    with pytest.raises(InputError, match=r"view 7: the image loss needs its photograph \(View.rgb\)"):
        MultiViewRefiner(default_model, RefineConfig(loss="image")).refine(
            [View(None, None, K, cams.world_to_camera[0], start, name=7)])
    with pytest.raises(InputError, match=r"views \[0\] have no prediction .* loss='image'"):
        MultiViewRefiner(default_model).refine([View(None, None, K, cams.world_to_camera[0], start, name=0,
                                                     rgb=rgb[0])])
    with pytest.raises(InputError, match=r"view 0: rgb must be \(240, 320, 3\)"):
        MultiViewRefiner(default_model, RefineConfig(loss="image")).refine(
            [View(None, None, K, cams.world_to_camera[0], start, name=0, rgb=rgb[0][:100])])


def test_a_group_without_any_start_returns_no_pose(default_model, photographed):
    K, cams, _, rgb = photographed
    res = MultiViewRefiner(default_model, RefineConfig(loss="image")).refine(
        [View(None, None, K, cams.world_to_camera[k], None, name=k, rgb=rgb[k]) for k in range(2)])
    assert not res.ok and [v.status for v in res.views] == ["no_prediction"] * 2


def test_object_masks_from_elsewhere_replace_the_colour_model(default_model, photographed):
    """With the true masks given (``View.object_mask``) the region term's object probability is the
    mask itself, and the refinement recovers the pose as well."""
    K, cams, T_gt, rgb = photographed
    with torch.no_grad():
        masks = MitsubaRenderer(default_model, 320, 240).render(torch.as_tensor(T_gt), cams).mask.numpy() > 0.5
    rng = np.random.default_rng(8)
    views = [View(None, None, K, cams.world_to_camera[k],
                  perturbed(cams.world_to_camera[k] @ T_gt, default_model, rng, angle=6.0, shift=8.0), name=k,
                  rgb=rgb[k], object_mask=masks[k]) for k in range(3)]
    res = MultiViewRefiner(default_model, RefineConfig(loss="image")).refine(views)
    d = default_model.diameter
    for k in range(3):
        assert pose_change(res.poses[k], cams.world_to_camera[k] @ T_gt, d / 2, default_model.center) < 0.02 * d


def test_image_pick_ranks_the_candidates_by_image_cost_above_the_agreement_floor(default_model, photographed):
    """The nocs+image contest: a candidate at the truth with less agreement than a wrong one wins
    where its agreement clears ``start_agreement`` of the best, and not where it does not; at 1
    the agreement's pick stands. The record names the candidates, costs and both winners."""
    from mirefine.refine.config import ImageTermsConfig
    from mirefine.refine.image_refine import image_pick
    from mirefine.refine.start import StartCandidate

    K, cams, T_gt, rgb = photographed
    views = [View(None, None, K, cams.world_to_camera[k], name=k, rgb=rgb[k]) for k in range(3)]
    wrong = T_gt.copy()
    wrong[:3, 3] += 0.3 * default_model.diameter * np.array([1.0, 0.0, 0.0])
    cands = [StartCandidate("joint", wrong, 1.0), StartCandidate("view 0", T_gt, 0.6),
             StartCandidate("view 1", wrong, 0.9)]
    renderer = MitsubaRenderer(default_model, 128, 128, colors=True)
    picks = {}
    for a in (0.0, 0.5, 0.7, 1.0):
        record = {}
        pick = image_pick(views, cams.world_to_camera, renderer, default_model, 128, ImageTermsConfig(start_agreement=a),
                          record)
        picks[a] = pick(cands, 0)
        assert record["candidates"] == ["joint", "view 0", "view 1"] and record["agreement_winner"] == "joint"
        assert record["winner"] == cands[picks[a]].label
        assert record["costs"][1] < min(record["costs"][0], record["costs"][2])
    assert picks == {0.0: 1, 0.5: 1, 0.7: 0, 1.0: 0}


def test_start_prior_gradient_matches_finite_differences_and_vanishes_at_the_start(default_model):
    """The starts' prior (the model's projection against each agreeing start's): zero at a start
    that every view shares, its autograd gradient equal to central differences elsewhere, and a
    disagreeing start (0.3 diameters away) left out."""
    from mirefine.core.geometry import Cameras
    from mirefine.refine.image_refine import StartPrior

    m = default_model
    K = Intrinsics(300.0, 310.0, 64.0, 64.0, 128, 128)
    cams = ring_cameras(K, 3, distance=420.0, seed=2)
    rel = np.stack([w @ invert_rigid(cams.world_to_camera[0]) for w in cams.world_to_camera])
    crop_cams = Cameras(cams.intrinsics, rel)
    T0 = cams.world_to_camera[0] @ centred_pose(m)                    # model to the reference camera
    far = T0.copy()
    far[:3, 3] += [0.3 * m.diameter, 0, 0]
    prior = StartPrior.agreeing(T0, {0: T0, 1: T0, 2: far}, m, None, crop_cams, weight=2.0, scale=3.0)
    assert list(prior.views) == [0, 1]
    assert float(prior.cost(torch.as_tensor(T0))) == pytest.approx(0.0, abs=1e-12)
    rng = np.random.default_rng(0)
    T = torch.as_tensor(perturbed(T0, m, rng, angle=2.0, shift=3.0), dtype=torch.float64).requires_grad_(True)
    prior.cost(T).backward()
    eps = 1e-6
    for i, j in [(0, 3), (1, 3), (2, 3), (0, 1), (2, 0)]:
        up, down = T.detach().clone(), T.detach().clone()
        up[i, j] += eps
        down[i, j] -= eps
        fd = (float(prior.cost(up)) - float(prior.cost(down))) / (2 * eps)
        assert T.grad[i, j].item() == pytest.approx(fd, rel=1e-5, abs=1e-8)
    assert StartPrior.agreeing(T0, {2: far}, m, None, crop_cams, 1.0, 3.0) is None


def test_projected_spread_is_one_starts_standard_deviation_in_pixels():
    """Two poses of a flat set of points ``t`` apart sideways at depth ``z``: each projects
    ``f t / z`` px from the other, so one pose's standard deviation is ``f t / (z sqrt 2)``; equal
    poses have none, and fewer than two poses are refused."""
    from mirefine.refine.start_prior import projected_spread

    X = np.random.default_rng(0).uniform(-30, 30, (50, 3))
    X[:, 2] = 0.0
    A = np.eye(4)
    A[2, 3] = 500.0
    B = A.copy()
    B[0, 3] += 6.0
    W, K = np.eye(4)[None], np.array([[400.0, 400.0, 64.0, 64.0]])
    assert projected_spread(X, [A, B], W, K) == pytest.approx(400.0 * 6.0 / 500.0 / np.sqrt(2), rel=1e-12)
    assert projected_spread(X, [A, A, A], W, K) == pytest.approx(0.0, abs=1e-12)
    with pytest.raises(ValueError, match="at least 2 poses, got 1"):
        projected_spread(X, [A], W, K)


def test_the_prior_of_precise_starts_keeps_its_weight_and_of_scattered_ones_loses_it(default_model):
    """``precision``: starts that agree within 0.1 d but scatter by ``sigma`` > ``scale`` px give
    the prior ``(scale / sigma)^2`` of its weight; starts within ``scale`` keep it, as does a lone
    start (nothing to measure) and the prior without ``precision``. The record names the views,
    the spread and the weight."""
    from mirefine.core.geometry import Cameras
    from mirefine.refine.start_prior import StartPrior, projected_spread

    m = default_model
    K = Intrinsics(300.0, 310.0, 64.0, 64.0, 128, 128)
    cams = ring_cameras(K, 3, distance=420.0, seed=2)
    rel = np.stack([w @ invert_rigid(cams.world_to_camera[0]) for w in cams.world_to_camera])
    crop_cams = Cameras(cams.intrinsics, rel)
    T0 = cams.world_to_camera[0] @ centred_pose(m)
    near, off = T0.copy(), T0.copy()
    near[:3, 3] += [0.005 * m.diameter, 0, 0]
    off[:3, 3] += [0.08 * m.diameter, 0, 0]                           # agrees (< 0.1 d), imprecise
    tight = StartPrior.agreeing(T0, {0: T0, 1: near}, m, None, crop_cams, 1.0, 2.0, precision=True)
    assert tight.spread < 2.0 and tight.weight == 1.0
    loose = StartPrior.agreeing(T0, {0: T0, 1: off}, m, None, crop_cams, 1.0, 2.0, precision=True)
    assert loose.spread > 2.0 and loose.weight == pytest.approx((2.0 / loose.spread) ** 2, rel=1e-12)
    from mirefine.init.consensus import distance_points

    W, Kc = np.asarray(crop_cams.world_to_camera)[[0, 1]], crop_cams.intrinsics_array()[[0, 1]]
    assert loose.spread == pytest.approx(projected_spread(distance_points(m.vertices, 100), [T0, off], W, Kc))
    assert StartPrior.agreeing(T0, {0: T0, 1: off}, m, None, crop_cams, 1.0, 2.0).weight == 1.0
    lone = StartPrior.agreeing(T0, {0: off}, m, None, crop_cams, 1.0, 2.0, precision=True)
    assert lone.weight == 1.0 and lone.spread is None
    assert loose.record() == {"views": [0, 1], "spread_px": loose.spread, "weight": loose.weight}


def test_the_consensus_candidate_is_right_for_symmetric_starts_in_other_frames_with_view_0_wrong(default_model):
    """Right starts of a symmetric object (declared: 180 degrees about z) in different symmetric
    frames and a wrong view 0 (three diameters off in depth, as some real estimates are): the
    contest's first candidate, the consensus, is right. The mean of all starts (the earlier
    consensus, still ``consensus="mean"``'s first candidate) is not."""
    from mirefine.eval.metrics import add
    from mirefine.refine.config import ImageTermsConfig
    from mirefine.refine.image_refine import contest_candidates

    m = default_model
    flip = np.eye(4)
    flip[:3, :3] = np.diag([-1.0, -1.0, 1.0])
    flip[:3, 3] = 2 * np.array([m.center[0], m.center[1], 0.0])                # about the axis through the centre
    S = np.stack([np.eye(4), flip])
    rng = np.random.default_rng(11)
    gt = centred_pose(m)
    gt[:3, 3] += [0.0, 0.0, 800.0]
    starts = {k: perturbed(gt, m, rng, angle=2.0, shift=2.0) @ S[k % 2] for k in (1, 2, 3)}
    starts[0] = perturbed(gt, m, rng, angle=20.0, shift=3.0 * m.diameter)

    def error(P):
        return min(add((P @ s)[:3, :3], (P @ s)[:3, 3], gt[:3, :3], gt[:3, 3], m.vertices) for s in S) / m.diameter

    robust, cons = contest_candidates(starts, m, S, ImageTermsConfig(fusion="mean"))
    assert robust[0][0] == "consensus" and error(robust[0][1]) < 0.03
    assert set(cons.inliers) == {1, 2, 3} and cons.medoid != 0
    mean, _ = contest_candidates(starts, m, S, ImageTermsConfig(consensus="mean"))
    assert error(mean[0][1]) > 0.1


def test_a_right_start_of_a_small_object_on_rendered_photographs_stays_right(default_model):
    """The ape 1 m from LM-O-like cameras (about 60 px across): the image refinement from starts a
    degree and a millimetre off ends within 0.05 diameters in every view."""
    from mirefine.eval.metrics import add

    m = default_model
    K = Intrinsics(572.0, 573.0, 320.0, 240.0, 640, 480)
    cams = ring_cameras(K, 4, distance=1000.0, seed=6)
    T_gt = centred_pose(m)
    rgb = _photographs(m, K, cams, T_gt)
    rng = np.random.default_rng(3)
    truth = [cams.world_to_camera[k] @ T_gt for k in range(4)]
    views = [View(None, None, K, cams.world_to_camera[k], perturbed(truth[k], m, rng, angle=1.0, shift=1.0), name=k,
                  rgb=rgb[k]) for k in range(4)]
    res = MultiViewRefiner(m, RefineConfig(loss="image")).refine(views)
    for k in range(4):
        P = res.poses[k]
        assert add(P[:3, :3], P[:3, 3], truth[k][:3, :3], truth[k][:3, 3], m.vertices) < 0.05 * m.diameter


def test_a_view_without_a_start_takes_part_and_gets_the_groups_pose(default_model, photographed):
    K, cams, T_gt, rgb = photographed
    rng = np.random.default_rng(2)
    views = [View(None, None, K, cams.world_to_camera[k],
                  perturbed(cams.world_to_camera[k] @ T_gt, default_model, rng, angle=3.0, shift=4.0) if k < 2 else None,
                  name=k, rgb=rgb[k]) for k in range(3)]
    res = MultiViewRefiner(default_model, RefineConfig(loss="image")).refine(views)
    d = default_model.diameter
    assert [v.status for v in res.views] == ["used"] * 3 and res.consensus["hypotheses"] == 2
    assert pose_change(res.poses[2], cams.world_to_camera[2] @ T_gt, d / 2, default_model.center) < 0.03 * d


def test_noisy_starts_that_do_not_agree_within_a_tenth_are_averaged_by_the_loose_consensus(default_model):
    """Four right starts, each 12-16% of the diameter off along its own axis (depth-like errors, as a
    single-view estimator's): no two agree within 0.1 d, so the consensus is one of them; the loose
    consensus (0.25 d) averages three of them and lands nearer the truth. A lone agreeing start gives
    the descent no prior (``prior_support`` 2)."""
    from mirefine.core.geometry import Cameras
    from mirefine.eval.metrics import add
    from mirefine.refine.config import ImageTermsConfig
    from mirefine.refine.image_contest import contest_candidates
    from mirefine.refine.start_prior import StartPrior

    m = default_model
    gt = centred_pose(m)
    shifts = [[0.14, 0, 0], [-0.13, 0, 0], [0, 0.12, 0], [0, -0.16, 0]]
    starts = {}
    for k, s in enumerate(shifts):
        starts[k] = gt.copy()
        starts[k][:3, 3] += np.array(s) * m.diameter

    def error(P):
        return add(P[:3, :3], P[:3, 3], gt[:3, :3], gt[:3, 3], m.vertices) / m.diameter

    cands, cons = contest_candidates(starts, m, None, ImageTermsConfig(fusion="mean"))
    assert cons.support == 1 and [lab for lab, _ in cands] == ["consensus", "consensus loose"]
    assert error(cands[0][1]) > 0.1 and error(cands[1][1]) < 0.05
    only, _ = contest_candidates(starts, m, None, ImageTermsConfig(fusion="mean", contest_loose=0.0))
    assert [lab for lab, _ in only] == ["consensus"]
    K = Intrinsics(300.0, 310.0, 64.0, 64.0, 128, 128)
    crop_cams = Cameras((K,), np.eye(4)[None])
    T0 = gt.copy()
    T0[:3, 3] += [0.0, 0.0, 600.0]
    assert StartPrior.agreeing(T0, {0: T0}, m, None, crop_cams, 1.0, 3.0, support=2) is None
    assert StartPrior.agreeing(T0, {0: T0}, m, None, crop_cams, 1.0, 3.0, support=1) is not None


@pytest.mark.parametrize("judge", ["cost", "views"])
def test_the_judge_records_both_poses_costs_and_returns_the_start_where_it_refuses(default_model, photographed, judge):
    from mirefine.refine.config import ImageTermsConfig

    K, cams, T_gt, rgb = photographed
    rng = np.random.default_rng(5)
    views = [View(None, None, K, cams.world_to_camera[k],
                  perturbed(cams.world_to_camera[k] @ T_gt, default_model, rng, angle=4.0, shift=5.0), name=k,
                  rgb=rgb[k]) for k in range(3)]
    res = MultiViewRefiner(default_model, RefineConfig(loss="image", image=ImageTermsConfig(judge=judge))).refine(views)
    a = res.acceptance
    assert a["test"] == judge and len(a["views_start"]) == len(a["views_refined"]) == 3
    better = sum(r < s for r, s in zip(a["views_refined"], a["views_start"]))
    assert a["views_better"] == better
    want = a["cost_refined"] <= a["cost_start"] if judge == "cost" else 2 * better > 3
    assert a["accepted"] == want
    assert np.allclose(res.poses, res.start_poses) == (not a["accepted"])
    assert a["accepted"]                                 # from these starts the descent is better in every view
