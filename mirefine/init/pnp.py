"""Per-view initial pose: EPnP inside RANSAC on the dense NOCS correspondences, then
Levenberg-Marquardt on the inliers (OpenCV).

Every pixel of the predicted mask is a 2D point at its centre (OpenCV convention); its
predicted NOCS, de-normalized with the model's box, is the 3D model point.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mirefine.core.errors import InputError
from mirefine.core.geometry import Intrinsics
from mirefine.models import ObjectModel


@dataclass(frozen=True)
class PnPConfig:
    """Settings of the dense PnP.

    Attributes:
        reprojection_error: RANSAC inlier threshold in pixels.
        iterations: RANSAC iterations.
        confidence: RANSAC confidence.
        min_points: fewer mask pixels than this: the view fails ("too few points").
        min_inliers: fewer RANSAC inliers than this: the view fails ("no consensus").
        max_points: correspondences are subsampled (seeded) to at most this many.
        refine: run ``cv2.solvePnPRefineLM`` on the inliers.
        seed: seeds the subsampling and OpenCV's RNG (which RANSAC draws from).
    """

    reprojection_error: float = 3.0
    iterations: int = 200
    confidence: float = 0.999
    min_points: int = 20
    min_inliers: int = 12
    max_points: int = 4000
    refine: bool = True
    seed: int = 0


@dataclass(frozen=True)
class PnPResult:
    """Outcome of one view's PnP.

    Attributes:
        pose: ``(4, 4)`` model-to-camera, or None on failure.
        reason: empty on success, else why it failed.
        points, inliers: correspondences used and RANSAC inliers.
        reprojection_rmse: RMS reprojection error of the inliers, px (nan on failure).
    """

    pose: np.ndarray | None
    reason: str
    points: int
    inliers: int
    reprojection_rmse: float

    @property
    def ok(self) -> bool:
        return self.pose is not None


def correspondences(nocs: np.ndarray, mask: np.ndarray, model: ObjectModel):
    """``(N, 2)`` pixel centres and ``(N, 3)`` model points of the masked pixels."""
    rows, cols = np.nonzero(mask)
    uv = np.stack([cols, rows], -1).astype(np.float64)
    xyz = model.from_nocs(nocs[rows, cols].astype(np.float64))
    return uv, xyz


def checked_correspondences(nocs, mask, model: ObjectModel, intrinsics: Intrinsics, where: str = ""):
    """:func:`correspondences` of the finite model points, after checking the maps' shapes
    against each other and the intrinsics (errors start with ``where``, e.g. ``"view 2: "``)."""
    nocs = np.asarray(nocs)
    mask = np.asarray(mask, dtype=bool)
    if nocs.shape != mask.shape + (3,):
        raise InputError(f"{where}nocs must have shape {mask.shape + (3,)} (the mask's, plus 3), got {nocs.shape}")
    if (mask.shape[1], mask.shape[0]) != intrinsics.size:
        raise InputError(f"{where}mask is {mask.shape[1]}x{mask.shape[0]} but the intrinsics are for "
                         f"{intrinsics.width}x{intrinsics.height}")
    uv, xyz = correspondences(nocs, mask, model)
    ok = np.all(np.isfinite(xyz), axis=1)
    return uv[ok], xyz[ok]


def pnp_from_nocs(nocs, mask, model: ObjectModel, intrinsics: Intrinsics,
                  config: PnPConfig = PnPConfig()) -> PnPResult:
    """Estimate the model-to-camera pose of one view from its predicted NOCS map and mask.

    Never raises for a view that cannot be solved: the result says why (``reason``).
    """
    import cv2

    uv, xyz = checked_correspondences(nocs, mask, model, intrinsics)
    n = len(uv)
    if n < config.min_points:
        return PnPResult(None, f"too few points ({n} < {config.min_points})", n, 0, float("nan"))
    rng = np.random.default_rng(config.seed)
    if n > config.max_points:
        pick = rng.choice(n, config.max_points, replace=False)
        uv, xyz = uv[pick], xyz[pick]
    K = intrinsics.matrix
    cv2.setRNGSeed(int(config.seed))
    try:
        found, rvec, tvec, inliers = cv2.solvePnPRansac(
            xyz, uv, K, None, iterationsCount=config.iterations, reprojectionError=config.reprojection_error,
            confidence=config.confidence, flags=cv2.SOLVEPNP_EPNP)
    except cv2.error as exc:
        return PnPResult(None, f"OpenCV failed: {exc.msg if hasattr(exc, 'msg') else exc}", len(uv), 0, float("nan"))
    n_in = 0 if inliers is None else len(inliers)
    if not found or n_in < config.min_inliers:
        return PnPResult(None, f"no consensus ({n_in} inliers < {config.min_inliers})", len(uv), n_in, float("nan"))
    idx = inliers[:, 0]
    if config.refine:
        rvec, tvec = cv2.solvePnPRefineLM(xyz[idx], uv[idx], K, None, rvec, tvec)
    R = cv2.Rodrigues(rvec)[0]
    t = tvec.reshape(3)
    if not (np.all(np.isfinite(R)) and np.all(np.isfinite(t))):
        return PnPResult(None, "non-finite solution", len(uv), n_in, float("nan"))
    if t[2] <= 0:
        return PnPResult(None, f"object behind the camera (t_z = {t[2]:.1f})", len(uv), n_in, float("nan"))
    proj, _ = cv2.projectPoints(xyz[idx], rvec, tvec, K, None)
    rmse = float(np.sqrt(((proj[:, 0] - uv[idx]) ** 2).sum(1).mean()))
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = t
    return PnPResult(T, "", len(uv), n_in, rmse)
