"""mirefine.refine.contour: the rim of a render and its gradient in the pose, checked against
central finite differences of the silhouette's signed distance on a 4x supersampled render (a
reference that is smooth in the pose), per degree of freedom."""
import cv2
import numpy as np
import pytest
import torch

from mirefine.core.geometry import Cameras, Intrinsics
from mirefine.refine.contour import boundary, outward_normals, project_rim, rim_points
from mirefine.render import MitsubaRenderer
from tests.helpers import centred_pose, ring_cameras

SIZE = 128
SUPER = 4
K = Intrinsics(150.0, 140.0, 63.5, 62.0, SIZE, SIZE)      # fx != fy, off-centre principal point


def test_boundary_is_the_inner_ring_and_ignores_the_image_border():
    m = np.zeros((10, 12), bool)
    m[2:7, 3:9] = True
    b = boundary(m)
    ring = m.copy()
    ring[3:6, 4:8] = False
    assert np.array_equal(b, ring)
    cut = np.zeros((10, 12), bool)
    cut[:, :4] = True                          # touches the left, top and bottom borders
    assert np.array_equal(np.nonzero(boundary(cut))[1], np.full(10, 3))


def test_outward_normals_of_a_disc_point_away_from_its_centre():
    yy, xx = np.mgrid[:64, :64]
    disc = (xx - 30.0) ** 2 + (yy - 34.0) ** 2 <= 15.0 ** 2
    n = outward_normals(disc)
    rows, cols = np.nonzero(boundary(disc))
    radial = np.stack([cols - 30.0, rows - 34.0], 1)
    radial /= np.linalg.norm(radial, axis=1, keepdims=True)
    cos = (n[rows, cols] * radial).sum(1)
    assert cos.min() > 0.95
    assert np.allclose(np.linalg.norm(n[rows, cols], axis=1), 1.0)


@pytest.fixture(scope="module")
def scene(default_model):
    """The default object at a generic pose in one view, a renderer at 128 px and one at 4x."""
    cams = ring_cameras(K, 1, distance=220.0, seed=4)
    T0 = centred_pose(default_model)
    hi = Intrinsics(K.fx * SUPER, K.fy * SUPER, (K.cx + 0.5) * SUPER - 0.5, (K.cy + 0.5) * SUPER - 0.5,
                    SIZE * SUPER, SIZE * SUPER)
    return (T0, cams, Cameras((hi,), cams.world_to_camera), MitsubaRenderer(default_model, SIZE, SIZE),
            MitsubaRenderer(default_model, SIZE * SUPER, SIZE * SUPER))


def _rim(default_model, scene):
    T0, cams, _, low, _ = scene
    with torch.no_grad():
        out = low.render(torch.as_tensor(T0), cams)
    return rim_points(out.mask.numpy(), out.points(default_model), max_per_view=10_000), out


def test_rim_points_project_onto_their_pixel_centres(default_model, scene):
    """At the render's own pose each rim point (the surface its pixel's ray hit) projects onto that
    pixel's centre, and its normal points out of the silhouette."""
    rim, out = _rim(default_model, scene)
    T0, cams = scene[0], scene[1]
    assert len(rim) > 100 and rim.counts.tolist() == [len(rim)]
    uv, z = project_rim(rim, torch.as_tensor(T0), cams)
    assert np.abs(uv.numpy() - rim.pixels).max() < 1e-3
    assert (z.numpy() > 0).all()
    mask = out.mask[0].numpy() > 0.5
    step = np.round(rim.pixels + 2.0 * rim.normals).astype(int)
    step = np.clip(step, 0, SIZE - 1)
    assert (~mask[step[:, 1], step[:, 0]]).mean() > 0.9      # two pixels outward: outside


def _signed_distance(mask_hi):
    """Signed distance (low-resolution pixels, + outside) of a supersampled mask's outline."""
    m = mask_hi.astype(np.uint8)
    outside = cv2.distanceTransform(1 - m, cv2.DIST_L2, 5)
    inside = cv2.distanceTransform(m, cv2.DIST_L2, 5)
    return (outside - inside) / SUPER


def _sample(img, pixels):
    """``img`` (supersampled) at low-resolution pixel centres, bilinearly."""
    uv = (pixels + 0.5) * SUPER - 0.5
    return cv2.remap(img.astype(np.float32), uv[:, 0].astype(np.float32)[None], uv[:, 1].astype(np.float32)[None],
                     cv2.INTER_LINEAR)[0]


def _moved(T0, centre, dof, h):
    """``T0`` turned by ``h`` rad about axis ``dof`` (0-2, through ``centre``) or moved by ``h`` mm
    along axis ``dof - 3`` (world frame)."""
    from scipy.spatial.transform import Rotation

    T = T0.copy()
    if dof < 3:
        R = Rotation.from_rotvec(np.eye(3)[dof] * h).as_matrix()
        T[:3, :3] = R @ T0[:3, :3]
        T[:3, 3] = R @ (T0[:3, 3] - centre) + centre
    else:
        T[:3, 3] = T0[:3, 3] + np.eye(3)[dof - 3] * h
    return T


@pytest.mark.parametrize("dof", range(6))
def test_rim_gradient_matches_finite_differences_of_the_supersampled_silhouette(default_model, scene, dof):
    """d/dtheta of each rim point's outward displacement (``n . duv/dtheta``, autograd through
    :func:`project_rim` with the rim fixed) against minus the central difference of the silhouette's
    signed distance at the rim pixel, on 4x supersampled renders at theta = +-h. Per degree of
    freedom: the least-squares slope between the two within 15% of 1 and their correlation > 0.9."""
    T0, cams, hi_cams, _, hi = scene
    rim, _ = _rim(default_model, scene)
    centre = T0[:3, :3] @ default_model.center + T0[:3, 3]
    h = 0.03 if dof < 3 else 2.0                                   # about 1-2 px of silhouette motion

    theta = torch.zeros((), dtype=torch.float64, requires_grad=True)
    T = torch.as_tensor(T0).clone()
    if dof < 3:
        axis = torch.as_tensor(np.eye(3)[dof])
        Kx = torch.zeros(3, 3, dtype=torch.float64)
        Kx[0, 1], Kx[0, 2], Kx[1, 0], Kx[1, 2], Kx[2, 0], Kx[2, 1] = -axis[2], axis[1], axis[2], -axis[0], -axis[1], axis[0]
        R = torch.eye(3, dtype=torch.float64) + theta * Kx             # first order in theta
        c = torch.as_tensor(centre)
        T = torch.cat([torch.cat([R @ T[:3, :3], (R @ (T[:3, 3] - c) + c)[:, None]], 1), T[3:]], 0)
    else:
        shift = torch.zeros(3, dtype=torch.float64)
        T = torch.cat([torch.cat([T[:3, :3], (T[:3, 3] + shift + theta * torch.as_tensor(np.eye(3)[dof - 3]))[:, None]],
                                 1), T[3:]], 0)
    uv, _ = project_rim(rim, T, cams)
    normals = torch.as_tensor(rim.normals)
    predicted = np.array([torch.autograd.grad((uv[m] * normals[m]).sum(), theta, retain_graph=True)[0].item()
                          for m in range(len(rim))])

    with torch.no_grad():
        sdf = {s: _signed_distance(hi.render(torch.as_tensor(_moved(T0, centre, dof, s * h)), hi_cams).mask[0].numpy()
                                   > 0.5) for s in (-1, 1)}
    measured = -(_sample(sdf[1], rim.pixels) - _sample(sdf[-1], rim.pixels)) / (2 * h)
    slope = float(predicted @ measured / (predicted @ predicted))
    corr = float(np.corrcoef(predicted, measured)[0, 1])
    assert abs(slope - 1.0) < 0.15, (slope, corr)
    assert corr > 0.9, (slope, corr)
