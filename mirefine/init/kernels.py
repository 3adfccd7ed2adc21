"""The joint PnP's inner loops, compiled in C where the optional extension was built, with numpy twins.

The joint PnP (:mod:`mirefine.init.multiview_pnp`) scores a few hundred pose hypotheses on a few
thousand correspondences and runs Levenberg-Marquardt from the best of them
(:mod:`mirefine.init.pose_lm`). In numpy each of those calls is a dozen array operations on
arrays of a few thousand elements, and their call overhead, not the arithmetic, is most of the
time. The kernels here do the same arithmetic in one loop over the points:

* :func:`reprojection_errors`: ``(H, P)`` pixel errors of ``H`` model-to-world poses;
* :func:`subview_scores`: per pose and sub-view the summed capped squared error and the inlier
  count, without the ``(H, P)`` array;
* :func:`lm_system`: at one pose, the weighted residuals' ``r^T r``, ``J^T J`` and ``J^T r`` for
  the update of :func:`mirefine.init.pose_lm.moved` (rotation about the object's centre, then
  translation), as :func:`residuals_and_jacobian` computes ``r`` and ``J``.

Each exists twice: the C function (``mirefine/init/_ckernels.c``, built by ``pip install`` as an
optional extension: ``setup.py``; called through ctypes) and the numpy function it replaces,
which runs where the extension was not built (no C compiler) and is what the tests compare the C
functions with (``tests/init/test_kernels.py``). :data:`COMPILED` says which one runs;
``MIREFINE_COMPILED=0`` in the environment chooses numpy. The C code is plain IEEE arithmetic
(no fast-math, no contraction into fused multiply-adds) and single-threaded (the renderer has the
cores); it is compiled once, at install, and adds nothing to a process's start or memory beyond
a small shared library.
"""
from __future__ import annotations

import ctypes
import os

import numpy as np


def _load():
    """The C library (the ``mirefine.init._ckernels`` extension, reached through ctypes), or None."""
    if os.environ.get("MIREFINE_COMPILED", "1") == "0":
        return None
    try:
        from mirefine.init import _ckernels

        lib = ctypes.CDLL(_ckernels.__file__)
        lib.mirefine_errors, lib.mirefine_scores, lib.mirefine_lm_system      # a stale build lacks one
    except (ImportError, OSError, AttributeError):
        return None
    p, i64, f64 = ctypes.c_void_p, ctypes.c_int64, ctypes.c_double
    lib.mirefine_errors.argtypes = [p, p, p, i64, p, p, i64, p, i64, p, p]
    lib.mirefine_errors.restype = None
    lib.mirefine_scores.argtypes = [p, p, p, i64, p, p, i64, p, i64, f64, p, p, p]
    lib.mirefine_scores.restype = None
    lib.mirefine_lm_system.argtypes = [p, p, p, i64, p, p, p, p, p, p, p]
    lib.mirefine_lm_system.restype = f64
    return lib


_LIB = _load()
#: Whether the C kernels run (the extension was built and ``MIREFINE_COMPILED`` is not ``0``).
COMPILED = _LIB is not None


# ---------------------------------------------------------------------------------------- numpy
def reprojection_errors_numpy(xyz, uv, view, K, w2c, poses) -> np.ndarray:
    """``(H, P)`` reprojection errors (px) of model-to-world ``poses`` ``(H, 4, 4)`` for points
    ``xyz`` ``(P, 3)`` seen at ``uv`` ``(P, 2)`` in sub-view ``view`` ``(P,)`` with ``K``
    ``(S, 3, 3)`` and ``w2c`` ``(S, 4, 4)``; inf behind the camera."""
    out = np.empty((len(poses), len(xyz)))
    for k in range(len(K)):
        sel = view == k
        M = w2c[k] @ poses
        cam = xyz[sel] @ M[:, :3, :3].transpose(0, 2, 1) + M[:, None, :3, 3]
        z = cam[..., 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            u = K[k, 0, 0] * cam[..., 0] / z + K[k, 0, 2]
            v = K[k, 1, 1] * cam[..., 1] / z + K[k, 1, 2]
            e = np.hypot(u - uv[sel, 0], v - uv[sel, 1])
        out[:, sel] = np.where(z > 1e-9, e, np.inf)
    return out


def subview_scores_numpy(xyz, uv, view, K, w2c, poses, thr: float) -> tuple:
    """``(capped (H, S), inliers (H, S))``: per pose and sub-view the sum of
    ``(min(e, thr) / thr)^2`` over its points and the number of points with ``e < thr``."""
    e = reprojection_errors_numpy(xyz, uv, view, K, w2c, poses)
    S = len(K)
    capped = np.stack([np.bincount(view, weights=row, minlength=S) for row in (np.minimum(e, thr) / thr) ** 2])
    inliers = np.stack([np.bincount(view, weights=row, minlength=S) for row in (e < thr).astype(np.float64)])
    return capped, inliers


def lm_system_numpy(xyz, uv, view, K, w2c, pose, centre_model, weight) -> tuple:
    """``(r^T r, J^T J (6, 6), J^T r (6,))`` of the weighted residuals at ``pose``
    (:func:`residuals_and_jacobian`)."""
    from types import SimpleNamespace

    r, J = residuals_and_jacobian(SimpleNamespace(xyz=xyz, uv=uv, view=view, K=K, w2c=w2c), pose, centre_model, weight)
    return float(r @ r), J.T @ J, J.T @ r


def residuals_and_jacobian(g, pose: np.ndarray, centre_model, weight: np.ndarray):
    """Weighted reprojection residuals ``(2P,)`` (u then v) of model-to-world ``pose`` and their
    Jacobian ``(2P, 6)`` with respect to the update ``(w, t)`` of
    :func:`mirefine.init.pose_lm.moved` at zero, for the correspondences of ``g`` (a
    :class:`mirefine.init.correspondence_group.CorrespondenceGroup` or anything with its ``xyz``,
    ``uv``, ``view``, ``K`` and ``w2c``).

    Per sub-view the points share one camera, so the products are matrix products over its
    points. The world point moves by ``w x (Xw - c) + t``; in the camera frame that is
    ``r_k x (R (Xw - c))`` for ``w = e_k`` (``r_k`` the camera rotation's k-th column) and ``R``
    for ``t``; then through the projection."""
    c = pose[:3, :3] @ centre_model + pose[:3, 3]
    P = len(g.xyz)
    cam = np.empty((P, 3))
    dC = np.empty((P, 6, 3))
    grouped = bool(np.all(g.view[1:] >= g.view[:-1]))                # stacked per sub-view (the usual)
    order = np.arange(P) if grouped else np.argsort(g.view, kind="stable")
    view, xyz = g.view[order], g.xyz[order]
    bounds = np.searchsorted(view, np.arange(len(g.K) + 1))
    for k in range(len(g.K)):
        a, b = bounds[k], bounds[k + 1]
        if a == b:
            continue
        R = g.w2c[k, :3, :3]
        world = xyz[a:b] @ pose[:3, :3].T + pose[:3, 3]
        cam[a:b] = world @ R.T + g.w2c[k, :3, 3]
        arm = (world - c) @ R.T                                             # R (Xw - c)
        a0, a1, a2 = arm[:, 0], arm[:, 1], arm[:, 2]
        for j in range(3):                                                  # r_j x arm (np.cross is slow here)
            r = R[:, j]
            dC[a:b, j, 0] = r[1] * a2 - r[2] * a1
            dC[a:b, j, 1] = r[2] * a0 - r[0] * a2
            dC[a:b, j, 2] = r[0] * a1 - r[1] * a0
        dC[a:b, 3:] = R.T
    z = np.maximum(cam[:, 2], 1e-6)
    K = g.K[view]
    fx, fy = K[:, 0, 0], K[:, 1, 1]
    w = weight[order]
    ru = (fx * cam[:, 0] / z + K[:, 0, 2] - g.uv[order, 0]) * w
    rv = (fy * cam[:, 1] / z + K[:, 1, 2] - g.uv[order, 1]) * w
    Ju = ((fx / z)[:, None] * dC[:, :, 0] - (fx * cam[:, 0] / z ** 2)[:, None] * dC[:, :, 2]) * w[:, None]
    Jv = ((fy / z)[:, None] * dC[:, :, 1] - (fy * cam[:, 1] / z ** 2)[:, None] * dC[:, :, 2]) * w[:, None]
    if not grouped:                                                      # back to the points' order
        back = np.empty(P, dtype=int)
        back[order] = np.arange(P)
        ru, rv, Ju, Jv = ru[back], rv[back], Ju[back], Jv[back]
    return np.concatenate([ru, rv]), np.concatenate([Ju, Jv])


def _f64(*arrays):
    return [np.ascontiguousarray(a, dtype=np.float64) for a in arrays]


def _ptr(a: np.ndarray) -> int:
    return a.ctypes.data


def _views(view, subviews: int) -> np.ndarray:
    """``view`` as contiguous int64, each in ``[0, subviews)`` (the C loops index with it unchecked)."""
    view = np.ascontiguousarray(view, dtype=np.int64)
    if len(view) and (view.min() < 0 or view.max() >= subviews):
        raise ValueError(f"kernels: sub-view indices must lie in [0, {subviews}), got {view.min()}..{view.max()}")
    return view


def reprojection_errors(xyz, uv, view, K, w2c, poses) -> np.ndarray:
    """:func:`reprojection_errors_numpy`, in C where the extension was built."""
    if not COMPILED:
        return reprojection_errors_numpy(xyz, uv, view, K, w2c, poses)
    xyz, uv, K, w2c, poses = _f64(xyz, uv, K, w2c, poses)
    view = _views(view, len(K))
    out = np.empty((len(poses), len(xyz)))
    scratch = np.empty((len(K), 16))
    _LIB.mirefine_errors(_ptr(xyz), _ptr(uv), _ptr(view), len(xyz), _ptr(K), _ptr(w2c), len(K), _ptr(poses),
                         len(poses), _ptr(scratch), _ptr(out))
    return out


def subview_scores(xyz, uv, view, K, w2c, poses, thr: float) -> tuple:
    """:func:`subview_scores_numpy`, in C where the extension was built."""
    if not COMPILED:
        return subview_scores_numpy(xyz, uv, view, K, w2c, poses, thr)
    xyz, uv, K, w2c, poses = _f64(xyz, uv, K, w2c, poses)
    view = _views(view, len(K))
    capped, inliers = np.zeros((len(poses), len(K))), np.zeros((len(poses), len(K)))
    scratch = np.empty((len(K), 16))
    _LIB.mirefine_scores(_ptr(xyz), _ptr(uv), _ptr(view), len(xyz), _ptr(K), _ptr(w2c), len(K), _ptr(poses),
                         len(poses), float(thr), _ptr(scratch), _ptr(capped), _ptr(inliers))
    return capped, inliers


def lm_system(xyz, uv, view, K, w2c, pose, centre_model, weight) -> tuple:
    """:func:`lm_system_numpy`, in C where the extension was built."""
    if not COMPILED:
        return lm_system_numpy(xyz, uv, view, K, w2c, pose, centre_model, weight)
    xyz, uv, K, w2c, pose, centre_model, weight = _f64(xyz, uv, K, w2c, pose, centre_model, weight)
    view = _views(view, len(K))
    A, b = np.empty((6, 6)), np.empty(6)
    cost = _LIB.mirefine_lm_system(_ptr(xyz), _ptr(uv), _ptr(view), len(xyz), _ptr(K), _ptr(w2c), _ptr(pose),
                                   _ptr(centre_model), _ptr(weight), _ptr(A), _ptr(b))
    return float(cost), A, b
