"""mirefine.render.backends: one registry of the renderer backends, used by the config and the CLI."""
import numpy as np
import pytest

from mirefine.core.errors import InputError
from mirefine.render.backends import BACKEND_NAMES, BACKENDS, make_renderer
from mirefine.render.renderer import MitsubaRenderer
from mirefine.render.softras import SoftRasConfig, SoftRasRenderer


def test_the_registry_builds_each_backend(default_model):
    assert BACKEND_NAMES == ("mitsuba", "softras") and BACKEND_NAMES[0] == "mitsuba"
    assert all(b.description for b in BACKENDS.values())
    small = default_model.decimated(200)
    assert isinstance(make_renderer("mitsuba", small, 32, 24), MitsubaRenderer)
    soft = make_renderer("softras", small, 32, 24, softras=SoftRasConfig(sigma=0.1))
    assert isinstance(soft, SoftRasRenderer) and soft.config.sigma == 0.1 and (soft.width, soft.height) == (32, 24)


def test_both_backends_render_the_same_silhouette(default_model):
    from mirefine.core.geometry import Cameras, Intrinsics, look_at

    small = default_model.decimated(300)
    cams = Cameras((Intrinsics(60.0, 60.0, 15.5, 15.5, 32, 32),), look_at([0, -400, 0], small.center, up=(0, 0, 1))[None])
    masks = [make_renderer(name, small, 32, 32).render(np.eye(4), cams).mask[0].detach().numpy() > 0.5
             for name in BACKEND_NAMES]
    assert masks[0].sum() > 50 and (masks[0] & masks[1]).sum() / (masks[0] | masks[1]).sum() > 0.9


def test_an_unknown_backend_is_named():
    with pytest.raises(InputError, match=r"renderer backend must be one of \('mitsuba', 'softras'\), got 'opengl'"):
        make_renderer("opengl", None, 8, 8)
