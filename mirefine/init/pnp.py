"""Per-view initial pose: EPnP inside RANSAC on the dense NOCS correspondences, then
Levenberg-Marquardt on the inliers (OpenCV).

The search is coarse to fine. RANSAC draws its hypotheses and scores them on a seeded subsample
of the correspondences (``search_points``) at a loose threshold (``search_error``): a dense map
has far more points than a hypothesis needs to be told right from wrong, and at the loose
threshold a mostly right prediction has enough inliers for RANSAC's adaptive stop to end the
search after a few iterations. The pose it finds is then refined on every correspondence within
the tight threshold (``reprojection_error``), re-selecting the inliers each round. On corrupted
synthetic predictions this takes half the time of RANSAC over all points at the tight threshold,
with the same success and more precise poses (docs/benchmarks.md, ``pnp_search``).

Every pixel of the predicted mask is a 2D point at its centre (OpenCV convention); its
predicted NOCS, de-normalized with the model's box, is the 3D model point.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mirefine.core.errors import InputError
from mirefine.core.geometry import Intrinsics
from mirefine.models import ObjectModel


#: A subsampled search needs this many points, and this many inliers among them, for a pose
#: that is not a minimal sample's (EPnP solves from 4-5); ``min_inliers`` counts the final inliers
#: on all correspondences.
MIN_SEARCH_POINTS = 20
MIN_SEARCH_INLIERS = 8


@dataclass(frozen=True)
class PnPConfig:
    """Settings of the dense PnP.

    Attributes:
        reprojection_error: inlier threshold in pixels of the refinement (and of the RANSAC
            search when ``search_points`` is 0).
        iterations: RANSAC iterations (at most; RANSAC stops once ``confidence`` is reached).
        confidence: RANSAC confidence.
        search_points: RANSAC draws and scores its hypotheses on a seeded subsample of at most
            this many correspondences, at ``search_error``; then ``refine_rounds`` rounds of
            Levenberg-Marquardt on all correspondences within ``reprojection_error``. 0: the
            earlier search, RANSAC on all correspondences at ``reprojection_error`` and one
            Levenberg-Marquardt on its inliers (``refine`` applies to it only).
        search_error: RANSAC's inlier threshold in pixels during a subsampled search.
        refine_rounds: Levenberg-Marquardt rounds after a subsampled search, each on the
            correspondences within ``reprojection_error`` of the pose before it.
        min_points: fewer mask pixels than this: the view fails ("too few points").
        min_inliers: fewer inliers than this: the view fails ("no consensus"); after a
            subsampled search, the inliers on all correspondences at the final pose.
        max_points: correspondences are subsampled (seeded) to at most this many.
        refine: run ``cv2.solvePnPRefineLM`` on the inliers of the search over all
            correspondences (``search_points`` 0).
        seed: seeds the subsampling and OpenCV's RNG (which RANSAC draws from).
    """

    reprojection_error: float = 3.0
    iterations: int = 200
    confidence: float = 0.999
    search_points: int = 600
    search_error: float = 5.0
    refine_rounds: int = 2
    min_points: int = 20
    min_inliers: int = 12
    max_points: int = 4000
    refine: bool = True
    seed: int = 0

    def __post_init__(self):
        for name in ("reprojection_error", "search_error"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and np.isfinite(v) and v > 0):
                raise InputError(f"PnPConfig.{name} must be a number of pixels > 0, got {v!r}")
        for name, low in (("iterations", 1), ("refine_rounds", 1), ("min_points", 4),
                          ("min_inliers", 4), ("max_points", 4)):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < low:
                raise InputError(f"PnPConfig.{name} must be an integer >= {low}, got {v!r}")
        v = self.search_points
        if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or not (v == 0 or v >= MIN_SEARCH_POINTS):
            raise InputError(f"PnPConfig.search_points must be 0 or an integer >= {MIN_SEARCH_POINTS}, got {v!r}")
        if not 0 < self.confidence < 1:
            raise InputError(f"PnPConfig.confidence must be in (0, 1), got {self.confidence!r}")


@dataclass(frozen=True)
class PnPResult:
    """Outcome of one view's PnP.

    Attributes:
        pose: ``(4, 4)`` model-to-camera, or None on failure.
        reason: empty on success, else why it failed.
        points, inliers: correspondences used, and the inliers (after a subsampled search those
            within ``reprojection_error`` at ``pose``; else RANSAC's).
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
    search = np.arange(len(uv))
    if 0 < config.search_points < len(uv):
        search = np.sort(rng.choice(len(uv), config.search_points, replace=False))
    subsampled = config.search_points > 0
    try:
        found, rvec, tvec, inliers = cv2.solvePnPRansac(
            xyz[search], uv[search], K, None, iterationsCount=config.iterations,
            reprojectionError=config.search_error if subsampled else config.reprojection_error,
            confidence=config.confidence, flags=cv2.SOLVEPNP_EPNP)
    except cv2.error as exc:
        return PnPResult(None, f"OpenCV failed: {exc.msg if hasattr(exc, 'msg') else exc}", len(uv), 0, float("nan"))
    n_in = 0 if inliers is None else len(inliers)
    need = MIN_SEARCH_INLIERS if subsampled else config.min_inliers
    if not found or n_in < need:
        where = f" of {len(search)} searched" if subsampled else ""
        return PnPResult(None, f"no consensus ({n_in} inliers{where} < {need})", len(uv), n_in, float("nan"))

    def within(rvec, tvec):
        """The reprojection errors at the pose, the correspondences within the threshold, and the
        failure when they are too few (else None)."""
        e = _reprojection_errors(xyz, uv, rvec, tvec, K)
        idx = np.flatnonzero(e < config.reprojection_error)
        failed = None if len(idx) >= config.min_inliers else PnPResult(
            None, f"no consensus ({len(idx)} inliers within {config.reprojection_error} px < {config.min_inliers})",
            len(uv), len(idx), float("nan"))
        return e, idx, failed

    if subsampled:
        for _ in range(config.refine_rounds):
            if not (np.all(np.isfinite(rvec)) and np.all(np.isfinite(tvec))):
                break
            _, idx, failed = within(rvec, tvec)
            if failed:
                return failed
            rvec, tvec = cv2.solvePnPRefineLM(xyz[idx], uv[idx], K, None, rvec, tvec)
    else:
        idx = inliers[:, 0]
        if config.refine:
            rvec, tvec = cv2.solvePnPRefineLM(xyz[idx], uv[idx], K, None, rvec, tvec)
    R = cv2.Rodrigues(rvec)[0]
    t = tvec.reshape(3)
    if not (np.all(np.isfinite(R)) and np.all(np.isfinite(t))):
        return PnPResult(None, "non-finite solution", len(uv), n_in, float("nan"))
    if t[2] <= 0:
        return PnPResult(None, f"object behind the camera (t_z = {t[2]:.1f})", len(uv), n_in, float("nan"))
    if subsampled:                  # the final inliers: within the threshold of the final pose
        e, idx, failed = within(rvec, tvec)
        if failed:
            return failed
        rmse = float(np.sqrt(np.mean(e[idx] ** 2)))
    else:
        rmse = float(np.sqrt((_reprojection_errors(xyz[idx], uv[idx], rvec, tvec, K) ** 2).mean()))
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = t
    return PnPResult(T, "", len(uv), len(idx), rmse)


def _reprojection_errors(xyz, uv, rvec, tvec, K) -> np.ndarray:
    """Per correspondence the distance in pixels between its pixel and its model point projected."""
    import cv2

    proj, _ = cv2.projectPoints(xyz, rvec, tvec, K, None)
    return np.linalg.norm(proj[:, 0] - uv, axis=1)
