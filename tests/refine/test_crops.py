"""mirefine.refine.crops: a group's views cropped around their masks, their predicted model
points, and the cameras relative to a reference view."""
import numpy as np
import pytest

from mirefine.refine.crops import crop_views
from mirefine.refine.types import views_from_arrays
from mirefine.synth.scenarios import CameraRig, Corruption, make_scenario


@pytest.fixture(scope="module")
def group(default_model):
    sc = make_scenario(default_model, CameraRig(views=3), Corruption.none(), seed=5)
    return sc, views_from_arrays(sc.pred_nocs, sc.pred_mask, sc.cameras)


def test_crops_hold_the_predicted_model_points(default_model, group):
    sc, views = group
    c = crop_views(views, default_model, 64, 0.25)
    assert c.points.shape == (3, 64, 64, 3) and c.mask.shape == (3, 64, 64) and len(c.crops) == 3
    inside = c.mask > 0
    assert inside.sum() > 300
    pts = c.points[inside].numpy()
    lo, hi = default_model.bbox_min - 1e-3, default_model.bbox_min + default_model.bbox_size + 1e-3
    assert np.all(pts >= lo) and np.all(pts <= hi)                 # de-normalized NOCS lie in the model's box
    assert np.all(c.points[~inside].numpy() == 0)
    assert all(k.size == (64, 64) for k in c.intrinsics)


def test_relative_cameras_put_the_reference_at_the_origin(default_model, group):
    sc, views = group
    c = crop_views(views, default_model, 32, 0.25)
    rel = c.relative_cameras(1)
    np.testing.assert_allclose(rel.world_to_camera[1], np.eye(4), atol=1e-12)
    xi = sc.cameras.world_to_camera[2] @ np.linalg.inv(sc.cameras.world_to_camera[1])
    np.testing.assert_allclose(rel.world_to_camera[2], xi, atol=1e-9)
    np.testing.assert_allclose(c.cameras().world_to_camera, sc.cameras.world_to_camera)


def test_a_symmetric_object_gets_its_variants_once(default_model, group):
    sc, views = group
    half_turn = np.diag([-1.0, -1.0, 1.0, 1.0])
    c = crop_views(views, default_model, 32, 0.25, symmetries=np.stack([np.eye(4), half_turn]))
    assert c.points.shape == (2, 3, 32, 32, 3)
    np.testing.assert_allclose(c.points[1, ..., :2].numpy(), -c.points[0, ..., :2].numpy(), atol=1e-5)
