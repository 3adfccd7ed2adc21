"""mirefine: multi-view 6-DoF object pose refinement with a differentiable Mitsuba 3 renderer.

Importing the package changes no global state: no Mitsuba variant is selected and torch's
thread count is left alone. See :func:`mirefine.render.use_variant` and
:func:`mirefine.core.threads.torch_threads`.
"""
__version__ = "0.1.0"
