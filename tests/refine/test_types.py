"""mirefine.refine.types: the refiner's views from arrays, and their checks naming the view."""
import numpy as np
import pytest

from mirefine.core.errors import InputError
from mirefine.refine.types import View, views_from_arrays
from mirefine.synth.scenarios import CameraRig, Corruption, make_scenario


@pytest.fixture(scope="module")
def scenario(default_model):
    return make_scenario(default_model, CameraRig(views=3), Corruption.none(), seed=4)


def test_views_from_arrays_keeps_every_array_and_names_the_views(scenario):
    inits = [None, scenario.gt_poses[1], None]
    views = views_from_arrays(scenario.pred_nocs, scenario.pred_mask, scenario.cameras, inits, names=[7, 8, 9])
    assert [v.name for v in views] == [7, 8, 9] and views[1].init_pose is inits[1] and views[0].init_pose is None
    np.testing.assert_array_equal(views[2].world_to_camera, scenario.cameras.world_to_camera[2])
    assert views[0].intrinsics == scenario.cameras.intrinsics[0]
    for i, v in enumerate(views):
        v.check(i)
    with pytest.raises(InputError, match="3 cameras need 3 NOCS maps and masks, got 2 and 3"):
        views_from_arrays(scenario.pred_nocs[:2], scenario.pred_mask, scenario.cameras)


def test_a_view_that_does_not_fit_is_named(scenario):
    k = scenario.cameras.intrinsics[0]
    w2c = scenario.cameras.world_to_camera[0]
    with pytest.raises(InputError, match="view 5: nocs must be"):
        View(scenario.pred_nocs[0][..., :2], scenario.pred_mask[0], k, w2c, name=5).check(0)
    with pytest.raises(InputError, match="view 2: maps are 320x480 but its intrinsics are for 640x480"):
        View(scenario.pred_nocs[0][:, :320], scenario.pred_mask[0][:, :320], k, w2c).check(2)
