"""Differentiable rendering of NOCS, masks and depth (Mitsuba 3 + Dr.Jit, bridged to torch)."""
from mirefine.render.renderer import DEFAULT_SIZE, MitsubaRenderer, RenderOutput
from mirefine.render.variant import DEFAULT_VARIANT, use_variant

__all__ = ["DEFAULT_SIZE", "DEFAULT_VARIANT", "MitsubaRenderer", "RenderOutput", "use_variant"]
