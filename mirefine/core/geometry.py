"""Conventions of mirefine, in one place: cameras, pixels, rigid transforms, poses, units.

Everything else in the package follows the rules written here (and in docs/conventions.md):

* **Camera frame**: OpenCV. x to the right, y down, z forward (the optical axis); a point is
  in front of the camera when z > 0. Depth means the camera-frame z, not the ray length.
* **Intrinsics**: pinhole, no distortion. ``u = fx * x / z + cx``, ``v = fy * y / z + cy``;
  ``fx != fy`` is allowed (real datasets have it: LM-O has fx 572.41, fy 573.57).
* **Pixels**: pixel ``(u, v)`` (column, row) is centred at the continuous image coordinate
  ``(u, v)`` and covers ``[u - 0.5, u + 0.5] x [v - 0.5, v + 0.5]``, as in OpenCV. Images are
  stored row-major as ``(H, W, ...)``.
* **Rigid transforms**: 4x4 homogeneous matrices acting on column vectors, ``x_b = T_b_a @ x_a``,
  named ``T_<to>_<from>`` or ``<to>_from_<from>``; rotation part orthonormal with det +1.
* **Poses**: model-to-camera as in BOP: ``x_cam = cam_R_m2c @ x_model + cam_t_m2c``, R stored
  row-major as 9 numbers, t in the model's units (BOP: millimetres). Camera extrinsics
  follow BOP's ``cam_R_w2c`` / ``cam_t_w2c`` (world-to-camera).
* **Units**: lengths are in the units of the object model (``ObjectModel.units``), ``"mm"``
  for BOP models; conversions go through :func:`unit_scale`.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Sequence

import numpy as np

from mirefine.core.errors import InputError
from mirefine.core.rotations import rotation_angle

#: Metres per unit, for the unit names mirefine accepts.
UNITS: dict[str, float] = {"m": 1.0, "cm": 1e-2, "mm": 1e-3}

#: Tolerance on ``|R^T R - I|`` and ``|det R - 1|`` when checking rotations.
ROTATION_ATOL = 1e-4


def unit_scale(from_units: str, to_units: str) -> float:
    """Factor that converts a length in ``from_units`` to ``to_units`` (e.g. mm -> m: 1e-3)."""
    for name, value in (("from_units", from_units), ("to_units", to_units)):
        if value not in UNITS:
            raise InputError(f"{name}: unknown unit {value!r}; expected one of {sorted(UNITS)}")
    return UNITS[from_units] / UNITS[to_units]


def _finite_number(name: str, value) -> float:
    try:
        out = float(value)
    except (TypeError, ValueError):
        raise InputError(f"{name} must be a number, got {value!r}") from None
    if not math.isfinite(out):
        raise InputError(f"{name} must be finite, got {out}")
    return out


@dataclass(frozen=True)
class Intrinsics:
    """Pinhole intrinsics of one image, in pixels, with the image size.

    Attributes:
        fx, fy: focal lengths in pixels (> 0; may differ).
        cx, cy: principal point in pixels, in the pixel-centre convention of this module.
        width, height: image size in pixels (> 0).
    """

    fx: float
    fy: float
    cx: float
    cy: float
    width: int
    height: int

    def __post_init__(self) -> None:
        for name in ("fx", "fy", "cx", "cy"):
            object.__setattr__(self, name, _finite_number(f"Intrinsics.{name}", getattr(self, name)))
        for name in ("fx", "fy"):
            if getattr(self, name) <= 0:
                raise InputError(f"Intrinsics.{name} must be > 0 (focal length in pixels), got {getattr(self, name)}")
        for name in ("width", "height"):
            value = getattr(self, name)
            if isinstance(value, bool) or not float(value).is_integer() or int(value) <= 0:
                raise InputError(f"Intrinsics.{name} must be a positive integer (pixels), got {value!r}")
            object.__setattr__(self, name, int(value))

    @classmethod
    def from_matrix(cls, K, width: int, height: int) -> "Intrinsics":
        """Build from a 3x3 matrix ``[[fx, s, cx], [0, fy, cy], [0, 0, 1]]`` (skew must be 0)."""
        K = np.asarray(K, dtype=np.float64)
        if K.shape == (9,):
            K = K.reshape(3, 3)
        if K.shape != (3, 3):
            raise InputError(f"K must be a 3x3 matrix (or 9 numbers, row-major), got shape {K.shape}")
        expected_zero = {"K[0,1] (skew)": K[0, 1], "K[1,0]": K[1, 0], "K[2,0]": K[2, 0], "K[2,1]": K[2, 1]}
        for name, value in expected_zero.items():
            if abs(value) > 1e-9:
                raise InputError(f"{name} must be 0 for a pinhole camera, got {value}")
        if abs(K[2, 2] - 1.0) > 1e-9:
            raise InputError(f"K[2,2] must be 1, got {K[2, 2]}")
        return cls(K[0, 0], K[1, 1], K[0, 2], K[1, 2], width, height)

    @property
    def matrix(self) -> np.ndarray:
        """The 3x3 calibration matrix (float64)."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    @property
    def size(self) -> tuple[int, int]:
        """``(width, height)`` in pixels."""
        return self.width, self.height

    def crop(self, x0: float, y0: float, crop_width: float, crop_height: float,
             out_width: int, out_height: int) -> "Intrinsics":
        """Intrinsics of the crop ``[x0, x0 + crop_width] x [y0, y0 + crop_height]`` resampled to
        ``out_width x out_height`` pixels.

        ``x0, y0`` are continuous image coordinates of the crop's top-left *edge* (the left edge
        of pixel 0 is at -0.5). Output pixel ``u'`` is centred at ``u = x0 + (u' + 0.5) * sx``
        with ``sx = crop_width / out_width``; so ``fx' = fx / sx`` and
        ``cx' = (cx - x0) / sx - 0.5`` (same for y).
        """
        for name, value in (("crop_width", crop_width), ("crop_height", crop_height)):
            if not _finite_number(name, value) > 0:
                raise InputError(f"{name} must be > 0, got {value}")
        sx = float(crop_width) / int(out_width)
        sy = float(crop_height) / int(out_height)
        return Intrinsics(self.fx / sx, self.fy / sy, (self.cx - x0) / sx - 0.5,
                          (self.cy - y0) / sy - 0.5, out_width, out_height)

    def pixel_centres(self) -> np.ndarray:
        """``(H, W, 2)`` array of the ``(u, v)`` coordinates of every pixel centre."""
        u, v = np.meshgrid(np.arange(self.width, dtype=np.float64), np.arange(self.height, dtype=np.float64))
        return np.stack([u, v], axis=-1)


def as_rotation(R, name: str = "R", atol: float = ROTATION_ATOL) -> np.ndarray:
    """Check and return ``R`` as a (3, 3) float64 rotation matrix (9 numbers are read row-major).

    Raises :class:`InputError` naming ``name`` when the shape is wrong, an entry is not finite,
    or ``R`` is not orthonormal with determinant +1 within ``atol``.
    """
    R = np.asarray(R, dtype=np.float64)
    if R.shape == (9,):
        R = R.reshape(3, 3)
    if R.shape != (3, 3):
        raise InputError(f"{name} must be a 3x3 rotation matrix (or 9 numbers, row-major), got shape {R.shape}")
    if not np.all(np.isfinite(R)):
        raise InputError(f"{name} has non-finite entries: {R.tolist()}")
    ortho = float(np.abs(R.T @ R - np.eye(3)).max())
    if ortho > atol:
        raise InputError(f"{name} is not orthonormal: max |R^T R - I| = {ortho:.3g} > {atol:g}")
    det = float(np.linalg.det(R))
    if abs(det - 1.0) > atol:
        raise InputError(f"{name} is not a proper rotation: det = {det:.6f}, expected +1 (a reflection?)")
    return R


#: Tolerance for rotations read from dataset files (LM-O's ground truth deviates by up to 2e-3).
FILE_ROTATION_ATOL = 1e-2


def nearest_rotation(R) -> np.ndarray:
    """The rotation closest to ``R`` in the Frobenius norm (SVD projection onto SO(3))."""
    U, _, Vt = np.linalg.svd(np.asarray(R, dtype=np.float64))
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt))])
    return U @ D @ Vt


def rotation_from_file(R, name: str) -> np.ndarray:
    """A rotation read from a file: checked with :data:`FILE_ROTATION_ATOL`, then projected onto SO(3)."""
    return nearest_rotation(as_rotation(R, name, atol=FILE_ROTATION_ATOL))


def as_translation(t, name: str = "t") -> np.ndarray:
    """Check and return ``t`` as a (3,) float64 vector of finite numbers."""
    t = np.asarray(t, dtype=np.float64).reshape(-1) if np.ndim(t) else np.asarray(t, dtype=np.float64)
    if t.shape != (3,):
        raise InputError(f"{name} must hold 3 numbers (a translation), got shape {np.shape(t)}")
    if not np.all(np.isfinite(t)):
        raise InputError(f"{name} has non-finite entries: {t.tolist()}")
    return t


def rigid(R, t, name: str = "pose") -> np.ndarray:
    """The 4x4 rigid transform ``[[R, t], [0, 1]]`` after checking ``R`` and ``t``."""
    T = np.eye(4)
    T[:3, :3] = as_rotation(R, f"{name} rotation")
    T[:3, 3] = as_translation(t, f"{name} translation")
    return T


def as_rigid(T, name: str = "T") -> np.ndarray:
    """Check and return ``T`` as a (4, 4) float64 rigid transform (last row must be 0 0 0 1)."""
    T = np.asarray(T, dtype=np.float64)
    if T.shape != (4, 4):
        raise InputError(f"{name} must be a 4x4 rigid transform, got shape {T.shape}")
    if not np.all(np.isfinite(T)):
        raise InputError(f"{name} has non-finite entries (NaN or inf)")
    if not np.allclose(T[3], [0.0, 0.0, 0.0, 1.0], atol=1e-9):
        raise InputError(f"{name} must have last row [0, 0, 0, 1], got {T[3].tolist()}")
    return rigid(T[:3, :3], T[:3, 3], name)


def invert_rigid(T) -> np.ndarray:
    """Inverse of a 4x4 rigid transform (``R^T``, ``-R^T t``), without a general matrix inverse."""
    T = np.asarray(T, dtype=np.float64)
    out = np.eye(4)
    out[:3, :3] = T[:3, :3].T
    out[:3, 3] = -T[:3, :3].T @ T[:3, 3]
    return out


def mean_pose(poses, weights=None, centre=(0.0, 0.0, 0.0)) -> np.ndarray:
    """The mean of rigid transforms ``(N, 4, 4)`` of one object (all in one frame): the rotation
    nearest to the weighted sum of the rotations (the chordal L2 mean), placed so that the
    model-frame point ``centre`` (e.g. the object's box centre) lands on the weighted mean of its
    positions."""
    poses = np.asarray(poses, dtype=np.float64).reshape(-1, 4, 4)
    w = np.ones(len(poses)) if weights is None else np.asarray(weights, dtype=np.float64).reshape(-1)
    if len(poses) == 0 or len(w) != len(poses) or not np.all(w >= 0) or w.sum() <= 0:
        raise InputError(f"mean_pose needs N >= 1 poses and N weights >= 0 with a positive sum, got {len(poses)} "
                         f"poses and weights {w.tolist()}")
    out = np.eye(4)
    c = np.asarray(centre, dtype=np.float64)
    out[:3, :3] = nearest_rotation(np.einsum("n,nij->ij", w, poses[:, :3, :3]))
    positions = np.einsum("nij,j->ni", poses[:, :3, :3], c) + poses[:, :3, 3]
    out[:3, 3] = np.einsum("n,ni->i", w, positions) / w.sum() - out[:3, :3] @ c
    return out


def pose_change(T_a, T_b, radius: float, centre=(0.0, 0.0, 0.0)) -> float:
    """How far two poses ``(4, 4)`` of one object are apart: the shift of the model-frame point
    ``centre`` plus the rotation angle times ``radius`` (a bound on the displacement of the points
    within ``radius`` of ``centre``)."""
    c = np.asarray(centre, np.float64)
    shift = np.linalg.norm((T_a[:3, :3] @ c + T_a[:3, 3]) - (T_b[:3, :3] @ c + T_b[:3, 3]))
    return float(shift + rotation_angle(T_a[:3, :3], T_b[:3, :3]) * radius)


def pose_from_bop(cam_R_m2c: Sequence[float], cam_t_m2c: Sequence[float]) -> np.ndarray:
    """Model-to-camera 4x4 transform from BOP's ``cam_R_m2c`` (9 numbers, row-major) and ``cam_t_m2c``."""
    return rigid(cam_R_m2c, cam_t_m2c, "cam_R_m2c/cam_t_m2c")


def pose_to_bop(T) -> tuple[list[float], list[float]]:
    """BOP's ``(cam_R_m2c, cam_t_m2c)`` lists (R row-major) from a 4x4 model-to-camera transform."""
    T = as_rigid(T, "pose")
    return T[:3, :3].reshape(-1).tolist(), T[:3, 3].tolist()


def transform_points(T, points) -> np.ndarray:
    """Apply the 4x4 transform ``T`` to ``(N, 3)`` points."""
    T = np.asarray(T, dtype=np.float64)
    points = np.asarray(points, dtype=np.float64)
    return points @ T[:3, :3].T + T[:3, 3]


def project_points(points_model, T_cam_model, intrinsics: Intrinsics) -> np.ndarray:
    """Project ``(N, 3)`` model points to ``(N, 2)`` pixel coordinates ``(u, v)``.

    Points at or behind the camera (z <= 0) give NaN, never a wrapped-around projection.
    """
    p = transform_points(T_cam_model, points_model)
    z = p[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        uv = np.stack([intrinsics.fx * p[:, 0] / z + intrinsics.cx, intrinsics.fy * p[:, 1] / z + intrinsics.cy], -1)
    uv[z <= 0] = np.nan
    return uv


def look_at(eye, target, up=(0.0, -1.0, 0.0)) -> np.ndarray:
    """World-to-camera transform of a camera at ``eye`` looking at ``target`` (OpenCV frame).

    ``up`` is the world direction that should appear upwards in the image (the camera's -y).
    """
    eye = as_translation(eye, "eye")
    target = as_translation(target, "target")
    z = target - eye
    norm = np.linalg.norm(z)
    if norm == 0:
        raise InputError("look_at: eye and target coincide")
    z /= norm
    up = as_translation(up, "up")
    x = np.cross(z, up)  # x = y cross z with y = -up
    if np.linalg.norm(x) < 1e-9:
        raise InputError("look_at: up is parallel to the viewing direction")
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    R_wc = np.stack([x, y, z], axis=1)  # columns: camera axes in world coordinates
    T = np.eye(4)
    T[:3, :3] = R_wc.T
    T[:3, 3] = -R_wc.T @ eye
    return T


@dataclass(frozen=True, eq=False)
class Cameras:
    """``V`` calibrated views of one static scene: intrinsics and world-to-camera extrinsics.

    Attributes:
        intrinsics: one :class:`Intrinsics` per view; all views share width and height.
        world_to_camera: ``(V, 4, 4)`` float64 rigid transforms ``T_cam_world`` (BOP's
            ``cam_R_w2c``/``cam_t_w2c``), translations in model units.

    For a single image with a model-to-camera pose, use ``Cameras.single(intrinsics)`` (the
    world frame is the camera frame) and pass the pose as the model-to-world transform.
    """

    intrinsics: tuple
    world_to_camera: np.ndarray

    def __post_init__(self) -> None:
        intr = tuple(self.intrinsics)
        if len(intr) == 0:
            raise InputError("Cameras: at least one view is needed, got 0 intrinsics")
        for i, k in enumerate(intr):
            if not isinstance(k, Intrinsics):
                raise InputError(f"Cameras.intrinsics[{i}] must be an Intrinsics, got {type(k).__name__}")
            if k.size != intr[0].size:
                raise InputError(f"Cameras: all views must share one image size; view 0 is "
                                 f"{intr[0].width}x{intr[0].height}, view {i} is {k.width}x{k.height}")
        T = np.asarray(self.world_to_camera, dtype=np.float64)
        if T.shape == (4, 4):
            T = T[None]
        if T.ndim != 3 or T.shape[1:] != (4, 4) or len(T) != len(intr):
            raise InputError(f"Cameras.world_to_camera must have shape ({len(intr)}, 4, 4) "
                             f"(one transform per view), got {np.shape(self.world_to_camera)}")
        T = np.stack([as_rigid(T[i], f"Cameras.world_to_camera[{i}]") for i in range(len(T))])
        T.setflags(write=False)
        object.__setattr__(self, "intrinsics", intr)
        object.__setattr__(self, "world_to_camera", T)

    @classmethod
    def single(cls, intrinsics: Intrinsics) -> "Cameras":
        """One view whose camera frame is the world frame."""
        return cls((intrinsics,), np.eye(4)[None])

    def __len__(self) -> int:
        return len(self.intrinsics)

    @property
    def width(self) -> int:
        return self.intrinsics[0].width

    @property
    def height(self) -> int:
        return self.intrinsics[0].height

    def intrinsics_array(self) -> np.ndarray:
        """``(V, 4)`` array of ``fx, fy, cx, cy``."""
        return np.array([[k.fx, k.fy, k.cx, k.cy] for k in self.intrinsics], dtype=np.float64)
