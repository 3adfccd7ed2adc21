"""mirefine.render.renderer: conventions, agreement with a brute-force ray caster, finite-difference
gradients, kernel re-use and bad input."""
import cv2
import numpy as np
import pytest
import torch

from mirefine.core.errors import InputError
from mirefine.core.geometry import Cameras, Intrinsics, rigid
from mirefine.core.rotations import random_rotation
from mirefine.render import MitsubaRenderer
from tests.helpers import centred_pose, ring_cameras
from tests.reference import interior, ray_cast


@pytest.fixture(scope="module")
def renderer_small(default_model):
    return MitsubaRenderer(default_model, 96, 72)


def _perturbed_pose(T0, centre, xi):
    """Rotate by axis-angle xi[:3] about ``centre`` (world) and translate by xi[3:]."""
    R = _axis_angle(xi[:3])
    T = torch.eye(4, dtype=torch.float64)
    T[:3, :3] = R @ T0[:3, :3]
    T[:3, 3] = R @ (T0[:3, 3] - centre) + centre + xi[3:]
    return T


# --------------------------------------------------------------------------- gradients
def _axis_angle(w):
    theta = torch.sqrt((w * w).sum() + 1e-30)
    k = w / theta
    Kx = torch.zeros(3, 3, dtype=w.dtype)
    Kx[0, 1], Kx[0, 2], Kx[1, 0], Kx[1, 2], Kx[2, 0], Kx[2, 1] = -k[2], k[1], k[2], -k[0], -k[1], k[0]
    return torch.eye(3, dtype=w.dtype) + torch.sin(theta) * Kx + (1 - torch.cos(theta)) * Kx @ Kx


def test_pixel_centres_project_back_with_opencv(default_model, renderer_small, rng):
    """The model point rendered at each pixel centre lands on that centre under cv2.projectPoints
    (fx != fy, off-centre principal points, non-square images, several views)."""
    intr = (Intrinsics(151.0, 171.5, 30.7, 44.1, 96, 72), Intrinsics(190.2, 160.9, 55.3, 30.2, 96, 72),
            Intrinsics(140.0, 141.0, 48.0, 36.0, 96, 72))
    cams = ring_cameras(intr, 3, distance=300.0)
    pose = centred_pose(default_model, random_rotation(rng))
    out = renderer_small.render(torch.as_tensor(pose), cams)
    points = out.points(default_model).numpy()
    checked = 0
    for v in range(len(cams)):
        mask = out.mask[v].numpy() > 0.5
        assert mask.sum() > 200
        rows, cols = np.nonzero(mask)
        m2c = cams.world_to_camera[v] @ pose
        uv, _ = cv2.projectPoints(points[v][mask].astype(np.float64), cv2.Rodrigues(m2c[:3, :3])[0],
                                  m2c[:3, 3], cams.intrinsics[v].matrix, None)
        err = np.abs(uv[:, 0] - np.stack([cols, rows], -1))
        assert err.max() < 0.01, f"view {v}: max reprojection error {err.max():.4f} px"
        # depth is the camera-frame z of that point
        z = (points[v][mask] @ m2c[:3, :3].T + m2c[:3, 3])[:, 2]
        np.testing.assert_allclose(out.depth[v].numpy()[mask], z, rtol=1e-5)
        checked += len(rows)
    assert checked > 1000


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_matches_brute_force_ray_cast(default_model, seed):
    """Mask IoU > 0.99 and interior NOCS error < 1e-3 against a float64 numpy ray caster."""
    rng = np.random.default_rng(seed)
    intr = Intrinsics(231.0, 219.0, 61.3, 49.8, 128, 96)
    cams = ring_cameras(intr, 2, distance=rng.uniform(280, 420), seed=seed)
    renderer = MitsubaRenderer(default_model, 128, 96)
    pose = centred_pose(default_model, random_rotation(rng))
    out = renderer.render(pose, cams)
    for v in range(2):
        ref_mask, ref_nocs, ref_depth = ray_cast(default_model, pose, cams, v)
        mask = out.mask[v].numpy() > 0.5
        iou = (mask & ref_mask).sum() / (mask | ref_mask).sum()
        assert iou > 0.99, f"view {v}: IoU {iou:.4f}"
        inner = interior(mask) & interior(ref_mask)
        assert inner.sum() > 300
        nocs_err = np.abs(out.nocs[v].numpy()[inner] - ref_nocs[inner]).max()
        assert nocs_err < 1e-3, f"view {v}: NOCS error {nocs_err:.2e}"
        np.testing.assert_allclose(out.depth[v].numpy()[inner], ref_depth[inner], rtol=1e-4)
        assert np.all(out.nocs[v].numpy()[~mask] == 0) and np.all(out.depth[v].numpy()[~mask] == 0)


def test_batch_equals_views_rendered_alone(default_model, renderer_small):
    intr = (Intrinsics(151.0, 171.5, 30.7, 44.1, 96, 72), Intrinsics(190.2, 160.9, 55.3, 30.2, 96, 72))
    cams = ring_cameras(intr, 2, seed=5)
    pose = centred_pose(default_model)
    both = renderer_small.render(pose, cams)
    for v in range(2):
        one = renderer_small.render(pose, Cameras((intr[v],), cams.world_to_camera[v:v + 1]))
        torch.testing.assert_close(both.nocs[v], one.nocs[0], rtol=0, atol=1e-6)
        torch.testing.assert_close(both.mask[v], one.mask[0], rtol=0, atol=0)


def test_gradients_match_central_finite_differences(default_model):
    """d(loss)/d(pose) for each of the 6 degrees of freedom, AD vs central differences, on pixels
    whose mask is the same at -h, 0 and +h. Pixels on self-occlusion edges inside the mask (the
    visible surface jumps from one part of the object to another: NOCS and depth are
    discontinuous there, like the mask at the outline) are excluded too: there the second
    difference ``f(+h) + f(-h) - 2 f(0)``, O(h^2) on smooth pixels, is of the size of the jump."""
    renderer = MitsubaRenderer(default_model, 128, 128)
    cams = ring_cameras(Intrinsics(300.0, 311.0, 62.1, 66.4, 128, 128), 2, distance=300.0, seed=11)
    rng = np.random.default_rng(3)
    T0 = torch.as_tensor(centred_pose(default_model, random_rotation(rng)))
    centre = torch.zeros(3, dtype=torch.float64)
    w_nocs = torch.as_tensor(rng.uniform(0.5, 1.5, size=(2, 128, 128, 3)), dtype=torch.float32)
    w_depth = torch.as_tensor(rng.uniform(0.5, 1.5, size=(2, 128, 128)), dtype=torch.float32) * 1e-2
    steps = [2e-3] * 3 + [0.1] * 3                       # radians, mm
    rel_errors = []
    for i, h in enumerate(steps):
        e = torch.zeros(6, dtype=torch.float64)
        e[i] = h
        plus = renderer.render(_perturbed_pose(T0, centre, e), cams)
        minus = renderer.render(_perturbed_pose(T0, centre, -e), cams)
        xi = torch.zeros(6, dtype=torch.float64, requires_grad=True)
        base = renderer.render(_perturbed_pose(T0, centre, xi), cams)
        keep = (base.mask * plus.mask * minus.mask).detach()     # pixels whose mask does not change
        second = (plus.nocs + minus.nocs - 2 * base.nocs).abs().amax(-1).detach()
        keep = keep * (second < 1e-4)                             # no self-occlusion jumps

        def loss(out):
            return ((out.nocs * w_nocs).sum(-1) * keep + out.depth * w_depth * keep).double().sum()

        loss(base).backward()
        ad = xi.grad[i].item()
        fd = (loss(plus) - loss(minus)).item() / (2 * h)
        rel_errors.append(abs(ad - fd) / max(abs(fd), 1e-12))
    rel = np.array(rel_errors)
    print("AD vs FD relative error per DoF (rx ry rz tx ty tz):", np.round(rel, 5))
    assert rel.mean() < 0.002, f"relative errors per DoF: {np.round(rel, 5)}"
    assert rel.max() < 0.01, f"relative errors per DoF: {np.round(rel, 5)}"


def test_renders_before_one_backward_keep_their_own_gradients(default_model, renderer_small):
    """A second render at another pose before ``backward`` must not steal the first's gradient."""
    cams = ring_cameras(Intrinsics(151.0, 171.5, 47.2, 36.1, 96, 72), 2, seed=2)
    T_a = torch.tensor(centred_pose(default_model), requires_grad=True)
    renderer_small.render(T_a, cams).nocs.sum().backward()
    alone = T_a.grad.clone()
    T_a.grad = None
    first = renderer_small.render(T_a, cams)
    T_b = torch.tensor(centred_pose(default_model, random_rotation(np.random.default_rng(9))), requires_grad=True)
    other_cams = ring_cameras(Intrinsics(171.0, 151.5, 40.2, 30.1, 96, 72), 2, seed=3)
    second = renderer_small.render(T_b, other_cams)          # another pose *and* other cameras
    first.nocs.sum().backward()
    torch.testing.assert_close(T_a.grad, alone, rtol=1e-5, atol=1e-5)
    assert T_b.grad is None
    second.nocs.sum().backward()
    assert torch.isfinite(T_b.grad).all() and T_b.grad.abs().sum() > 0


def test_steady_state_compiles_no_kernels(default_model):
    """After the first render, new poses, cameras and intrinsics (new crops) re-use every kernel."""
    import drjit as dr

    renderer = MitsubaRenderer(default_model, 128, 128)
    rng = np.random.default_rng(4)

    def step(seed):
        intr = tuple(Intrinsics(*(rng.uniform(200, 400, 2)), *(rng.uniform(40, 90, 2)), 128, 128) for _ in range(4))
        cams = ring_cameras(intr, 4, distance=rng.uniform(250, 450), seed=seed)
        T = torch.tensor(centred_pose(default_model, random_rotation(rng)), requires_grad=True)
        out = renderer.render(T, cams)
        (out.nocs.sum() + out.depth.sum()).backward()
        return T.grad

    step(0)                                     # compiles (or loads from ~/.drjit)
    dr.set_flag(dr.JitFlag.KernelHistory, True)
    try:
        dr.kernel_history()                     # clears the history
        for seed in (1, 2, 3):
            assert torch.isfinite(step(seed)).all()
        history = dr.kernel_history()
    finally:
        dr.set_flag(dr.JitFlag.KernelHistory, False)
    jit = [k for k in history if k["type"] == dr.KernelType.JIT]
    assert len(jit) >= 6
    compiled = [k["hash"] for k in jit if not k["cache_hit"]]
    assert compiled == [], f"{len(compiled)} of {len(jit)} kernels were compiled in steady state"


# --------------------------------------------------------------------------- bad input
def test_object_behind_camera_gives_empty_mask_and_no_nan(default_model, renderer_small):
    cams = Cameras.single(Intrinsics(151.0, 171.5, 47.2, 36.1, 96, 72))
    T = torch.tensor(rigid(np.eye(3), [0.0, 0.0, -400.0]), requires_grad=True)
    out = renderer_small.render(T, cams)
    assert out.mask.sum() == 0 and torch.isfinite(out.nocs).all() and torch.isfinite(out.depth).all()
    out.nocs.sum().backward()
    assert torch.isfinite(T.grad).all() and T.grad.abs().sum() == 0


def test_object_cut_by_the_image_border_has_finite_gradients(default_model, renderer_small):
    cams = Cameras.single(Intrinsics(151.0, 171.5, 47.2, 36.1, 96, 72))
    T = torch.tensor(rigid(np.eye(3), [60.0, 20.0, 250.0]), requires_grad=True)
    out = renderer_small.render(T, cams)
    assert 0 < out.mask.sum() < 96 * 72
    (out.nocs.sum() + out.depth.sum()).backward()
    assert torch.isfinite(T.grad).all()


@pytest.mark.parametrize("pose, message", [
    (np.diag([1.0, 1.0, 1.2, 1.0]), "model_to_world rotation is not orthonormal"),
    (np.diag([1.0, 1.0, -1.0, 1.0]), "model_to_world rotation is not a proper rotation"),
    (np.eye(4)[:3], r"model_to_world must be a 4x4 rigid transform, got shape \(3, 4\)"),
    (torch.eye(4, dtype=torch.int64), "model_to_world must be a floating-point tensor, got dtype torch.int64"),
    (np.full((4, 4), np.nan), "non-finite"),
])
def test_bad_poses_are_named(renderer_small, pose, message):
    cams = Cameras.single(Intrinsics(151.0, 171.5, 47.2, 36.1, 96, 72))
    with pytest.raises(InputError, match=message):
        renderer_small.render(pose, cams)


def test_camera_size_must_match_the_renderer(renderer_small):
    cams = Cameras.single(Intrinsics(151.0, 171.5, 47.2, 36.1, 128, 128))
    with pytest.raises(InputError, match="cameras are 128x128 px but this renderer renders 96x72"):
        renderer_small.render(np.eye(4), cams)
    with pytest.raises(InputError, match="cameras must be a mirefine.core.geometry.Cameras"):
        renderer_small.render(np.eye(4), [np.eye(4)])


def test_bad_renderer_arguments(default_model):
    with pytest.raises(InputError, match="width must be a positive integer"):
        MitsubaRenderer(default_model, 0, 64)
    with pytest.raises(InputError, match="model must be an ObjectModel"):
        MitsubaRenderer("model.ply")
    with pytest.raises(InputError, match="variant must be one of"):
        MitsubaRenderer(default_model, variant="scalar_rgb")


def test_no_mitsuba_warning_dump_for_a_decimated_non_manifold_mesh(lmo_dir, capfd):
    """Decimating LM-O's holepuncher leaves non-manifold vertices; Mitsuba's first differentiable
    update warned about them with a 20-line mesh dump on stdout in every refine run."""
    import torch

    from mirefine.core.geometry import Cameras, Intrinsics
    from mirefine.data.bop import BopModels
    from mirefine.render import MitsubaRenderer

    model = BopModels(lmo_dir / "models").load(12).decimated(1000)
    T = torch.eye(4, dtype=torch.float64)
    T[2, 3] = 600.0
    T.requires_grad_(True)
    out = MitsubaRenderer(model, 64, 64).render(T, Cameras.single(Intrinsics(250, 250, 32, 32, 64, 64)))
    out.nocs.sum().backward()
    assert out.mask.sum() > 100 and torch.isfinite(T.grad).all()
    captured = capfd.readouterr()
    assert "non-manifold" not in captured.out + captured.err


def test_views_too_large_for_one_render_are_refused(default_model):
    from mirefine.render.renderer import MAX_PIXELS, check_image_size

    check_image_size(8192, 8192)
    with pytest.raises(InputError, match="too large to render"):
        check_image_size(20000, 10)
    with pytest.raises(InputError, match=r"4 view\(s\) of 8192x8192 pixels"):
        check_image_size(8192, 8192, views=4)
    assert MAX_PIXELS == 8192 * 8192


def test_colours_render_as_interpolated_vertex_attributes_and_cost_nothing_when_off(default_model):
    from dataclasses import replace

    painted = replace(default_model, colors=default_model.nocs)          # colours = NOCS: the two must agree
    intr = Intrinsics(231.0, 219.0, 61.3, 49.8, 128, 96)
    cams = ring_cameras(intr, 2, seed=3)
    pose = torch.as_tensor(centred_pose(default_model), dtype=torch.float64).requires_grad_(True)
    out = MitsubaRenderer(painted, 128, 96, colors=True).render(pose, cams)
    assert out.color.shape == (2, 96, 128, 3)
    torch.testing.assert_close(out.color, out.nocs, rtol=0, atol=1e-6)
    (out.color * torch.linspace(0, 1, 128)[None, None, :, None]).sum().backward()     # differentiable like NOCS
    assert torch.isfinite(pose.grad).all() and pose.grad.abs().sum() > 0
    assert MitsubaRenderer(default_model, 96, 72).render(centred_pose(default_model), ring_cameras(
        Intrinsics(151.0, 171.5, 30.7, 44.1, 96, 72), 1)).color is None


def test_colours_need_a_model_that_has_them(default_model):
    from dataclasses import replace

    with pytest.raises(InputError, match="colors=True needs a model with vertex colours"):
        MitsubaRenderer(replace(default_model, colors=None), 64, 64, colors=True)


def test_hit_triangles_are_reported_per_pixel(default_model, renderer_small):
    """``RenderOutput.prim``: -1 exactly off the mask, a valid face index on it, and the face's
    NOCS span holds the pixel's NOCS (the point lies on that triangle)."""
    cams = ring_cameras(Intrinsics(150.0, 140.0, 47.5, 35.5, 96, 72), 2, distance=350.0, seed=2)
    out = renderer_small.render(centred_pose(default_model), cams)
    prim, mask = out.prim.numpy(), out.mask.numpy() > 0.5
    assert out.prim.dtype == torch.int64 and prim.shape == mask.shape
    assert np.all(prim[~mask] == -1) and np.all((prim[mask] >= 0) & (prim[mask] < len(default_model.faces)))
    tri = default_model.to_nocs(default_model.vertices)[default_model.faces[prim[mask]]]     # (N, 3, 3)
    p = out.nocs.numpy()[mask]
    assert np.all(p >= tri.min(1) - 1e-3) and np.all(p <= tri.max(1) + 1e-3)


def test_renders_without_gradient_move_the_cameras_and_equal_the_posed_render(default_model):
    """A pose that needs no gradient is rendered with the mesh left in the model frame and the
    cameras moved: the same mask and hit triangles (but for rays that graze an edge), NOCS and
    depth to float32 rounding; switching between the two kinds re-uses every kernel."""
    import drjit as dr

    renderer = MitsubaRenderer(default_model, 128, 128, colors=True)
    cams = ring_cameras(Intrinsics(231.0, 219.0, 63.5, 60.5, 128, 128), 4, distance=380.0, seed=1)
    rng = np.random.default_rng(5)

    def both():
        T = torch.tensor(centred_pose(default_model, random_rotation(rng)), requires_grad=True)
        posed = renderer.render(T, cams)
        with torch.no_grad():
            static = renderer.render(T, cams)
        return posed, static, renderer.render(T.detach().numpy(), cams)

    both()
    dr.set_flag(dr.JitFlag.KernelHistory, True)
    try:
        dr.kernel_history()
        for _ in range(2):
            posed, static, from_numpy = both()
            on = (posed.mask.detach() > 0) & (static.mask > 0)
            assert torch.equal(static.mask, from_numpy.mask)
            assert (posed.mask.detach() != static.mask).float().mean() < 1e-4
            assert (posed.prim != static.prim).float().mean() < 1e-3
            assert (posed.nocs.detach() - static.nocs)[on].abs().max() < 1e-3
            assert (posed.color.detach() - static.color)[on].abs().max() < 1e-2
            assert (posed.depth.detach() - static.depth)[on].abs().max() < 1e-4 * 380.0 * 4
            assert not static.nocs.requires_grad
        history = dr.kernel_history()
    finally:
        dr.set_flag(dr.JitFlag.KernelHistory, False)
    compiled = [k["hash"] for k in history if k["type"] == dr.KernelType.JIT and not k["cache_hit"]]
    assert compiled == []
