"""mirefine.core.geometry, the conventions: intrinsics, crops, rotations, BOP poses, projection, look-
at (against OpenCV), cameras, pose change."""
import cv2
import numpy as np
import pytest

from mirefine.core.errors import InputError
from mirefine.core.geometry import (
    Cameras,
    Intrinsics,
    as_rigid,
    as_rotation,
    invert_rigid,
    look_at,
    pose_from_bop,
    pose_to_bop,
    project_points,
    rigid,
    unit_scale,
)
from mirefine.core.rotations import random_rotation

LMO_K = Intrinsics(572.4114, 573.57043, 325.2611, 242.04899, 640, 480)


def test_project_points_matches_opencv_with_fx_ne_fy(rng):
    pts = rng.uniform(-50, 50, size=(200, 3))
    R = random_rotation(rng)
    t = np.array([12.0, -30.0, 600.0])
    uv = project_points(pts, rigid(R, t), LMO_K)
    ref, _ = cv2.projectPoints(pts, cv2.Rodrigues(R)[0], t, LMO_K.matrix, None)
    np.testing.assert_allclose(uv, ref[:, 0], atol=1e-9)


def test_points_behind_camera_project_to_nan():
    uv = project_points(np.array([[0.0, 0.0, -10.0], [0.0, 0.0, 10.0]]), np.eye(4), LMO_K)
    assert np.isnan(uv[0]).all() and np.isfinite(uv[1]).all()


def test_crop_intrinsics_map_pixel_centres(rng):
    x0, y0, cw, ch = 101.3, 57.8, 210.0, 190.0
    crop = LMO_K.crop(x0, y0, cw, ch, 128, 128)
    pts = rng.uniform(-40, 40, size=(50, 3)) + [0, 0, 500]
    uv = project_points(pts, np.eye(4), LMO_K)
    uv_crop = project_points(pts, np.eye(4), crop)
    # an output pixel u' is centred at u = x0 + (u' + 0.5) * cw / 128 in the full image
    np.testing.assert_allclose(x0 + (uv_crop[:, 0] + 0.5) * cw / 128, uv[:, 0], atol=1e-9)
    np.testing.assert_allclose(y0 + (uv_crop[:, 1] + 0.5) * ch / 128, uv[:, 1], atol=1e-9)


def test_crop_matches_opencv_resampling():
    # A crop resampled with cv2.warpAffine built from the same convention puts a bright pixel
    # where the cropped intrinsics project it.
    img = np.zeros((480, 640), np.float32)
    pt = np.array([[10.0, -5.0, 500.0]])
    u, v = project_points(pt, np.eye(4), LMO_K)[0]
    img[int(round(v)), int(round(u))] = 1.0
    x0, y0, cw, ch = u - 40.5, v - 30.5, 96.0, 96.0
    s = cw / 48
    A = np.array([[s, 0, x0 + 0.5 * s], [0, s, y0 + 0.5 * s]])  # output pixel -> input coordinate
    out = cv2.warpAffine(img, A, (48, 48), flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP)
    crop = LMO_K.crop(x0, y0, cw, ch, 48, 48)
    uc, vc = project_points(pt, np.eye(4), crop)[0]
    vv, uu = np.unravel_index(np.argmax(out), out.shape)
    assert abs(uu - uc) <= 0.5 + 1e-6 and abs(vv - vc) <= 0.5 + 1e-6


def test_intrinsics_from_matrix_round_trip():
    assert Intrinsics.from_matrix(LMO_K.matrix, 640, 480) == LMO_K
    assert Intrinsics.from_matrix(LMO_K.matrix.reshape(-1).tolist(), 640, 480) == LMO_K


@pytest.mark.parametrize("kwargs, message", [
    (dict(fx=0.0), "Intrinsics.fx must be > 0"),
    (dict(fy=-3.0), "Intrinsics.fy must be > 0"),
    (dict(cx=float("nan")), "Intrinsics.cx must be finite"),
    (dict(width=0), "Intrinsics.width must be a positive integer"),
    (dict(height=2.5), "Intrinsics.height must be a positive integer"),
])
def test_bad_intrinsics_name_the_field(kwargs, message):
    args = dict(fx=500.0, fy=500.0, cx=320.0, cy=240.0, width=640, height=480) | kwargs
    with pytest.raises(InputError, match=message):
        Intrinsics(**args)


def test_skewed_matrix_is_refused():
    K = LMO_K.matrix.copy()
    K[0, 1] = 0.5
    with pytest.raises(InputError, match="skew"):
        Intrinsics.from_matrix(K, 640, 480)


def test_rotation_checks_name_the_problem():
    with pytest.raises(InputError, match="R is not orthonormal"):
        as_rotation(np.diag([1.0, 1.0, 1.1]))
    with pytest.raises(InputError, match="det = -1.000000, expected \\+1"):
        as_rotation(np.diag([1.0, 1.0, -1.0]))
    with pytest.raises(InputError, match="3x3 rotation matrix .* got shape \\(2, 2\\)"):
        as_rotation(np.eye(2))
    with pytest.raises(InputError, match="non-finite"):
        as_rotation(np.full((3, 3), np.nan))
    with pytest.raises(InputError, match="last row"):
        as_rigid(np.ones((4, 4)))


def test_bop_pose_is_row_major_model_to_camera(rng):
    R = random_rotation(rng)
    t = [1.0, 2.0, 3.0]
    T = pose_from_bop(R.reshape(-1).tolist(), t)
    np.testing.assert_allclose(T[:3, :3], R)
    x_model = np.array([4.0, 5.0, 6.0])
    np.testing.assert_allclose(T[:3, :3] @ x_model + T[:3, 3], R @ x_model + t)
    R2, t2 = pose_to_bop(T)
    np.testing.assert_allclose(R2, R.reshape(-1))
    np.testing.assert_allclose(t2, t)


def test_invert_rigid(rng):
    T = rigid(random_rotation(rng), rng.normal(size=3))
    np.testing.assert_allclose(invert_rigid(T) @ T, np.eye(4), atol=1e-12)


def test_look_at_centres_target_with_up_upwards():
    T = look_at([300.0, 0.0, 100.0], [0.0, 0.0, 0.0], up=(0, 0, 1))
    K = Intrinsics(500, 500, 320, 240, 640, 480)
    uv = project_points(np.array([[0.0, 0.0, 0.0], [0.0, 0.0, 20.0], [0.0, 20.0, 0.0]]), T, K)
    np.testing.assert_allclose(uv[0], [320, 240], atol=1e-9)
    assert uv[1, 1] < 240             # world up appears up in the image (smaller v)
    as_rotation(T[:3, :3])            # a proper rotation


def test_units():
    assert unit_scale("mm", "m") == pytest.approx(1e-3)
    assert unit_scale("m", "mm") == pytest.approx(1e3)
    with pytest.raises(InputError, match="unknown unit 'inch'"):
        unit_scale("inch", "mm")


def test_cameras_validate_views():
    with pytest.raises(InputError, match="at least one view"):
        Cameras((), np.zeros((0, 4, 4)))
    with pytest.raises(InputError, match=r"shape \(2, 4, 4\)"):
        Cameras((LMO_K, LMO_K), np.eye(4)[None])
    small = Intrinsics(100, 100, 64, 64, 128, 128)
    with pytest.raises(InputError, match="share one image size"):
        Cameras((LMO_K, small), np.stack([np.eye(4)] * 2))
    bad = np.stack([np.eye(4)] * 2)
    bad[1, :3, :3] *= 2
    with pytest.raises(InputError, match=r"world_to_camera\[1\] rotation is not orthonormal"):
        Cameras((LMO_K, LMO_K), bad)


def test_pose_change_is_the_centre_shift_plus_the_angle_at_the_radius():
    from mirefine.core.geometry import pose_change
    from mirefine.core.rotations import axis_angle_to_matrix

    c = np.array([10.0, -5.0, 30.0])
    turn = np.eye(4)
    turn[:3, :3] = axis_angle_to_matrix(np.array([0.0, 0.0, 0.3]))
    turn[:3, 3] = c - turn[:3, :3] @ c                      # rotates about c: c stays put
    assert pose_change(turn, np.eye(4), 50.0, c) == pytest.approx(0.3 * 50.0)
    assert pose_change(turn, np.eye(4), 50.0) == pytest.approx(np.linalg.norm(turn[:3, 3]) + 0.3 * 50.0)
    shift = np.eye(4)
    shift[:3, 3] = [3.0, 4.0, 0.0]
    assert pose_change(shift, np.eye(4), 50.0, c) == pytest.approx(5.0)
    assert pose_change(shift @ turn, shift @ turn, 50.0, c) == pytest.approx(0.0, abs=1e-6)


def test_the_mean_pose_averages_about_the_centre_and_undoes_symmetric_errors():
    from mirefine.core.geometry import mean_pose
    from mirefine.core.rotations import axis_angle_to_matrix, rotation_angle

    centre = np.array([10.0, -5.0, 30.0])
    truth = rigid(axis_angle_to_matrix([0.3, -0.2, 0.5]), [20.0, 40.0, 600.0])
    poses = []
    for sign in (1.0, -1.0):                                  # errors in +/- pairs about the centre
        for axis in np.eye(3):
            E = np.eye(4)
            E[:3, :3] = axis_angle_to_matrix(sign * 0.1 * axis)
            c = truth[:3, :3] @ centre + truth[:3, 3]
            E[:3, 3] = c - E[:3, :3] @ c + sign * 7.0 * axis
            poses.append(E @ truth)
    mean = mean_pose(poses, centre=centre)
    assert rotation_angle(mean[:3, :3], truth[:3, :3]) < 1e-9
    np.testing.assert_allclose(mean[:3, :3] @ centre + mean[:3, 3], truth[:3, :3] @ centre + truth[:3, 3], atol=1e-9)
    np.testing.assert_allclose(mean_pose([truth]), truth, atol=1e-12)
    np.testing.assert_allclose(mean_pose(poses[:2], weights=[1.0, 0.0]), poses[0], atol=1e-12)
    with pytest.raises(InputError, match="mean_pose needs N >= 1 poses and N weights >= 0"):
        mean_pose(poses[:2], weights=[0.0, 0.0])
