/* The joint PnP's inner loops in C (mirefine/init/kernels.py documents them and holds their numpy
 * twins). Built at install time as an optional extension (setup.py); called through ctypes with
 * C-contiguous float64 / int64 arrays. Plain IEEE arithmetic (no fast-math), single-threaded. */
#include <Python.h>
#include <math.h>
#include <stdint.h>

/* M (4x4, row major) = A (4x4) @ B (4x4) */
static void matmul4(const double *A, const double *B, double *M) {
    for (int i = 0; i < 4; ++i)
        for (int j = 0; j < 4; ++j)
            M[4 * i + j] = A[4 * i + 0] * B[0 + j] + A[4 * i + 1] * B[4 + j] + A[4 * i + 2] * B[8 + j]
                           + A[4 * i + 3] * B[12 + j];
}

/* The error (px) of point p under the model-to-camera transforms M (S x 16), inf behind a camera. */
static double point_error(const double *xyz, const double *uv, const int64_t *view, const double *K,
                          const double *M, int64_t p) {
    const int64_t k = view[p];
    const double *m = M + 16 * k, *x = xyz + 3 * p, *kk = K + 9 * k;
    const double cx = m[0] * x[0] + m[1] * x[1] + m[2] * x[2] + m[3];
    const double cy = m[4] * x[0] + m[5] * x[1] + m[6] * x[2] + m[7];
    const double cz = m[8] * x[0] + m[9] * x[1] + m[10] * x[2] + m[11];
    if (!(cz > 1e-9)) return INFINITY;
    const double du = kk[0] * cx / cz + kk[2] - uv[2 * p];
    const double dv = kk[4] * cy / cz + kk[5] - uv[2 * p + 1];
    return hypot(du, dv);
}

/* out (H x P): reprojection errors of the poses (H x 16). */
void mirefine_errors(const double *xyz, const double *uv, const int64_t *view, int64_t P, const double *K,
                     const double *w2c, int64_t S, const double *poses, int64_t H, double *M, double *out) {
    for (int64_t h = 0; h < H; ++h) {
        for (int64_t k = 0; k < S; ++k) matmul4(w2c + 16 * k, poses + 16 * h, M + 16 * k);
        for (int64_t p = 0; p < P; ++p) out[h * P + p] = point_error(xyz, uv, view, K, M, p);
    }
}

/* capped, inliers (H x S, zeroed by the caller): per pose and sub-view the sum of
 * (min(e, thr) / thr)^2 and the count of e < thr. */
void mirefine_scores(const double *xyz, const double *uv, const int64_t *view, int64_t P, const double *K,
                     const double *w2c, int64_t S, const double *poses, int64_t H, double thr, double *M,
                     double *capped, double *inliers) {
    for (int64_t h = 0; h < H; ++h) {
        for (int64_t k = 0; k < S; ++k) matmul4(w2c + 16 * k, poses + 16 * h, M + 16 * k);
        for (int64_t p = 0; p < P; ++p) {
            const double e = point_error(xyz, uv, view, K, M, p);
            const int64_t k = view[p];
            if (e < thr) {
                inliers[h * S + k] += 1.0;
                capped[h * S + k] += (e / thr) * (e / thr);
            } else {
                capped[h * S + k] += 1.0;
            }
        }
    }
}

/* The weighted residuals' r^T r (returned), J^T J (A, 6 x 6) and J^T r (b, 6) at pose (16) for the
 * update of mirefine.init.pose_lm.moved: rotation about the object's centre, then translation. */
double mirefine_lm_system(const double *xyz, const double *uv, const int64_t *view, int64_t P, const double *K,
                          const double *w2c, const double *pose, const double *centre_model, const double *weight,
                          double *A, double *b) {
    double c[3], cost = 0.0, ju[6], jv[6];
    for (int i = 0; i < 3; ++i)
        c[i] = pose[4 * i] * centre_model[0] + pose[4 * i + 1] * centre_model[1] + pose[4 * i + 2] * centre_model[2]
               + pose[4 * i + 3];
    for (int i = 0; i < 36; ++i) A[i] = 0.0;
    for (int i = 0; i < 6; ++i) b[i] = 0.0;
    for (int64_t p = 0; p < P; ++p) {
        const int64_t k = view[p];
        const double *R = w2c + 16 * k, *kk = K + 9 * k, *x = xyz + 3 * p;
        double w_[3], cam[3], arm[3];
        for (int i = 0; i < 3; ++i)
            w_[i] = pose[4 * i] * x[0] + pose[4 * i + 1] * x[1] + pose[4 * i + 2] * x[2] + pose[4 * i + 3];
        for (int i = 0; i < 3; ++i) {
            cam[i] = R[4 * i] * w_[0] + R[4 * i + 1] * w_[1] + R[4 * i + 2] * w_[2] + R[4 * i + 3];
            arm[i] = R[4 * i] * (w_[0] - c[0]) + R[4 * i + 1] * (w_[1] - c[1]) + R[4 * i + 2] * (w_[2] - c[2]);
        }
        const double z = cam[2] > 1e-6 ? cam[2] : 1e-6;
        const double fx = kk[0], fy = kk[4], w = weight[p];
        const double ru = (fx * cam[0] / z + kk[2] - uv[2 * p]) * w;
        const double rv = (fy * cam[1] / z + kk[5] - uv[2 * p + 1]) * w;
        for (int j = 0; j < 3; ++j) {          /* r_j x arm, then R's column j */
            const double r0 = R[j], r1 = R[4 + j], r2 = R[8 + j];
            const double d0 = r1 * arm[2] - r2 * arm[1];
            const double d1 = r2 * arm[0] - r0 * arm[2];
            const double d2 = r0 * arm[1] - r1 * arm[0];
            ju[j] = (fx / z * d0 - fx * cam[0] / (z * z) * d2) * w;
            jv[j] = (fy / z * d1 - fy * cam[1] / (z * z) * d2) * w;
            ju[3 + j] = (fx / z * r0 - fx * cam[0] / (z * z) * r2) * w;
            jv[3 + j] = (fy / z * r1 - fy * cam[1] / (z * z) * r2) * w;
        }
        cost += ru * ru + rv * rv;
        for (int i = 0; i < 6; ++i) {
            b[i] += ju[i] * ru + jv[i] * rv;
            for (int j = i; j < 6; ++j) A[6 * i + j] += ju[i] * ju[j] + jv[i] * jv[j];
        }
    }
    for (int i = 0; i < 6; ++i)
        for (int j = 0; j < i; ++j) A[6 * i + j] = A[6 * j + i];
    return cost;
}

/* A module object, so that setuptools builds this file as an extension; the functions above are
 * reached through ctypes (mirefine/init/kernels.py). */
static struct PyModuleDef module = {PyModuleDef_HEAD_INIT, "_ckernels",
                                    "The joint PnP's inner loops in C (called through ctypes).", -1, NULL};

PyMODINIT_FUNC PyInit__ckernels(void) { return PyModule_Create(&module); }
