"""Synthetic multi-view scenes for the image terms: one path-traced table scene (the target, other
objects around it, a textured table, a point light and an environment) seen by several cameras,
each under its own lighting, with the target's ground truth.

They are the validation set on which the image loss's settings are chosen (the real LM-O frames
only report): the photographs come from Mitsuba's path tracer (shading, shadows, specular
highlights, the clutter's occlusions), so they differ from what the image terms model (a
silhouette and two colour distributions). The scenes are the training crops' scenes
(:class:`mirefine.synth.training_crops.SynthGenerator`) rendered at a larger size, with the target
filling a third or so of the image, as in LM-O's photographs.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mirefine.core.geometry import Intrinsics, invert_rigid
from mirefine.synth.config import SynthConfig

#: The scenes' defaults: 320 px images, the target spanning 25-45% of them, 3 other objects.
SCENE_CONFIG = SynthConfig(size=320, spp=16, fill=(0.25, 0.45), distance=(500.0, 1000.0), clutter=3,
                           elevation_deg=(15.0, 70.0), look_jitter=0.3, auto_exposure=(0.7, 1.0))


@dataclass(frozen=True, eq=False)
class SyntheticGroup:
    """One scene seen by ``V`` cameras.

    Attributes:
        obj_id: the target.
        rgb: ``(V, H, W, 3)`` uint8 photographs.
        intrinsics: per view its :class:`Intrinsics`.
        world_to_camera: ``(V, 4, 4)`` cameras in the scene's (table's) frame, model units.
        model_to_world: ``(4, 4)`` the target's ground truth in that frame.
        visible: ``(V,)`` the target's visible pixels per view (after the clutter's occlusions).
    """

    obj_id: int
    rgb: np.ndarray
    intrinsics: tuple
    world_to_camera: np.ndarray
    model_to_world: np.ndarray
    visible: np.ndarray

    def model_to_camera(self, k: int) -> np.ndarray:
        return self.world_to_camera[k] @ self.model_to_world


def multiview_scenes(models, obj_id: int, count: int, views: int = 4, config: SynthConfig = SCENE_CONFIG,
                     seed: int = 0, backgrounds=None, distractor_models=None) -> list[SyntheticGroup]:
    """``count`` scenes of ``obj_id`` (a :class:`mirefine.data.bop.BopModels` object), each seen by
    ``views`` cameras; scene ``k`` is drawn from ``default_rng([seed, obj_id, k])``.
    ``backgrounds``, ``distractor_models``: as :class:`mirefine.synth.training_crops.SynthGenerator`'s."""
    from mirefine.synth.training_crops import SynthGenerator

    gen = SynthGenerator(models, obj_id, config, seed=seed, backgrounds=backgrounds, distractor_models=distractor_models)
    model_to_world = gen.table_from_model
    out = []
    for k in range(count):
        shots = gen.render_group(np.random.default_rng([seed, obj_id, k]), views)
        out.append(SyntheticGroup(
            obj_id, np.stack([s[0] for s in shots]), tuple(Intrinsics.from_matrix(s[4], config.size, config.size)
                                                           for s in shots),
            np.stack([s[3] @ invert_rigid(model_to_world) for s in shots]), model_to_world.copy(),
            np.array([int(s[2].sum()) for s in shots])))
    return out
