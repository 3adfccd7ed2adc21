"""Starting poses with the errors of a single-view RGB pose estimator, made from the ground truth:
the benchmark input of the image-only refinement (which starts from another method's poses).

Single-view RGB estimators (CosyPose, MegaPose, FoundationPose, ... through their BOP results)
err in a typical way: a few degrees of rotation, a few millimetres sideways, much more in depth
(depth is what one image measures worst), and part of the error is the same in every view of an
object (a biased pose of the object, from its texture, symmetry or the training data), which
averaging the views cannot remove. :class:`EstimatorErrors` models exactly that, in the object's
own units (fractions of its diameter), so one setting fits every object:

* a **shared bias** per object instance, the same in every view: the model-frame transform
  ``B = [R_b, t_b]``, ``R_b`` a rotation by ``|N(0, bias_rotation_deg)|`` about a random axis
  through the object's centre, ``t_b ~ N(0, bias_translation)`` per model axis;
* per view, in that view's camera: a rotation by ``|N(0, rotation_deg)|`` about a random axis
  through the object's centre, a lateral shift ``N(0, lateral)`` in x and y and a depth error
  ``N(0, depth)`` along the camera's z.

The estimate of a view is ``E_view @ T_gt @ B`` (``E_view`` about the object's centre in the
camera). ``scale`` multiplies every magnitude (the benchmark's 0.5x / 1x / 2x sweep).

The defaults are calibrated so that on the 50 shared LM-O frames (one bias per object and seed,
random 4-view groups) the starts' mean ADD(-S) success over the 8 objects lies between 0.25 and
0.35 and that of the consensus of a group's starts (:func:`mirefine.core.geometry.mean_pose` in the
common frame, carried into every view) between 0.35 and 0.50, what a multi-view user of such an
estimator has for free; docs/benchmarks.md (image_lmo) has the measured values.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mirefine.core.errors import ConfigError
from mirefine.core.rotations import axis_angle_to_matrix


@dataclass(frozen=True)
class EstimatorErrors:
    """The error model (module docstring).

    Attributes:
        rotation_deg: per-view rotation error, degrees (the std of its angle).
        lateral: per-view sideways error in the camera (x and y), fraction of the diameter (std).
        depth: per-view error along the camera's z, fraction of the diameter (std).
        bias_rotation_deg: the shared bias's rotation, degrees (std of its angle).
        bias_translation: the shared bias's translation per model axis, fraction of the diameter (std).
        scale: a factor on every magnitude.
    """

    rotation_deg: float = 7.0
    lateral: float = 0.03
    depth: float = 0.2
    bias_rotation_deg: float = 5.5
    bias_translation: float = 0.065
    scale: float = 1.0

    def __post_init__(self):
        for name in ("rotation_deg", "lateral", "depth", "bias_rotation_deg", "bias_translation", "scale"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value >= 0):
                raise ConfigError("EstimatorErrors", name, f"must be a finite number >= 0, got {value!r}")

    def bias(self, rng: np.random.Generator, centre, diameter: float) -> np.ndarray:
        """One object instance's shared model-frame bias ``(4, 4)``."""
        s = self.scale
        return _about(_random_rotation(rng, s * self.bias_rotation_deg), centre,
                      rng.normal(0.0, s * self.bias_translation * diameter, 3))

    def view_error(self, rng: np.random.Generator, centre_camera, diameter: float) -> np.ndarray:
        """One view's camera-frame error ``(4, 4)`` about the object's centre in that camera."""
        s = self.scale
        shift = np.array([rng.normal(0.0, s * self.lateral * diameter), rng.normal(0.0, s * self.lateral * diameter),
                          rng.normal(0.0, s * self.depth * diameter)])
        return _about(_random_rotation(rng, s * self.rotation_deg), centre_camera, shift)

    def estimates(self, gt_poses: dict, centre, diameter: float, rng: np.random.Generator) -> dict:
        """``{key: (4, 4)}`` estimates of one object instance seen in the views ``gt_poses``
        (``{key: model-to-camera (4, 4)}``): one shared bias, one error per view."""
        centre = np.asarray(centre, dtype=np.float64)
        B = self.bias(rng, centre, diameter)
        out = {}
        for key, T in gt_poses.items():
            T = np.asarray(T, dtype=np.float64)
            c_cam = T[:3, :3] @ centre + T[:3, 3]
            out[key] = self.view_error(rng, c_cam, diameter) @ T @ B
        return out


def _random_rotation(rng: np.random.Generator, std_deg: float) -> np.ndarray:
    axis = rng.normal(size=3)
    axis /= np.linalg.norm(axis)
    return axis_angle_to_matrix(axis * np.deg2rad(abs(rng.normal(0.0, std_deg))))


def _about(R: np.ndarray, centre, shift) -> np.ndarray:
    """``[R, (I - R) c + shift]``: rotate about ``c``, then shift."""
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = np.asarray(centre) - R @ np.asarray(centre) + np.asarray(shift)
    return T


@dataclass(frozen=True)
class PeerErrors:
    """Starting poses with the failure modes of a real single-view method on cluttered, occluded
    photographs (the peers' CSVs), for synthetic validation: per view, independently,

    * ``right`` (probability): :class:`EstimatorErrors` at ``right_scale`` (a few degrees and
      percent of the diameter, most of it in depth, part of it shared by the views);
    * ``flip``: the right pose turned by 180 degrees about one of the model's box axes through its
      centre (a front/back or upside-down confusion), then as ``right``;
    * ``wrong``: a pose of another place: rotated by 30-180 degrees about a random axis and
      shifted by 0.3-1 diameter (another object taken for the target);
    * ``missing`` (the rest): no estimate.

    A symmetric object's right and flipped poses are each put in a random symmetric frame (the
    same physical pose: what a method trained with symmetry-aware losses writes).
    """

    right: float = 0.7
    flip: float = 0.1
    wrong: float = 0.1
    right_scale: float = 0.5

    def __post_init__(self):
        for name in ("right", "flip", "wrong", "right_scale"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value >= 0):
                raise ConfigError("PeerErrors", name, f"must be a finite number >= 0, got {value!r}")
        if self.right + self.flip + self.wrong > 1 + 1e-9:
            raise ConfigError("PeerErrors", "right", "right + flip + wrong must be at most 1 (the rest is missing)")

    def estimates(self, gt_poses: dict, centre, diameter: float, rng: np.random.Generator,
                  symmetries=None) -> tuple[dict, dict]:
        """``({key: (4, 4)}, {key: kind})``: the estimates of one object instance seen in the views
        ``gt_poses`` (``{key: model-to-camera}``; a missing view has no entry) and each view's kind
        (``right``, ``flip``, ``wrong`` or ``missing``)."""
        centre = np.asarray(centre, dtype=np.float64)
        right = EstimatorErrors(scale=self.right_scale).estimates(gt_poses, centre, diameter, rng)
        out, kinds = {}, {}
        for key, T in gt_poses.items():
            T = np.asarray(T, dtype=np.float64)
            u = rng.uniform()
            if u < self.right:
                kind, P = "right", right[key]
            elif u < self.right + self.flip:
                axis = np.eye(3)[rng.integers(3)]
                kind, P = "flip", right[key] @ _about(axis_angle_to_matrix(np.pi * axis), centre, np.zeros(3))
            elif u < self.right + self.flip + self.wrong:
                R = _random_rotation_between(rng, 30.0, 180.0)
                shift = _random_direction(rng) * rng.uniform(0.3, 1.0) * diameter
                c_cam = T[:3, :3] @ centre + T[:3, 3]
                kind, P = "wrong", _about(R, c_cam, shift) @ T
            else:
                kinds[key] = "missing"
                continue
            if symmetries is not None and len(symmetries) > 1 and kind != "wrong":
                P = P @ np.asarray(symmetries)[rng.integers(len(symmetries))]
            out[key], kinds[key] = P, kind
        return out, kinds


def _random_direction(rng: np.random.Generator) -> np.ndarray:
    v = rng.normal(size=3)
    return v / np.linalg.norm(v)


def _random_rotation_between(rng: np.random.Generator, low_deg: float, high_deg: float) -> np.ndarray:
    return axis_angle_to_matrix(_random_direction(rng) * np.deg2rad(rng.uniform(low_deg, high_deg)))
