"""mirefine.render.integrator: ``mi.render`` through the batch film gives the renderer's image."""
import numpy as np
import pytest

from mirefine.core.geometry import Intrinsics
from mirefine.render import MitsubaRenderer
from tests.helpers import centred_pose, ring_cameras


@pytest.fixture(scope="module")
def renderer_small(default_model):
    return MitsubaRenderer(default_model, 96, 72)


def test_mi_render_through_the_batch_film_gives_the_same_image(default_model, renderer_small, mi):
    """``mi.render`` of the scene (batch sensor film, box filter, integrator's own rays) matches
    the torch bridge's render, so the scene is a valid Mitsuba scene in its own right."""
    cams = ring_cameras(Intrinsics(151.0, 171.5, 47.2, 36.1, 96, 72), 2, seed=7)
    out = renderer_small.render(centred_pose(default_model), cams)   # sets views and vertices
    scene = renderer_small._scene(2)[0]
    image = np.asarray(mi.render(scene, spp=1))                      # (H, V*W, 6): RGB, A, depth, prim
    assert image.shape == (72, 2 * 96, 6)
    tiles = image.reshape(72, 2, 96, 6).transpose(1, 0, 2, 3)
    np.testing.assert_allclose(tiles[..., :3], out.nocs.numpy(), atol=1e-6)
    np.testing.assert_allclose(tiles[..., 3], out.mask.numpy(), atol=1e-6)
    np.testing.assert_allclose(tiles[..., 4], out.depth.numpy(), rtol=1e-6, atol=1e-4)
    np.testing.assert_array_equal(tiles[..., 5], out.prim.numpy())
