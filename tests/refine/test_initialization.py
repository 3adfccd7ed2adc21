"""mirefine.refine.initialization: each view's re-crop at the joint pose joins the joint PnP."""
from dataclasses import replace

from mirefine.eval.metrics import add
from mirefine.refine.config import RefineConfig
from mirefine.refine.refiner import MultiViewRefiner
from mirefine.refine.types import views_from_arrays
from mirefine.synth.scenarios import CameraRig, Corruption, make_scenario


def test_refiner_recrops_each_view_where_the_joint_pose_puts_the_object(default_model):
    """A view whose only prediction is wholly wrong: with a re-crop (here an ideal network on the
    crop: the true maps), the refiner asks every view for a prediction at the joint pose, which is
    right from the other three views, and the wrong view counts with its re-crop; without
    ``recrop`` nothing is asked and that view keeps its wrong maps."""
    sc = make_scenario(default_model, CameraRig(views=4), Corruption(wrong_views=1), seed=103)
    wrong = sc.wrong[0]
    asked = []

    def recrop_for(i):
        def recrop(model_to_camera):
            asked.append((i, model_to_camera))
            return sc.gt_nocs[i], sc.gt_mask[i]
        return recrop

    views = [replace(v, recrop=recrop_for(i)) for i, v in enumerate(views_from_arrays(sc.pred_nocs, sc.pred_mask, sc.cameras))]
    res = MultiViewRefiner(default_model, RefineConfig(iterations=5)).refine(views)
    assert sorted(i for i, _ in asked) == [0, 1, 2, 3]
    for i, P in asked:                     # asked at the first joint pose: right from the three good views
        gt = sc.gt_poses[i]
        assert add(P[:3, :3], P[:3, 3], gt[:3, :3], gt[:3, 3], default_model.vertices) < 0.1 * default_model.diameter
    assert res.ok and res.views[wrong].candidate == 1 and res.views[wrong].status == "used"
    assert res.joint.choice[wrong] == 1 and res.joint.inlier_fraction[wrong] > 0.5
    asked.clear()
    off = MultiViewRefiner(default_model, RefineConfig(iterations=5, recrop=False)).refine(views)
    assert not asked and off.views[wrong].candidate == 0
