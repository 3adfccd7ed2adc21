"""The renderer backends in one registry: the names the refiner's config and the CLI accept, and
how each backend is built. Both backends take an object model and a render size and answer
``render(model_to_world, cameras) -> RenderOutput`` (:class:`mirefine.render.renderer.RenderOutput`)."""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

from mirefine.core.errors import InputError


@dataclass(frozen=True)
class Backend:
    """One renderer backend: its ``name``, a one-line ``description`` (the CLI's help) and
    ``build(model, width, height, variant, softras)``, which returns the renderer."""

    name: str
    description: str
    build: Callable


def _mitsuba(model, width, height, variant=None, softras=None):
    from mirefine.render.renderer import MitsubaRenderer

    return MitsubaRenderer(model, width, height, variant=variant)


def _softras(model, width, height, variant=None, softras=None):
    from mirefine.render.softras import SoftRasConfig, SoftRasRenderer

    return SoftRasRenderer(model, width, height, SoftRasConfig() if softras is None else softras)


#: The backends by name; the first is the default.
BACKENDS = {b.name: b for b in (
    Backend("mitsuba", "Mitsuba 3 through Dr.Jit's LLVM backend (the default)", _mitsuba),
    Backend("softras", "the PyTorch soft-rasterizer baseline (SoftRas, as the paper compared)", _softras),
)}
#: Their names, for ``choices`` and checks.
BACKEND_NAMES = tuple(BACKENDS)


def make_renderer(backend: str, model, width: int, height: int, variant: str | None = None, softras=None):
    """The renderer of ``backend`` for ``model`` at ``width x height``; ``variant``: the Mitsuba
    variant (Mitsuba only); ``softras``: a :class:`mirefine.render.softras.SoftRasConfig` (soft
    rasterizer only)."""
    if backend not in BACKENDS:
        raise InputError(f"renderer backend must be one of {BACKEND_NAMES}, got {backend!r}")
    return BACKENDS[backend].build(model, width, height, variant=variant, softras=softras)
