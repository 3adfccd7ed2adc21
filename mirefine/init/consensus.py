"""The robust multi-view consensus of single-view pose hypotheses: what a multi-view user of another
estimator has without any renderer.

Each view of a group brings one pose of the object from some single-view method (a BOP results
CSV), carried into the group's common frame. Some are right, some are wrong (another object, a
flipped pose, a bad depth); a symmetric object's right poses may lie in different symmetric
frames. CosyPose's stage 2 (Labbe et al., ECCV 2020) makes one pose of them without looking at the
pixels: a RANSAC over the views' hypotheses, then the average of the ones that agree. Here, for
one object's hypotheses:

* **distance** between two hypotheses: their ADD, the mean distance between the model points
  that the two poses place, minimised over the model's symmetries for a symmetric object
  (``min_S ADD(A S, B)``: the same physical pose in another symmetric frame is no distance);
* **medoid**: the hypothesis within ``threshold`` (a fraction of the diameter, 0.1 as the ADD(-S)
  criterion) of most others, ties broken by the smaller summed distance to all others. It never
  uses the methods' scores (EPOS writes none; GDRNPP's are not calibrated across views);
* **consensus**: the inliers (the hypotheses within ``threshold`` of the medoid) brought into the
  medoid's symmetric frame (each one's ``S`` from its distance) and averaged
  (:func:`mirefine.core.geometry.mean_pose` about the model's centre). A group where no two
  hypotheses agree keeps the medoid alone.

The groups' other clusters are kept too (:attr:`Consensus.clusters`): the consensus of the
hypotheses the first cluster left out, and so on, so that a later stage can weigh them against
the photographs.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Mapping, Sequence

import numpy as np

from mirefine.core.errors import InputError
from mirefine.core.geometry import mean_pose

#: Two hypotheses agree when their ADD(-S) distance is at most this fraction of the diameter.
AGREEMENT = 0.1

#: Model points used for the distances (a fixed, evenly spaced subset of the vertices).
MAX_POINTS = 500


@dataclass(frozen=True)
class Cluster:
    """One cluster of agreeing hypotheses.

    Attributes:
        pose: ``(4, 4)`` the mean of its members in its medoid's symmetric frame (model to common frame).
        medoid: the key of its medoid.
        members: the keys of its hypotheses (the medoid first, then in the input's order).
        aligned: per member its pose brought into the medoid's symmetric frame.
    """

    pose: np.ndarray
    medoid: object
    members: tuple
    aligned: dict

    @property
    def support(self) -> int:
        return len(self.members)


@dataclass(frozen=True)
class Consensus:
    """The consensus of one group's hypotheses (module docstring).

    Attributes:
        pose: ``(4, 4)`` the consensus, model to the common frame: the first cluster's pose.
        clusters: every cluster, best first (most members, then the smaller summed distance of
            its medoid); the first one is the consensus. Each hypothesis is in exactly one.
        keys: the hypotheses' keys, in the input's order.
        distances: ``(N, N)`` their pairwise ADD(-S) distances, model units (mm).
        aligned: per key its pose brought into the first medoid's symmetric frame.
        threshold: the agreement threshold used, model units.
    """

    pose: np.ndarray
    clusters: tuple
    keys: tuple
    distances: np.ndarray
    aligned: dict
    threshold: float

    @property
    def medoid(self):
        return self.clusters[0].medoid

    @property
    def inliers(self) -> tuple:
        return self.clusters[0].members

    @property
    def support(self) -> int:
        """How many hypotheses the consensus rests on (1: no two agree)."""
        return self.clusters[0].support

    def record(self) -> dict:
        """The consensus as results.json records it: the medoid, the inliers and every cluster's size."""
        return {"medoid": _plain(self.medoid), "inliers": [_plain(k) for k in self.inliers],
                "support": self.support, "hypotheses": len(self.keys),
                "clusters": [c.support for c in self.clusters], "threshold_mm": float(self.threshold)}


def _plain(key):
    return key.item() if isinstance(key, np.generic) else key


def distance_points(vertices, max_points: int = MAX_POINTS) -> np.ndarray:
    """``(P, 3)`` an evenly spaced subset of ``vertices`` (at most ``max_points``) for the distances."""
    v = np.asarray(vertices, dtype=np.float64).reshape(-1, 3)
    if len(v) == 0:
        raise InputError("consensus: the model has no vertices")
    if len(v) > max_points:
        v = v[np.linspace(0, len(v) - 1, max_points).round().astype(np.int64)]
    return v


def pose_distances(poses, points, symmetries=None) -> tuple[np.ndarray, np.ndarray]:
    """Pairwise ``(N, N)`` ADD distances of ``poses`` ``(N, 4, 4)`` over ``points`` ``(P, 3)``,
    each minimised over ``symmetries`` ``(S, 4, 4)`` (identity first; None: none), and ``(N, N)``
    the index of the symmetry ``S`` that attains it: ``d[a, b] = ADD(poses[a] @ S, poses[b])``."""
    T = np.asarray(poses, dtype=np.float64).reshape(-1, 4, 4)
    syms = np.eye(4)[None] if symmetries is None or len(symmetries) == 0 else np.asarray(symmetries, np.float64)
    X = np.asarray(points, dtype=np.float64)
    placed = np.einsum("nij,pj->npi", T[:, :3, :3], X) + T[:, None, :3, 3]                  # (N, P, 3)
    sym_points = np.einsum("sij,pj->spi", syms[:, :3, :3], X) + syms[:, None, :3, 3]          # (S, P, 3)
    d = np.empty((len(T), len(T), len(syms)))
    for s in range(len(syms)):                                 # one symmetry at a time: (N, N, P) at most
        placed_s = np.einsum("nij,pj->npi", T[:, :3, :3], sym_points[s]) + T[:, None, :3, 3]
        d[:, :, s] = np.linalg.norm(placed_s[:, None] - placed[None], axis=-1).mean(-1)
    best = d.argmin(-1)
    return np.take_along_axis(d, best[..., None], -1)[..., 0], best


def robust_consensus(hypotheses: Mapping | Sequence, vertices, diameter: float, symmetries=None,
                     centre=(0.0, 0.0, 0.0), threshold: float = AGREEMENT) -> Consensus:
    """The robust consensus (module docstring) of ``hypotheses``: ``{key: (4, 4)}`` (or a
    sequence, keyed by position) model-to-common-frame poses of one object; ``vertices`` its model
    points, ``diameter`` its diameter, ``symmetries`` ``(S, 4, 4)`` its symmetry transforms
    (identity first) or None, ``centre`` the model point the average is taken about (the box
    centre); ``threshold`` a fraction of the diameter."""
    items = dict(hypotheses) if isinstance(hypotheses, Mapping) else dict(enumerate(hypotheses))
    if not items:
        raise InputError("consensus: no hypotheses (expected at least one pose)")
    keys = tuple(items)
    poses = np.stack([np.asarray(items[k], dtype=np.float64) for k in keys])
    if poses.shape[1:] != (4, 4) or not np.isfinite(poses).all():
        bad = [k for k, P in zip(keys, poses) if not np.isfinite(P).all()]
        raise InputError(f"consensus: hypotheses must be finite (4, 4) poses; not finite: {bad}")
    if not (np.isfinite(diameter) and diameter > 0):
        raise InputError(f"consensus: the diameter must be > 0, got {diameter!r}")
    if not (np.isfinite(threshold) and threshold > 0):
        raise InputError(f"consensus: threshold must be a fraction of the diameter > 0, got {threshold!r}")
    symmetries = None if symmetries is None or len(symmetries) <= 1 else np.asarray(symmetries, np.float64)
    distances, which = pose_distances(poses, distance_points(vertices), symmetries)
    distances = np.minimum(distances, distances.T)            # exact symmetry against rounding
    limit = threshold * diameter
    left, clusters, first_aligned = list(range(len(keys))), [], None
    while left:
        sub = distances[np.ix_(left, left)]
        support = (sub <= limit).sum(1)
        medoid = left[int(np.lexsort((sub.sum(1), -support))[0])]
        members = [medoid] + [j for j in left if j != medoid and distances[medoid, j] <= limit]
        aligned = {j: poses[j] if symmetries is None else poses[j] @ symmetries[which[j, medoid]] for j in members}
        pose = aligned[medoid] if len(members) == 1 else mean_pose([aligned[j] for j in members], centre=centre)
        clusters.append(Cluster(pose, keys[medoid], tuple(keys[j] for j in members),
                                {keys[j]: aligned[j] for j in members}))
        if first_aligned is None:
            first_aligned = {keys[j]: (poses[j] if symmetries is None else poses[j] @ symmetries[which[j, medoid]])
                             for j in range(len(keys))}
        left = [j for j in left if j not in members]
    return Consensus(clusters[0].pose, tuple(clusters), keys, distances, first_aligned, float(limit))


def reprojection_fusion(cluster: Cluster, intrinsics: Mapping, world_to_camera: Mapping, vertices,
                        centre=(0.0, 0.0, 0.0), points: int = 200, iterations: int = 20) -> np.ndarray:
    """``(4, 4)`` the pose (model to the common frame) whose projection in every inlier's view
    best matches that inlier's own projection of the model: Levenberg-Marquardt
    (:func:`mirefine.init.pose_lm.local_optimization`) on the reprojection differences of
    ``points`` model vertices, every view weighted alike, from the consensus's mean.

    A single-view estimate fixes the object's position across its line of sight to a pixel or two
    and its depth far worse; the mean of 3D poses carries each view's depth error into the
    others' image planes, whereas matching the projections lets each view's depth be fixed by the
    others' lateral evidence (triangulation). ``cluster``: a :class:`Cluster` of
    :func:`robust_consensus` (e.g. ``consensus.clusters[0]``); ``intrinsics``/``world_to_camera``:
    per key the view's 3x3 matrix and ``(4, 4)`` camera. A cluster of one keeps its pose."""
    from mirefine.init.correspondence_group import CorrespondenceGroup
    from mirefine.init.pose_lm import local_optimization

    keys = tuple(cluster.members)
    if len(keys) < 2:
        return np.asarray(cluster.pose, dtype=np.float64).copy()
    X = distance_points(vertices, points)
    xyz, uv, view, K, w2c = [], [], [], [], []
    for s, k in enumerate(keys):
        M = np.asarray(world_to_camera[k], np.float64) @ cluster.aligned[k]
        Kk = np.asarray(intrinsics[k], np.float64)
        cam = X @ M[:3, :3].T + M[:3, 3]
        if not (cam[:, 2] > 0).all():
            continue
        xyz.append(X)
        uv.append(np.stack([Kk[0, 0] * cam[:, 0] / cam[:, 2] + Kk[0, 2], Kk[1, 1] * cam[:, 1] / cam[:, 2] + Kk[1, 2]], 1))
        view.append(np.full(len(X), len(K)))
        K.append(Kk)
        w2c.append(np.asarray(world_to_camera[k], np.float64))
    if len(K) < 2:
        return np.asarray(cluster.pose, dtype=np.float64).copy()
    g = CorrespondenceGroup(np.concatenate(xyz), np.concatenate(uv), np.concatenate(view), np.stack(K),
                            np.stack(w2c), np.arange(len(K)))
    start = mean_pose([cluster.aligned[k] for k in keys], centre=centre)
    return local_optimization(g, start, thr=1e9, rounds=1, centre_model=np.asarray(centre, np.float64),
                              max_iterations=iterations)
