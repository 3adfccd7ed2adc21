"""mirefine.refine.gauss_newton: the closed-form Jacobians against central finite differences per
pose degree of freedom, the re-intersected hits against the renderer, recovery of the ground
truth, and its settings."""
import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from mirefine.core.errors import ConfigError
from mirefine.core.rotations import axis_angle_to_matrix_torch as axis_angle_matrix
from mirefine.eval.metrics import rotation_error_deg, translation_error
from mirefine.refine.config import RefineConfig
from mirefine.refine.gauss_newton import (
    hit_jacobians,
    hit_points,
    pixel_rays,
    pose_update,
)
from mirefine.refine.refiner import MultiViewRefiner
from mirefine.refine.types import views_from_arrays
from mirefine.render import MitsubaRenderer
from mirefine.synth.scenarios import CameraRig, Corruption, make_scenario
from tests.helpers import MILD, centred_pose, perturbed, ring_cameras


def test_axis_angle_matches_scipy_and_is_the_identity_at_zero():
    rng = np.random.default_rng(0)
    for w in rng.normal(size=(5, 3)) * [[1.0], [0.1], [1e-4], [1e-8], [2.0]]:
        R = axis_angle_matrix(torch.as_tensor(w)).numpy()
        assert np.allclose(R, Rotation.from_rotvec(w).as_matrix(), atol=1e-12)
    assert torch.equal(axis_angle_matrix(torch.zeros(3, dtype=torch.float64)), torch.eye(3, dtype=torch.float64))


@pytest.fixture(scope="module")
def hits(default_model):
    """Rays of two 96 px views with the triangles they hit at a posed start."""
    from mirefine.core.geometry import Intrinsics

    K = Intrinsics(231.0, 219.0, 47.3, 49.8, 96, 96)
    cams = ring_cameras(K, 2, distance=380.0, seed=4)
    T = centred_pose(default_model, Rotation.from_euler("xyz", [20, -35, 10], degrees=True).as_matrix())
    with torch.no_grad():
        out = MitsubaRenderer(default_model, 96, 96).render(torch.as_tensor(T), cams)
    view, yy, xx = torch.nonzero(out.prim >= 0, as_tuple=True)
    vertices = torch.as_tensor(np.array(default_model.vertices, dtype=np.float64))
    faces = torch.as_tensor(np.array(default_model.faces, dtype=np.int64))
    tri = vertices[faces[out.prim[view, yy, xx]]]
    rays = pixel_rays(cams)[view, yy, xx]
    w2c = torch.as_tensor(np.array(cams.world_to_camera, dtype=np.float64))
    return T, w2c, rays, view, tri, out.points(default_model)[view, yy, xx].double()


def test_hits_recomputed_in_torch_are_the_rendered_points(default_model, hits):
    """The renderer's hit triangle per pixel (``RenderOutput.prim``), intersected again with the
    pixel's ray in float64, gives the rendered surface point (float32 render: 1e-3 of the size)."""
    T, w2c, rays, view, tri, rendered = hits
    X = hit_points(w2c @ torch.as_tensor(T), rays, view, tri)
    assert len(X) > 1000
    assert (X - rendered).norm(dim=1).max() < 1e-3 * default_model.diameter


@pytest.mark.parametrize("dof", range(6))
def test_closed_form_jacobian_matches_central_differences(default_model, hits, dof):
    """Per degree of freedom of the update (3 rotation about the box centre, 3 translation in
    diameters) the closed form agrees with central differences of the re-intersection (h = 1e-6)
    to 1e-5 relative to the largest derivative (rays that graze their triangle left out: the
    projection through the plane is singular there)."""
    T, w2c, rays, view, tri, _ = hits
    centre = T[:3, :3] @ default_model.center + T[:3, 3]
    D = default_model.diameter
    M = w2c @ torch.as_tensor(T)
    X0 = hit_points(M, rays, view, tri)
    J = hit_jacobians(T, M, rays, view, tri, X0, centre, D)[:, :, dof]

    def at(h):
        delta = torch.zeros(6, dtype=torch.float64)
        delta[dof] = h
        return hit_points(w2c @ pose_update(delta, T, centre, D), rays, view, tri)

    h = 1e-6
    fd = (at(h) - at(-h)) / (2 * h)
    u = torch.einsum("nji,nj->ni", M[view, :3, :3], rays)
    n = torch.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0], dim=1)
    facing = ((n * u).sum(1).abs() / (n.norm(dim=1) * u.norm(dim=1))) > 0.2
    assert facing.float().mean() > 0.7
    err = (J - fd)[facing].norm(dim=1).max() / fd[facing].norm(dim=1).max()
    assert err < 1e-5, f"dof {dof}: relative error {err:.2e}"


@pytest.mark.parametrize("views", [1, 4])
def test_gauss_newton_recovers_the_ground_truth_from_10deg_10mm(default_model, views):
    """As the Adam descent's test (tests/refine/test_refiner.py): within 1 degree and 1 mm (3 mm
    for one view, whose depth is weakly constrained), in a handful of iterations."""
    sc = make_scenario(default_model, CameraRig(views=views), MILD, seed=views)
    rng = np.random.default_rng(views)
    inits = [perturbed(sc.gt_poses[i], default_model, rng) for i in range(views)]
    res = MultiViewRefiner(default_model, RefineConfig(solver="gauss_newton")).refine(
        views_from_arrays(sc.pred_nocs, sc.pred_mask, sc.cameras, inits))
    assert res.ok and 0 < res.iterations <= 20
    for i in range(views):
        gt, est = sc.gt_poses[i], res.poses[i]
        assert rotation_error_deg(est[:3, :3], gt[:3, :3]) < 1.0
        assert translation_error(est[:3, 3], gt[:3, 3]) < (3.0 if views == 1 else 1.0)
    assert res.loss_history[-1] <= res.loss_history[0] * 1.5     # the median scale shrinks as it converges


def test_gauss_newton_is_as_accurate_as_adam_on_corrupted_predictions(default_model):
    """The paper's corrupted predictions (noise, distortion, blobs, occluders), 4 views, 3 seeds:
    the median ADD over the views within 1.25x Adam's, and at most 1% of the diameter."""
    from mirefine.eval.metrics import add

    errors = {"adam": [], "gauss_newton": []}
    for solver in errors:
        refiner = MultiViewRefiner(default_model, RefineConfig(solver=solver))
        for seed in range(3):
            sc = make_scenario(default_model, CameraRig(views=4), Corruption(), seed=seed)
            inits = [perturbed(sc.gt_poses[i], default_model, np.random.default_rng(seed)) for i in range(4)]
            res = refiner.refine(views_from_arrays(sc.pred_nocs, sc.pred_mask, sc.cameras, inits))
            errors[solver] += [add(P[:3, :3], P[:3, 3], G[:3, :3], G[:3, 3], default_model.vertices)
                               / default_model.diameter for P, G in zip(res.poses, sc.gt_poses)]
    adam, gn = np.median(errors["adam"]), np.median(errors["gauss_newton"])
    assert gn <= 1.25 * adam and gn < 0.01, f"median ADD: gauss_newton {gn:.4f}, adam {adam:.4f}"


@pytest.mark.parametrize("field, value, message", [
    ("solver", "newton", r"RefineConfig.solver must be one of \('adam', 'gauss_newton'\)"),
    ("lm_damping", 0.0, "lm_damping must be > 0"),
    ("gn_tolerance", float("nan"), "gn_tolerance must be > 0"),
    ("lm_max_rejects", -1, "lm_max_rejects must be an integer >= 0"),
    ("gn_accept", "always", r"gn_accept must be one of \('loss', 'coverage'\)"),
])
def test_bad_solver_settings_are_named(field, value, message):
    with pytest.raises(ConfigError, match=message):
        RefineConfig(**{field: value})


def test_gauss_newton_needs_the_ray_tracer():
    with pytest.raises(ConfigError, match="'gauss_newton' needs the mitsuba backend .* got backend 'softras'"):
        RefineConfig(solver="gauss_newton", backend="softras")
