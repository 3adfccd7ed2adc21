"""The numba kernels of :mod:`mirefine.init.kernels` (imported on their first use, so that a
process that never runs the joint PnP does not pay numba's import). Each has its numpy twin in
:mod:`mirefine.init.kernels`, which documents them."""
from __future__ import annotations

import numba
import numpy as np


@numba.njit(cache=True, nogil=True)
def _project(xyz, M):
    x = M[0, 0] * xyz[0] + M[0, 1] * xyz[1] + M[0, 2] * xyz[2] + M[0, 3]
    y = M[1, 0] * xyz[0] + M[1, 1] * xyz[1] + M[1, 2] * xyz[2] + M[1, 3]
    z = M[2, 0] * xyz[0] + M[2, 1] * xyz[1] + M[2, 2] * xyz[2] + M[2, 3]
    return x, y, z


@numba.njit(cache=True, nogil=True)
def _model_to_cameras(w2c, pose):
    S = w2c.shape[0]
    out = np.empty((S, 4, 4))
    for k in range(S):                         # explicit loops: numba's @ would link BLAS, slow to compile
        for i in range(4):
            for j in range(4):
                out[k, i, j] = (w2c[k, i, 0] * pose[0, j] + w2c[k, i, 1] * pose[1, j] + w2c[k, i, 2] * pose[2, j]
                                + w2c[k, i, 3] * pose[3, j])
    return out


@numba.njit(cache=True, nogil=True)
def errors(xyz, uv, view, K, w2c, poses):
    H, P = poses.shape[0], xyz.shape[0]
    out = np.empty((H, P))
    for h in range(H):
        M = _model_to_cameras(w2c, poses[h])
        for p in range(P):
            k = view[p]
            x, y, z = _project(xyz[p], M[k])
            if z > 1e-9:
                du = K[k, 0, 0] * x / z + K[k, 0, 2] - uv[p, 0]
                dv = K[k, 1, 1] * y / z + K[k, 1, 2] - uv[p, 1]
                out[h, p] = np.hypot(du, dv)
            else:
                out[h, p] = np.inf
    return out


@numba.njit(cache=True, nogil=True)
def scores(xyz, uv, view, K, w2c, poses, thr):
    H, P, S = poses.shape[0], xyz.shape[0], K.shape[0]
    capped = np.zeros((H, S))
    inliers = np.zeros((H, S))
    for h in range(H):
        M = _model_to_cameras(w2c, poses[h])
        for p in range(P):
            k = view[p]
            x, y, z = _project(xyz[p], M[k])
            e = np.inf
            if z > 1e-9:
                du = K[k, 0, 0] * x / z + K[k, 0, 2] - uv[p, 0]
                dv = K[k, 1, 1] * y / z + K[k, 1, 2] - uv[p, 1]
                e = np.hypot(du, dv)
            if e < thr:
                inliers[h, k] += 1.0
                capped[h, k] += (e / thr) ** 2
            else:
                capped[h, k] += 1.0
    return capped, inliers


@numba.njit(cache=True, nogil=True)
def lm_system(xyz, uv, view, K, w2c, pose, centre_model, weight):
    R0, t0 = pose[:3, :3], pose[:3, 3]
    c = np.empty(3)                                            # the object's centre in the world
    for i in range(3):
        c[i] = R0[i, 0] * centre_model[0] + R0[i, 1] * centre_model[1] + R0[i, 2] * centre_model[2] + t0[i]
    A = np.zeros((6, 6))
    b = np.zeros(6)
    cost = 0.0
    ju = np.empty(6)
    jv = np.empty(6)
    for p in range(xyz.shape[0]):
        k = view[p]
        R, t = w2c[k, :3, :3], w2c[k, :3, 3]
        wx = R0[0, 0] * xyz[p, 0] + R0[0, 1] * xyz[p, 1] + R0[0, 2] * xyz[p, 2] + t0[0]
        wy = R0[1, 0] * xyz[p, 0] + R0[1, 1] * xyz[p, 1] + R0[1, 2] * xyz[p, 2] + t0[1]
        wz = R0[2, 0] * xyz[p, 0] + R0[2, 1] * xyz[p, 1] + R0[2, 2] * xyz[p, 2] + t0[2]
        cx = R[0, 0] * wx + R[0, 1] * wy + R[0, 2] * wz + t[0]
        cy = R[1, 0] * wx + R[1, 1] * wy + R[1, 2] * wz + t[1]
        cz = R[2, 0] * wx + R[2, 1] * wy + R[2, 2] * wz + t[2]
        ax = R[0, 0] * (wx - c[0]) + R[0, 1] * (wy - c[1]) + R[0, 2] * (wz - c[2])
        ay = R[1, 0] * (wx - c[0]) + R[1, 1] * (wy - c[1]) + R[1, 2] * (wz - c[2])
        az = R[2, 0] * (wx - c[0]) + R[2, 1] * (wy - c[1]) + R[2, 2] * (wz - c[2])
        z = max(cz, 1e-6)
        fx, fy = K[k, 0, 0], K[k, 1, 1]
        w = weight[p]
        ru = (fx * cx / z + K[k, 0, 2] - uv[p, 0]) * w
        rv = (fy * cy / z + K[k, 1, 2] - uv[p, 1]) * w
        for j in range(3):                                     # r_j x arm, then R's column j
            r0, r1, r2 = R[0, j], R[1, j], R[2, j]
            d0 = r1 * az - r2 * ay
            d1 = r2 * ax - r0 * az
            d2 = r0 * ay - r1 * ax
            ju[j] = (fx / z * d0 - fx * cx / z ** 2 * d2) * w
            jv[j] = (fy / z * d1 - fy * cy / z ** 2 * d2) * w
            ju[3 + j] = (fx / z * r0 - fx * cx / z ** 2 * r2) * w
            jv[3 + j] = (fy / z * r1 - fy * cy / z ** 2 * r2) * w
        cost += ru * ru + rv * rv
        for i in range(6):
            b[i] += ju[i] * ru + jv[i] * rv
            for j in range(i, 6):
                A[i, j] += ju[i] * ju[j] + jv[i] * jv[j]
    for i in range(6):
        for j in range(i):
            A[i, j] = A[j, i]
    return cost, A, b
