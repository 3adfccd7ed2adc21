"""mirefine.refine.refiner: ground-truth recovery, reference selection, wrong views, skipped views,
diagnostics, bad views, the soft-rasterizer backend."""
from dataclasses import replace

import numpy as np
import pytest

from mirefine.core.errors import InputError
from mirefine.eval.metrics import add, rotation_error_deg, translation_error
from mirefine.refine.config import RefineConfig
from mirefine.refine.refiner import MultiViewRefiner
from mirefine.refine.types import View, views_from_arrays
from mirefine.synth.scenarios import CameraRig, Corruption, make_scenario
from tests.helpers import MILD, perturbed


@pytest.fixture(scope="module")
def refiner(default_model):
    return MultiViewRefiner(default_model)


@pytest.mark.parametrize("views, max_rot_deg, max_trans_mm", [(1, 1.0, 3.0), (2, 1.0, 1.0), (4, 1.0, 1.0)])
def test_recovers_the_ground_truth_from_a_10deg_10mm_perturbation(default_model, refiner, views, max_rot_deg,
                                                                  max_trans_mm):
    sc = make_scenario(default_model, CameraRig(views=views), MILD, seed=views)
    rng = np.random.default_rng(views)
    inits = [perturbed(sc.gt_poses[i], default_model, rng) for i in range(views)]
    res = refiner.refine(views_from_arrays(sc.pred_nocs, sc.pred_mask, sc.cameras, inits))
    assert res.ok and res.iterations > 0
    for i in range(views):
        gt, est = sc.gt_poses[i], res.poses[i]
        assert rotation_error_deg(est[:3, :3], gt[:3, :3]) < max_rot_deg
        assert translation_error(est[:3, 3], gt[:3, 3]) < max_trans_mm
        assert res.views[i].status == "used" and res.views[i].score > 0.8


def test_reference_selection_picks_the_good_frame(default_model, refiner):
    sc = make_scenario(default_model, CameraRig(views=4), MILD, seed=11)
    rng = np.random.default_rng(0)
    inits = [perturbed(sc.gt_poses[i], default_model, rng, angle=35.0, shift=30.0) for i in range(4)]
    inits[2] = perturbed(sc.gt_poses[2], default_model, rng, angle=1.0, shift=1.0)
    res = refiner.refine(views_from_arrays(sc.pred_nocs, sc.pred_mask, sc.cameras, inits))
    assert res.reference == 2
    scores = res.reference_choice.scores
    assert np.argmin(scores) == 2 and np.all(np.isfinite(scores))
    assert res.reference_choice.losses.shape == (4, 4)


def test_a_wholly_wrong_view_is_dropped_and_flagged(default_model, refiner):
    sc = make_scenario(default_model, CameraRig(views=4), Corruption(wrong_views=1), seed=103)
    res = refiner.refine(views_from_arrays(sc.pred_nocs, sc.pred_mask, sc.cameras))
    wrong = sc.wrong[0]
    assert res.views[wrong].status == "dropped_wrong" and res.views[wrong].flagged_at
    for i in range(4):
        if i != wrong:
            gt, est = sc.gt_poses[i], res.poses[i]
            assert add(est[:3, :3], est[:3, 3], gt[:3, :3], gt[:3, 3], default_model.vertices) < 0.1 * default_model.diameter


def test_gauss_newton_checks_the_views_also_when_it_settles_before_the_check_is_due(default_model):
    """Started at the truth (the wrong view from its own PnP), Gauss-Newton settles in a few steps,
    before its last wrong-view check (iteration 5) is due: that check runs at the settled pose all
    the same, so the wholly wrong view is dropped and flagged at both checks, as Adam's 50 steps
    always check it."""
    sc = make_scenario(default_model, CameraRig(views=4), Corruption(wrong_views=1), seed=103)
    wrong = sc.wrong[0]
    cfg = RefineConfig(solver="gauss_newton", joint_init=False)
    inits = [None if i == wrong else sc.gt_poses[i] for i in range(4)]
    res = MultiViewRefiner(default_model, cfg).refine(views_from_arrays(sc.pred_nocs, sc.pred_mask, sc.cameras, inits))
    assert res.ok and res.iterations < max(cfg.gn_wrong_view_checks)
    assert len(res.views[wrong].flagged_at) == 2
    assert res.views[wrong].status == "dropped_wrong" and res.views[wrong].flagged_at
    assert [v.status for i, v in enumerate(res.views) if i != wrong] == ["used"] * 3


def test_refinement_beats_pnp_on_corrupted_predictions(default_model, refiner):
    """Realistic corruption, 4 views, 6 seeded groups: refined ADD success >= PnP's, and high."""
    pnp_ok = ref_ok = total = 0
    for seed in range(6):
        sc = make_scenario(default_model, CameraRig(views=4), Corruption(), seed=200 + seed)
        res = refiner.refine(views_from_arrays(sc.pred_nocs, sc.pred_mask, sc.cameras))
        for i in range(4):
            gt = sc.gt_poses[i]
            ini = res.initial_poses[i]
            total += 1
            pnp_ok += ini is not None and add(ini[:3, :3], ini[:3, 3], gt[:3, :3], gt[:3, 3],
                                              default_model.vertices) < 0.1 * default_model.diameter
            ref_ok += add(res.poses[i][:3, :3], res.poses[i][:3, 3], gt[:3, :3], gt[:3, 3],
                          default_model.vertices) < 0.1 * default_model.diameter
    assert ref_ok > pnp_ok and ref_ok / total >= 0.8, (pnp_ok, ref_ok, total)


def test_views_without_prediction_or_pnp_are_skipped_not_fatal(default_model, refiner):
    sc = make_scenario(default_model, CameraRig(views=3), MILD, seed=7)
    views = views_from_arrays(sc.pred_nocs, sc.pred_mask, sc.cameras)
    empty = View(np.zeros_like(sc.pred_nocs[0]), np.zeros_like(sc.pred_mask[0]), sc.cameras.intrinsics[0],
                 sc.cameras.world_to_camera[0], name="empty")
    tiny_mask = np.zeros_like(sc.pred_mask[1])
    tiny_mask[200, 200:205] = True
    tiny = View(sc.pred_nocs[1], tiny_mask, sc.cameras.intrinsics[1], sc.cameras.world_to_camera[1], name="tiny")
    res = refiner.refine([empty, tiny, views[2]])
    assert [v.status for v in res.views] == ["no_prediction", "pnp_failed", "used"]
    assert res.ok and res.reference == 2 and res.poses.shape == (3, 4, 4)
    # the skipped views still get the group's pose, carried by their camera transform
    gt = sc.gt_poses[0]
    assert add(res.poses[0][:3, :3], res.poses[0][:3, 3], gt[:3, :3], gt[:3, 3], default_model.vertices) < 10


def test_no_usable_view_gives_a_failed_result(default_model, refiner):
    sc = make_scenario(default_model, CameraRig(views=1), MILD, seed=7)
    res = refiner.refine([View(np.zeros_like(sc.pred_nocs[0]), np.zeros_like(sc.pred_mask[0]),
                               sc.cameras.intrinsics[0], sc.cameras.world_to_camera[0])])
    assert not res.ok and res.views[0].status == "no_prediction" and res.poses is None


def test_diagnostics_and_timings(default_model, refiner):
    sc = make_scenario(default_model, CameraRig(views=2), MILD, seed=5)
    res = refiner.refine(views_from_arrays(sc.pred_nocs, sc.pred_mask, sc.cameras))
    assert len(res.loss_history) == res.iterations and all(np.isfinite(res.loss_history))
    assert set(res.timings) == {"init", "pnp", "joint_pnp", "reference", "refine", "total"}
    assert all(v.residual_median < 5.0 for v in res.views)
    assert res.loss_final <= res.loss_init * 1.5


def test_bad_views_are_named(default_model, refiner):
    sc = make_scenario(default_model, CameraRig(views=1), MILD, seed=1)
    with pytest.raises(InputError, match="at least one view"):
        refiner.refine([])
    v = View(sc.pred_nocs[0][:, :, :2], sc.pred_mask[0], sc.cameras.intrinsics[0], sc.cameras.world_to_camera[0], name=7)
    with pytest.raises(InputError, match="view 7: nocs must be"):
        refiner.refine([v])
    bad = sc.cameras.world_to_camera[0].copy()
    bad[:3, :3] *= 1.1
    v = View(sc.pred_nocs[0], sc.pred_mask[0], sc.cameras.intrinsics[0], bad, name=3)
    with pytest.raises(InputError, match="view 3 world_to_camera rotation is not orthonormal"):
        refiner.refine([v])


def test_softras_backend_refines_through_the_same_loop(default_model):
    sc = make_scenario(default_model, CameraRig(views=2), MILD, seed=2)
    rng = np.random.default_rng(2)
    inits = [perturbed(sc.gt_poses[i], default_model, rng, angle=5.0, shift=5.0) for i in range(2)]
    res = MultiViewRefiner(default_model, RefineConfig(backend="softras", iterations=40)).refine(views_from_arrays(sc.pred_nocs, sc.pred_mask, sc.cameras, inits))
    for i in range(2):
        gt, est = sc.gt_poses[i], res.poses[i]
        assert add(est[:3, :3], est[:3, 3], gt[:3, :3], gt[:3, 3], default_model.vertices) < 0.03 * default_model.diameter


def _photographed_scenario(default_model, seed):
    """A 3-view scenario with mildly corrupted predictions whose photographs are the object's
    coloured render at the truth on a textured background."""
    import dataclasses

    import torch

    from mirefine.render import MitsubaRenderer

    sc = make_scenario(default_model, CameraRig(views=3), MILD, seed=seed)
    k = sc.cameras.intrinsics[0]
    with torch.no_grad():
        out = MitsubaRenderer(default_model, k.width, k.height, colors=True).render(torch.eye(4, dtype=torch.float64),
                                                                                 sc.cameras)
    rng = np.random.default_rng(seed)
    back = rng.uniform(0.2, 0.7, (3, k.height, k.width, 3)) * np.array([0.4, 0.7, 1.0])
    rgb = (255 * np.where(out.mask.numpy()[..., None] > 0.5, out.color.numpy(), back)).astype(np.uint8)
    views = views_from_arrays(sc.pred_nocs, sc.pred_mask, sc.cameras)
    return sc, views, [dataclasses.replace(v, rgb=rgb[i]) for i, v in enumerate(views)]


def test_auto_is_nocs_without_photographs_and_nocs_plus_image_with_them(default_model, refiner):
    """``auto`` refines views without photographs exactly as ``nocs`` does; with every view's
    photograph it adds the image terms (recorded in the result) and still recovers the pose."""
    sc, plain, photographed = _photographed_scenario(default_model, 5)
    nocs = refiner.refine(plain)
    auto = MultiViewRefiner(default_model, RefineConfig(loss="auto"))
    same = auto.refine(plain)
    assert nocs.loss == same.loss == "nocs"
    assert np.allclose(same.poses, nocs.poses, atol=1e-3)
    both = auto.refine(photographed)
    assert both.loss == "nocs+image" and nocs.contest is None
    assert both.contest["winner"] in both.contest["candidates"]
    assert both.contest["agreement_winner"] in both.contest["candidates"]
    assert len(both.contest["costs"]) == len(both.contest["agreements"]) == len(both.contest["candidates"])
    for i in range(3):
        gt = sc.gt_poses[i]
        assert rotation_error_deg(both.poses[i][:3, :3], gt[:3, :3]) < 1.0
        assert translation_error(both.poses[i][:3, 3], gt[:3, 3]) < 1.5


def test_nocs_plus_image_with_gauss_newton_recovers_the_pose_and_says_which_solver_ran(default_model):
    """``nocs+image`` with Levenberg-Marquardt (the image terms' normal equations added to the NOCS
    ones) from 10 deg / 10 mm starts: as accurate as the Adam test above, in far fewer renders,
    and the result names the solver."""
    sc, _, photographed = _photographed_scenario(default_model, 5)
    rng = np.random.default_rng(5)
    starts = [replace(v, init_pose=perturbed(sc.gt_poses[i], default_model, rng)) for i, v in enumerate(photographed)]
    res = MultiViewRefiner(default_model, RefineConfig(loss="nocs+image", solver="gauss_newton")).refine(starts)
    assert res.loss == "nocs+image" and res.solver == "gauss_newton" and res.iterations <= 20
    for i in range(3):
        gt = sc.gt_poses[i]
        assert rotation_error_deg(res.poses[i][:3, :3], gt[:3, :3]) < 1.0
        assert translation_error(res.poses[i][:3, 3], gt[:3, 3]) < 1.5
    adam = MultiViewRefiner(default_model, RefineConfig(loss="nocs+image")).refine(starts)
    assert adam.solver == "adam"


def test_nocs_plus_image_needs_every_photograph(default_model):
    import dataclasses

    sc, plain, photographed = _photographed_scenario(default_model, 6)
    views = [photographed[0], dataclasses.replace(photographed[1], rgb=None), photographed[2]]
    with pytest.raises(InputError, match=r"views \[1\] have no photograph \(View.rgb\).*loss='auto'"):
        MultiViewRefiner(default_model, RefineConfig(loss="nocs+image")).refine(views)


def _shifted_photographs(default_model, seed, shift):
    """The 3-view scenario of :func:`_photographed_scenario` whose photographs show the object moved
    by ``shift`` (model units, model frame) from where its predictions put it: a network biased
    alike in every view. Returns the scenario, the photographed views starting at the photographs'
    pose, and that pose per view."""
    import dataclasses

    import torch

    from mirefine.render import MitsubaRenderer

    sc = make_scenario(default_model, CameraRig(views=3), MILD, seed=seed)
    k = sc.cameras.intrinsics[0]
    moved = np.eye(4)
    moved[:3, 3] = shift
    with torch.no_grad():
        out = MitsubaRenderer(default_model, k.width, k.height, colors=True).render(torch.as_tensor(moved), sc.cameras)
    back = np.random.default_rng(seed).uniform(0.2, 0.7, (3, k.height, k.width, 3)) * np.array([0.4, 0.7, 1.0])
    rgb = (255 * np.where(out.mask.numpy()[..., None] > 0.5, out.color.numpy(), back)).astype(np.uint8)
    truth = [sc.gt_poses[i] @ moved for i in range(3)]
    views = views_from_arrays(sc.pred_nocs, sc.pred_mask, sc.cameras, truth)
    return sc, [dataclasses.replace(v, rgb=rgb[i]) for i, v in enumerate(views)], truth


def test_nocs_plus_image_returns_the_start_where_the_photographs_favour_it(default_model):
    """ImageTermsConfig.accept: started at the photographs' pose, predictions biased by 3% of the
    diameter pull the descent off it; the image cost at the refined pose is then higher than at the
    start, so the start is returned (recorded in ``acceptance``). Without the test the refined pose
    moves towards the predictions' pose."""
    from mirefine.refine.config import ImageTermsConfig

    shift = np.array([0.03, 0.0, 0.0]) * default_model.diameter
    sc, views, truth = _shifted_photographs(default_model, 7, shift)
    judged = MultiViewRefiner(default_model, RefineConfig(loss="nocs+image", image=ImageTermsConfig(accept=True))
                              ).refine(views)
    free = MultiViewRefiner(default_model, RefineConfig(loss="nocs+image", keep_better=False)).refine(views)
    assert np.allclose(judged.start_poses, free.start_poses)
    start_err = translation_error(judged.start_poses[0][:3, 3], truth[0][:3, 3])
    assert start_err < 0.5                                                # the views' given starts
    assert free.acceptance is None
    moved = translation_error(free.poses[0][:3, 3], truth[0][:3, 3])
    assert moved > start_err + 0.5 * np.linalg.norm(shift)                # the bias pulled the free descent off
    acc = judged.acceptance
    assert acc["accepted"] is False and acc["cost_refined"] > acc["cost_start"]
    assert judged.kept_initial and np.allclose(judged.poses, judged.start_poses)


def test_nocs_plus_image_accepts_a_descent_that_fits_the_photographs(default_model, refiner):
    """Predictions and photographs agree (no bias): from the 10 deg / 10 mm starts the refined pose
    fits the photographs better than the start, so the acceptance test keeps it."""
    sc, plain, photographed = _photographed_scenario(default_model, 5)
    rng = np.random.default_rng(5)
    starts = [replace(v, init_pose=perturbed(sc.gt_poses[i], default_model, rng))
              for i, v in enumerate(photographed)]
    from mirefine.refine.config import ImageTermsConfig

    res = MultiViewRefiner(default_model, RefineConfig(loss="nocs+image", image=ImageTermsConfig(accept=True))
                           ).refine(starts)
    acc = res.acceptance
    assert acc["accepted"] is True and acc["cost_refined"] < acc["cost_start"]
    for i in range(3):
        assert translation_error(res.poses[i][:3, 3], sc.gt_poses[i][:3, 3]) < 1.5


def test_nocs_plus_image_photographs_overrule_the_safeguard(default_model):
    """ImageTermsConfig.overrule (the default): the predictions are biased by 3% of the diameter against the
    photographs and the views start where the predictions agree best. The descent moves towards the
    photographs, so the safeguard (the NOCS agreement) returns the start; with ``overrule`` the
    photographs judge instead, find the refined pose better and keep it (recorded in
    ``acceptance``)."""
    from mirefine.refine.config import ImageTermsConfig

    shift = np.array([0.03, 0.0, 0.0]) * default_model.diameter
    sc, views, truth = _shifted_photographs(default_model, 7, shift)
    views = [replace(v, init_pose=sc.gt_poses[i]) for i, v in enumerate(views)]     # the predictions' pose
    guarded = MultiViewRefiner(default_model, RefineConfig(loss="nocs+image", image_weight=3.0,
                                                           image=ImageTermsConfig(overrule=False))).refine(views)
    overruled = MultiViewRefiner(default_model, RefineConfig(loss="nocs+image", image_weight=3.0)).refine(views)
    assert guarded.kept_initial and guarded.acceptance is None         # the safeguard vetoed the move
    assert np.allclose(guarded.poses, guarded.start_poses)
    acc = overruled.acceptance
    assert acc["test"] == "overrule" and acc["accepted"] is True and acc["cost_refined"] < acc["cost_start"]
    assert not overruled.kept_initial
    start_err = translation_error(overruled.start_poses[0][:3, 3], truth[0][:3, 3])
    assert translation_error(overruled.poses[0][:3, 3], truth[0][:3, 3]) < start_err - 0.2 * np.linalg.norm(shift)
