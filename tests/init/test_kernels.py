"""mirefine.init.kernels: the C kernels against their numpy twins on random groups (points behind a
camera included), the joint PnP giving the same poses, runners-up and choices with and without
them, and the extension built where CI runs."""
import os

import numpy as np
import pytest

from mirefine.core.geometry import look_at
from mirefine.init import kernels
from mirefine.init.pose_lm import residuals_and_jacobian

needs_c = pytest.mark.skipif(not kernels.COMPILED, reason="the C extension was not built (no compiler at install: "
                                                        "the numpy twins run)")


def test_the_c_extension_is_built_where_ci_runs():
    """The bootstrap installs a compiler where it can; under CI a missing extension is a failure,
    not a skip (elsewhere the package runs the numpy twins and says so here)."""
    if os.environ.get("CI") != "true" and not kernels.COMPILED:
        pytest.skip("the C extension was not built here; the numpy twins run")
    assert kernels.COMPILED, "mirefine.init._ckernels was not built (setup.py's optional extension)"


def _random_group(rng, subviews=5, points=300):
    K = np.stack([np.array([[500.0 + 10 * s, 0, 320], [0, 510.0, 240], [0, 0, 1]]) for s in range(subviews)])
    w2c = np.stack([look_at(rng.normal(0, 300, 3) + [0, -700, 100], [0, 0, 0], up=(0, 0, 1)) for _ in range(subviews)])
    xyz = rng.uniform(-60, 60, (points, 3))
    view = rng.integers(0, subviews, points)
    uv = rng.uniform(0, 640, (points, 2))
    poses = np.tile(np.eye(4), (7, 1, 1))
    poses[:, :3, 3] = rng.normal(0, 20, (7, 3))
    poses[-1, :3, 3] = [0, -900.0, 0]                   # far behind some cameras: inf errors there
    return xyz, uv, view, K, w2c, poses


@needs_c
def test_reprojection_errors_and_scores_match_numpy():
    xyz, uv, view, K, w2c, poses = _random_group(np.random.default_rng(0))
    fast = kernels.reprojection_errors(xyz, uv, view, K, w2c, poses)
    slow = kernels.reprojection_errors_numpy(xyz, uv, view, K, w2c, poses)
    assert np.isinf(slow).any() and np.array_equal(np.isinf(fast), np.isinf(slow))
    finite = np.isfinite(slow)
    np.testing.assert_allclose(fast[finite], slow[finite], rtol=1e-12, atol=1e-9)
    for thr in (8.0, 200.0):
        (c_fast, i_fast), (c_slow, i_slow) = (kernels.subview_scores(xyz, uv, view, K, w2c, poses, thr),
                                              kernels.subview_scores_numpy(xyz, uv, view, K, w2c, poses, thr))
        np.testing.assert_allclose(c_fast, c_slow, rtol=1e-12, atol=1e-9)
        np.testing.assert_array_equal(i_fast, i_slow)
        assert i_slow.sum() > 0


@needs_c
def test_the_normal_equations_match_the_numpy_jacobian():
    from mirefine.init.correspondence_group import CorrespondenceGroup

    rng = np.random.default_rng(1)
    xyz, uv, view, K, w2c, poses = _random_group(rng)
    weight = rng.uniform(0.2, 1.0, len(xyz))
    pose, centre = poses[2], np.array([3.0, -4.0, 5.0])
    cost, A, b = kernels.lm_system(xyz, uv, view, K, w2c, pose, centre, weight)
    g = CorrespondenceGroup(xyz, uv, view, K, w2c, np.zeros(len(K), dtype=int))
    r, J = residuals_and_jacobian(g, pose, centre, weight)
    assert cost == pytest.approx(float(r @ r), rel=1e-12)
    np.testing.assert_allclose(A, J.T @ J, rtol=1e-10, atol=1e-9 * np.abs(A).max())
    np.testing.assert_allclose(b, J.T @ r, rtol=1e-10, atol=1e-9 * np.abs(b).max())
    np.testing.assert_allclose(A, A.T, rtol=0, atol=0)


def test_the_numpy_twins_run_where_the_extension_is_off(tmp_path):
    """``MIREFINE_COMPILED=0`` (as a machine without a compiler) runs the numpy twins, and they give
    the C kernels' results; bad sub-view indices are refused, not read out of bounds."""
    import subprocess
    import sys

    xyz, uv, view, K, w2c, poses = _random_group(np.random.default_rng(2))
    np.savez(tmp_path / "g.npz", xyz=xyz, uv=uv, view=view, K=K, w2c=w2c, poses=poses)
    code = ("import sys, numpy as np; from mirefine.init import kernels; g = np.load(sys.argv[1]); "
            "e = kernels.reprojection_errors(g['xyz'], g['uv'], g['view'], g['K'], g['w2c'], g['poses']); "
            "c = kernels.lm_system(g['xyz'], g['uv'], g['view'], g['K'], g['w2c'], g['poses'][0], np.zeros(3), "
            "np.ones(len(g['xyz']))); np.savez(sys.argv[2], e=e, A=c[1], b=c[2], cost=c[0]); print(kernels.COMPILED)")
    res = subprocess.run([sys.executable, "-c", code, str(tmp_path / "g.npz"), str(tmp_path / "out.npz")],
                         env={**os.environ, "MIREFINE_COMPILED": "0"}, capture_output=True, text=True)
    assert res.returncode == 0, res.stderr
    assert res.stdout.strip() == "False"                                     # the numpy twins ran
    out = np.load(tmp_path / "out.npz")
    e = kernels.reprojection_errors(xyz, uv, view, K, w2c, poses)
    np.testing.assert_array_equal(np.isinf(out["e"]), np.isinf(e))
    np.testing.assert_allclose(out["e"][np.isfinite(e)], e[np.isfinite(e)], rtol=1e-12, atol=1e-9)
    cost, A, b = kernels.lm_system(xyz, uv, view, K, w2c, poses[0], np.zeros(3), np.ones(len(xyz)))
    assert float(out["cost"]) == pytest.approx(cost, rel=1e-12)
    np.testing.assert_allclose(out["A"], A, rtol=1e-10, atol=1e-9 * np.abs(A).max())
    if kernels.COMPILED:
        with pytest.raises(ValueError, match=r"sub-view indices must lie in \[0, 5\)"):
            kernels.reprojection_errors(xyz, uv, np.where(view == 0, 5, view), K, w2c, poses)


@needs_c
def test_the_joint_pnp_is_the_same_with_and_without_the_kernels(monkeypatch, default_model):
    """One synthetic 4-view group with heavily corrupted predictions: the winner, its choices and
    the runners-up agree within 1e-6 (mm and rotation entries)."""
    from mirefine.init.multiview_pnp import multiview_pnp
    from mirefine.synth.scenarios import CameraRig, make_scenario
    from tests.helpers import HEAVY

    sc = make_scenario(default_model, CameraRig(views=4), HEAVY, seed=5)
    args = (sc.pred_nocs, sc.pred_mask, sc.cameras.intrinsics, sc.cameras.world_to_camera, default_model)
    fast = multiview_pnp(*args)
    monkeypatch.setattr(kernels, "COMPILED", False)
    slow = multiview_pnp(*args)
    assert fast.ok and slow.ok and fast.choice == slow.choice
    np.testing.assert_allclose(fast.pose, slow.pose, atol=1e-6)
    assert len(fast.alternatives) == len(slow.alternatives)
    for a, b in zip(fast.alternatives, slow.alternatives):
        np.testing.assert_allclose(a.pose, b.pose, atol=1e-6)
