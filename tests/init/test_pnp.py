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


def _exhaustive_search(nocs, mask, model, intr, seed=0):
    """The search before the coarse-to-fine one, written out: RANSAC at 3 px on all points, then
    one Levenberg-Marquardt on its inliers."""
    import cv2

    from mirefine.init.pnp import checked_correspondences

    uv, xyz = checked_correspondences(nocs, mask, model, intr)
    cv2.setRNGSeed(seed)
    _, rvec, tvec, inl = cv2.solvePnPRansac(xyz, uv, intr.matrix, None, iterationsCount=200, reprojectionError=3.0,
                                            confidence=0.999, flags=cv2.SOLVEPNP_EPNP)
    rvec, tvec = cv2.solvePnPRefineLM(xyz[inl[:, 0]], uv[inl[:, 0]], intr.matrix, None, rvec, tvec)
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = cv2.Rodrigues(rvec)[0], tvec.reshape(3)
    return T, len(inl)


def test_search_points_0_is_the_exhaustive_search(default_model):
    sc = make_scenario(default_model, CameraRig(views=2), Corruption(), seed=11)
    for i in range(2):
        args = (sc.pred_nocs[i], sc.pred_mask[i], default_model, sc.cameras.intrinsics[i])
        r = pnp_from_nocs(*args, PnPConfig(search_points=0))
        T, n_in = _exhaustive_search(*args)
        np.testing.assert_allclose(r.pose, T, rtol=0, atol=1e-9)
        assert r.inliers == n_in


def test_coarse_search_matches_the_exhaustive_one_with_outliers(default_model):
    """Noisy predictions with blobs and an occluder, with and without 40% of the pixels' NOCS
    replaced by noise, 10 seeded views each: the subsampled search recovers every pose (ADD within
    15% of the diameter; single-view depth is what scatters) and its median ADD is within 1.25x
    (+0.5 mm) of the exhaustive search's; its inliers are those within the threshold at the
    returned pose."""
    from mirefine.init.pnp import checked_correspondences

    rng = np.random.default_rng(2)
    d = default_model.diameter
    for frac in (0.0, 0.4):
        errors = {"coarse": [], "exhaustive": []}
        for seed in range(21, 31):
            sc = make_scenario(default_model, CameraRig(views=1), Corruption(noise=1.0, smooth_noise=0.0), seed=seed)
            nocs, mask, intr, gt = sc.pred_nocs[0].copy(), sc.pred_mask[0], sc.cameras.intrinsics[0], sc.gt_poses[0]
            rows, cols = np.nonzero(mask)
            bad = rng.random(len(rows)) < frac
            nocs[rows[bad], cols[bad]] = rng.uniform(0, 1, (bad.sum(), 3))
            coarse = pnp_from_nocs(nocs, mask, default_model, intr, PnPConfig(max_points=5000))   # all points
            full = pnp_from_nocs(nocs, mask, default_model, intr, PnPConfig(search_points=0, max_points=5000))
            assert coarse.ok and full.ok, (coarse.reason, full.reason)
            for name, r in (("coarse", coarse), ("exhaustive", full)):
                errors[name].append(add(r.pose[:3, :3], r.pose[:3, 3], gt[:3, :3], gt[:3, 3], default_model.vertices))
            assert errors["coarse"][-1] < 0.15 * d, f"outliers {frac}, seed {seed}: ADD {errors['coarse'][-1]:.1f} mm"
            uv, xyz = checked_correspondences(nocs, mask, default_model, intr)
            P = intr.matrix @ (xyz @ coarse.pose[:3, :3].T + coarse.pose[:3, 3]).T
            err = np.linalg.norm((P[:2] / P[2]).T - uv, axis=1)
            assert coarse.inliers == int((err < 3.0).sum())
            assert coarse.reprojection_rmse == pytest.approx(float(np.sqrt(np.mean(err[err < 3.0] ** 2))), rel=1e-6)
        med = {k: float(np.median(v)) for k, v in errors.items()}
        assert med["coarse"] <= 1.25 * med["exhaustive"] + 0.5, f"outliers {frac}: median ADD {med}"


@pytest.mark.parametrize("field, value, message", [
    ("search_error", 0.0, "PnPConfig.search_error must be a number of pixels > 0, got 0.0"),
    ("reprojection_error", float("nan"), "PnPConfig.reprojection_error must be a number of pixels > 0"),
    ("search_points", -1, "PnPConfig.search_points must be 0 or an integer >= 20, got -1"),
    ("search_points", 5, "PnPConfig.search_points must be 0 or an integer >= 20, got 5"),
    ("refine_rounds", 0, "PnPConfig.refine_rounds must be an integer >= 1, got 0"),
    ("iterations", 2.5, "PnPConfig.iterations must be an integer >= 1, got 2.5"),
    ("confidence", 1.0, r"PnPConfig.confidence must be in \(0, 1\), got 1.0"),
])
def test_pnp_config_names_the_bad_field(field, value, message):
    with pytest.raises(InputError, match=message):
        PnPConfig(**{field: value})
