"""mirefine.init.pnp: dense PnP recovers the pose from clean NOCS, is seeded, and reports failures
instead of raising."""
import numpy as np
import pytest

from mirefine.core.errors import InputError
from mirefine.eval.metrics import add, rotation_error_deg
from mirefine.init.pnp import PnPConfig, pnp_from_nocs
from mirefine.synth.scenarios import CameraRig, Corruption, make_scenario


@pytest.fixture(scope="module")
def clean(default_model):
    return make_scenario(default_model, CameraRig(views=3), Corruption.none(), seed=4)


def test_pnp_recovers_the_pose_from_clean_nocs(default_model, clean):
    for i in range(3):
        r = pnp_from_nocs(clean.pred_nocs[i], clean.pred_mask[i], default_model, clean.cameras.intrinsics[i])
        gt = clean.gt_poses[i]
        assert r.ok, r.reason
        err = add(r.pose[:3, :3], r.pose[:3, 3], gt[:3, :3], gt[:3, 3], default_model.vertices)
        assert err < 1.0, f"view {i}: ADD {err:.3f} mm"
        assert rotation_error_deg(r.pose[:3, :3], gt[:3, :3]) < 0.5
        assert r.reprojection_rmse < 1.0 and r.inliers > 0.9 * r.points


def test_pnp_is_seeded(default_model):
    sc = make_scenario(default_model, CameraRig(views=1), Corruption(), seed=8)
    a = pnp_from_nocs(sc.pred_nocs[0], sc.pred_mask[0], default_model, sc.cameras.intrinsics[0], PnPConfig(seed=3))
    b = pnp_from_nocs(sc.pred_nocs[0], sc.pred_mask[0], default_model, sc.cameras.intrinsics[0], PnPConfig(seed=3))
    np.testing.assert_array_equal(a.pose, b.pose)


def test_pnp_failures_are_reported_not_raised(default_model, clean):
    intr = clean.cameras.intrinsics[0]
    few = np.zeros_like(clean.pred_mask[0])
    few[100, 100:105] = True
    r = pnp_from_nocs(clean.pred_nocs[0], few, default_model, intr)
    assert not r.ok and r.reason.startswith("too few points (5 < 20)")
    rng = np.random.default_rng(0)
    noise = rng.uniform(0, 1, size=clean.pred_nocs[0].shape).astype(np.float32)     # no consensus
    r = pnp_from_nocs(noise, clean.pred_mask[0], default_model, intr, PnPConfig(reprojection_error=0.5, min_inliers=50))
    assert not r.ok and "no consensus" in r.reason


def test_pnp_checks_shapes(default_model, clean):
    with pytest.raises(InputError, match="nocs must have shape"):
        pnp_from_nocs(clean.pred_nocs[0][..., :2], clean.pred_mask[0], default_model, clean.cameras.intrinsics[0])
    with pytest.raises(InputError, match="intrinsics are for 640x480"):
        pnp_from_nocs(clean.pred_nocs[0][:100], clean.pred_mask[0][:100], default_model, clean.cameras.intrinsics[0])
