"""mirefine.synth.multiview_scenes: path-traced multi-view scenes with the target's ground truth."""
import numpy as np
import torch

from mirefine.core.geometry import Cameras
from mirefine.data.bop import BopModels
from mirefine.render import MitsubaRenderer
from mirefine.synth.config import SynthConfig
from mirefine.synth.multiview_scenes import multiview_scenes


def test_scenes_hold_each_views_photograph_and_the_targets_ground_truth(lmo_dir):
    """Two views of one scene: the truth rendered with the scene's cameras covers the pixels where
    the photograph shows the (bright-coloured, unoccluded here) target, and a scene is the same when
    drawn again with the same seed."""
    models = BopModels(lmo_dir / "models")
    cfg = SynthConfig(size=64, spp=4, fill=(0.4, 0.5), clutter=0)
    (g,) = multiview_scenes(models, 1, 1, views=2, config=cfg, seed=3)
    assert g.rgb.shape == (2, 64, 64, 3) and g.rgb.dtype == np.uint8 and g.world_to_camera.shape == (2, 4, 4)
    model = models.load(1)
    with torch.no_grad():
        out = MitsubaRenderer(model, 64, 64).render(torch.as_tensor(g.model_to_world),
                                                    Cameras(g.intrinsics, g.world_to_camera))
    mask = out.mask.numpy() > 0.5
    assert np.array_equal(mask.sum((1, 2)), g.visible)           # nothing occludes it without clutter
    for k in range(2):
        assert np.allclose(g.model_to_camera(k), g.world_to_camera[k] @ g.model_to_world)
        redness = g.rgb[k, ..., 0].astype(float) - g.rgb[k, ..., 2]
        assert redness[mask[k]].mean() > redness[~mask[k]].mean() + 20       # the ape is red, the table is not
    (again,) = multiview_scenes(models, 1, 1, views=2, config=cfg, seed=3)
    assert np.allclose(again.world_to_camera, g.world_to_camera)
