"""mirefine.synth.scenarios: seeded cameras around an object, rendered truth, and predictions
corrupted as a network errs."""
import numpy as np
import pytest

from mirefine.core.geometry import project_points
from mirefine.synth.scenarios import (
    CameraRig,
    Corruption,
    corrupt,
    in_symmetric_frame,
    make_scenario,
)


def test_a_scenario_is_seeded_and_its_truth_is_exact(default_model):
    a = make_scenario(default_model, CameraRig(views=2), Corruption(), seed=11)
    b = make_scenario(default_model, CameraRig(views=2), Corruption(), seed=11)
    np.testing.assert_array_equal(a.pred_nocs, b.pred_nocs)
    np.testing.assert_array_equal(a.cameras.world_to_camera, b.cameras.world_to_camera)
    clean = make_scenario(default_model, CameraRig(views=2), Corruption.none(), seed=11)
    np.testing.assert_array_equal(clean.pred_mask, clean.gt_mask)
    np.testing.assert_allclose(clean.pred_nocs[clean.gt_mask], clean.gt_nocs[clean.gt_mask], atol=1e-6)
    # the box centre projects inside the image in every view (the object is fully in view)
    for i in range(2):
        uv = project_points(default_model.center[None], clean.gt_poses[i], clean.cameras.intrinsics[i])[0]
        assert 0 < uv[0] < 640 and 0 < uv[1] < 480


def test_corruption_adds_the_stated_errors(default_model):
    clean = make_scenario(default_model, CameraRig(views=1), Corruption.none(), seed=2)
    nocs, mask = clean.gt_nocs[0], clean.gt_mask[0]
    noisy, same_mask = corrupt(default_model, nocs, mask, Corruption(noise=2.0, smooth_noise=0.0, blobs=0, occlusion=0.0,
                                                                     mask_dilate=0, mask_erode=0), np.random.default_rng(0))
    np.testing.assert_array_equal(same_mask, mask)
    err = np.linalg.norm(default_model.from_nocs(noisy[mask]) - default_model.from_nocs(nocs[mask]), axis=1)
    assert np.median(err) == pytest.approx(2.0 * 1.54, rel=0.15)      # |N(0, 2 mm)^3|: median 1.54 sigma
    _, occluded = corrupt(default_model, nocs, mask, Corruption(noise=0.0, smooth_noise=0.0, blobs=0, occlusion=0.25,
                                                                mask_dilate=0, mask_erode=0), np.random.default_rng(1))
    assert occluded.sum() < mask.sum() and not (occluded & ~mask).any()


def test_a_wrong_view_shows_the_object_at_another_pose(default_model):
    sc = make_scenario(default_model, CameraRig(views=3), Corruption(wrong_views=1), seed=8)
    assert len(sc.wrong) == 1
    k = sc.wrong[0]
    overlap = (sc.pred_mask[k] & sc.gt_mask[k]).sum() / max((sc.pred_mask[k] | sc.gt_mask[k]).sum(), 1)
    assert overlap < 0.9


def test_a_symmetric_frame_maps_the_nocs_through_the_inverse_symmetry(default_model):
    sc = make_scenario(default_model, CameraRig(views=1), Corruption.none(), seed=3)
    nocs, mask = sc.gt_nocs[0], sc.gt_mask[0]
    S = np.eye(4)
    S[:3, :3] = np.diag([-1.0, -1.0, 1.0])
    S[:3, 3] = 2 * np.r_[default_model.center[:2], 0.0]                # a half turn about the box's vertical axis
    twin = in_symmetric_frame(default_model, nocs, mask, S)
    p, q = default_model.from_nocs(nocs[mask]), default_model.from_nocs(twin[mask])
    inside = np.all((q > default_model.bbox_min + 1e-3) & (q < default_model.bbox_min + default_model.bbox_size - 1e-3), 1)
    np.testing.assert_allclose((q @ S[:3, :3].T + S[:3, 3])[inside], p[inside], atol=1e-3)
