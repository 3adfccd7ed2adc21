"""Torch-facing differentiable NOCS / mask / depth renderer on Mitsuba 3 (the PyTorch bridge).

    renderer = MitsubaRenderer(model, width=128, height=128)
    out = renderer.render(T_world_model, cameras)       # T: torch (4, 4), may require grad
    loss = (out.nocs - target).abs().mul(out.mask[..., None]).sum()
    loss.backward()                                     # gradients reach T through dr.wrap

The object is moved, not the cameras: the posed vertices ``T_world_model @ v`` are computed in
torch and handed to Dr.Jit (``dr.wrap``), which writes them to the mesh, renders all views in
one launch and, on ``backward``, returns d(loss)/d(vertices) to torch. Mitsuba's supported
gradient path is geometry; sensor-parameter gradients are incomplete.
"""
from __future__ import annotations

import atexit
import weakref
from dataclasses import dataclass

import numpy as np

from mirefine.core.errors import InputError
from mirefine.core.geometry import Cameras, as_rigid
from mirefine.models import ObjectModel
from mirefine.render.scene import OBJECT_KEY, build_scene

#: Render resolution of the paper (crops are resampled to it).
DEFAULT_SIZE = 128
#: The largest image a render holds: a side, and all views' pixels together (Dr.Jit's arrays hold
#: five channels per pixel; 2^26 pixels are 1.3 GB of them).
MAX_SIDE = 16384
MAX_PIXELS = 1 << 26


def check_image_size(width, height, views: int = 1) -> None:
    """Raise :class:`InputError` unless ``views`` images of ``width x height`` pixels fit one render."""
    for name, value in (("width", width), ("height", height)):
        if isinstance(value, bool) or int(value) != value or value <= 0:
            raise InputError(f"{name} must be a positive integer (pixels), got {value!r}")
    pixels = int(width) * int(height) * int(views)
    if max(int(width), int(height)) > MAX_SIDE or pixels > MAX_PIXELS:
        raise InputError(f"{views} view(s) of {int(width)}x{int(height)} pixels ({pixels:,} pixels) are too large to render: "
                         f"at most {MAX_SIDE} pixels a side and {MAX_PIXELS:,} pixels in all (e.g. 8192x8192)")


@dataclass(frozen=True)
class RenderOutput:
    """What a render returns, per view (all torch tensors, float32).

    Attributes:
        nocs: ``(V, H, W, 3)`` NOCS in [0, 1], 0 on background; differentiable w.r.t. the pose
            on interior pixels.
        mask: ``(V, H, W)`` 1 where the object is visible, 0 elsewhere (no gradient).
        depth: ``(V, H, W)`` camera-frame z in model units, 0 on background; differentiable.
        color: ``(V, H, W, 3)`` the model's vertex colours in [0, 1] (0 on background), from a
            renderer made with ``colors=True``; None otherwise.
        prim: ``(V, H, W)`` int64 index of the hit triangle of the rendered model, -1 on
            background (no gradient); None from a backend that does not trace rays.
    """

    nocs: "torch.Tensor"  # noqa: F821
    mask: "torch.Tensor"  # noqa: F821
    depth: "torch.Tensor"  # noqa: F821
    color: "torch.Tensor | None" = None  # noqa: F821
    prim: "torch.Tensor | None" = None  # noqa: F821

    def points(self, model: ObjectModel):
        """``(V, H, W, 3)`` model-space points of the visible surface (de-normalized NOCS), 0 on
        background; in the model's units, differentiable like ``nocs``."""
        import torch

        lo = torch.tensor(np.array(model.bbox_min), dtype=self.nocs.dtype)
        size = torch.tensor(np.array(model.bbox_size), dtype=self.nocs.dtype)
        return (lo + self.nocs * size) * self.mask[..., None]


class MitsubaRenderer:
    """Differentiable renderer of one object model (Mitsuba 3, ``llvm_ad_rgb`` by default).

    Args:
        model: the object; rendered as given (decimate it first for speed, e.g.
            ``model.decimated(1000)``: NOCS keep the full model's box).
        width, height: image size of every view in pixels (128x128 default, as the paper).
        variant: Mitsuba variant, see :func:`mirefine.render.variant.use_variant`.
        colors: also render the model's vertex colours (``RenderOutput.color``; the model must
            have them, e.g. a BOP PLY with ``red green blue``).

    One Mitsuba scene is built per number of views and kept; cameras, intrinsics and poses
    change without recompiling kernels.
    """

    def __init__(self, model: ObjectModel, width: int = DEFAULT_SIZE, height: int = DEFAULT_SIZE,
                 variant: str | None = None, colors: bool = False):
        from mirefine.render.variant import use_variant

        if not isinstance(model, ObjectModel):
            raise InputError(f"model must be an ObjectModel, got {type(model).__name__}")
        if colors and model.colors is None:
            raise InputError(f"{model.name}: colors=True needs a model with vertex colours (a PLY with red, green "
                             "and blue per vertex); this one has none")
        self.colors = bool(colors)
        check_image_size(width, height)
        self.mi = use_variant(variant)
        self.model = model
        self.width, self.height = int(width), int(height)
        self._scenes: dict[int, tuple] = {}
        self._vertices64 = np.array(model.vertices, dtype=np.float64)  # writable copy for torch
        self._vertices_torch: dict = {}                                 # per dtype, made once
        self._static: set = set()      # view counts whose scene's mesh holds the model-frame vertices

    # ---------------------------------------------------------------- scene per view count
    def _scene(self, views: int):
        if views not in self._scenes:
            mi = self.mi
            scene = build_scene(self.model, views, self.width, self.height, self.colors)
            params = mi.traverse(scene)
            integrator = scene.integrator()
            self._scenes[views] = (scene, params, integrator, self._make_render_fn(scene, params, integrator))
        return self._scenes[views]

    def _make_render_fn(self, scene, params, integrator):
        import drjit as dr
        import torch

        key = f"{OBJECT_KEY}.vertex_positions"

        mi = self.mi

        @dr.wrap(source="torch", target="drjit")
        def render_vertices(vertices):
            flat = vertices.array
            params[key] = flat
            # The first differentiable update builds the mesh's directed edges (for projective
            # integrators' silhouettes, which this AOV integrator does not sample) and warns, with
            # a 20-line dump on stdout, about the non-manifold vertices that decimation leaves in
            # some meshes (LM-O's holepuncher). They do not affect NOCS, mask or depth renders.
            _update_quietly(mi, params)
            channels = integrator.render_views(scene, flat)
            dr.eval(*channels)      # one kernel for all channels (else one per torch conversion)
            return channels

        def render(vertices):
            channels = render_vertices(vertices)
            _track_pending_backward(channels[0].grad_fn)
            return torch.stack(channels, dim=-1).reshape(self.height, -1, len(channels))

        return render

    def _render_static(self, model_to_world: np.ndarray, cameras: Cameras):
        """A render without gradient: the mesh stays in the model frame and the cameras move
        (``world_to_camera_f @ T``), so Mitsuba need not rebuild its acceleration structure for
        every pose, and no AD graph is recorded. The same rays meet the same triangles: NOCS,
        mask, depth and colours equal the posed render's to float32 rounding."""
        import drjit as dr
        import torch

        views = len(cameras)
        scene, params, integrator, _ = self._scene(views)
        if views not in self._static:
            params[f"{OBJECT_KEY}.vertex_positions"] = self.mi.Float(
                np.ascontiguousarray(self._vertices64, dtype=np.float32).reshape(-1))
            _update_quietly(self.mi, params)
            self._static.add(views)
        w2c = np.asarray(cameras.world_to_camera, dtype=np.float64) @ model_to_world
        integrator.set_views(cameras.intrinsics_array(), w2c, self.width)
        with dr.suspend_grad():
            channels = integrator.render_views(scene, None)
            dr.eval(*channels)
        data = np.stack([np.asarray(c) for c in channels], -1)
        return torch.from_numpy(data).reshape(self.height, -1, len(channels))

    # ------------------------------------------------------------------------- rendering
    def check_cameras(self, cameras: Cameras) -> None:
        if not isinstance(cameras, Cameras):
            raise InputError(f"cameras must be a mirefine.core.geometry.Cameras, got {type(cameras).__name__}")
        if cameras.width != self.width or cameras.height != self.height:
            raise InputError(f"cameras are {cameras.width}x{cameras.height} px but this renderer renders "
                             f"{self.width}x{self.height}; recompute the intrinsics for the render size "
                             "(Intrinsics.crop) or build a renderer of that size")

    def posed_vertices(self, model_to_world):
        """``(N, 3)`` float32 torch vertices ``T @ v`` (computed in the pose's dtype)."""
        import torch

        T = _check_pose_tensor(model_to_world)
        if T.dtype not in self._vertices_torch:
            self._vertices_torch[T.dtype] = torch.as_tensor(self._vertices64, dtype=T.dtype)
        v = self._vertices_torch[T.dtype]
        return (v @ T[:3, :3].transpose(0, 1) + T[:3, 3]).to(torch.float32).contiguous()

    def render(self, model_to_world, cameras: Cameras) -> RenderOutput:
        """Render NOCS, mask and depth of the object at ``model_to_world`` in every view.

        Args:
            model_to_world: ``(4, 4)`` rigid transform, torch tensor (float32/64, may require
                grad) or numpy array; its translation in model units.
            cameras: the views (``Cameras``), intrinsics of size ``width x height``.
        """
        import torch

        self.check_cameras(cameras)
        views = len(cameras)
        check_image_size(self.width, self.height, views)
        T = _check_pose_tensor(model_to_world)
        if T.requires_grad and torch.is_grad_enabled():
            scene, params, integrator, fn = self._scene(views)
            self._static.discard(views)
            integrator.set_views(cameras.intrinsics_array(), cameras.world_to_camera, self.width)
            image = fn(self.posed_vertices(T))                 # (H, V*W, 6 or 9)
        else:
            image = self._render_static(T.detach().double().cpu().numpy(), cameras)
        image = image.reshape(self.height, views, self.width, image.shape[-1]).permute(1, 0, 2, 3)
        return RenderOutput(nocs=image[..., 0:3], mask=image[..., 3], depth=image[..., 4],
                            color=image[..., 5:8] if self.colors else None,
                            prim=image[..., -1].detach().round().long())


# Autograd nodes of renders whose backward has not run yet. Each holds Dr.Jit arrays with a
# live AD graph; if the interpreter exits with one alive, Python frees it after Dr.Jit's backend
# has shut down, and Dr.Jit aborts the process ("jit_init_thread_state(): the LLVM backend is
# inactive"). An exit hook releases those arrays while Dr.Jit still runs.
_PENDING_BACKWARD: "weakref.WeakSet" = weakref.WeakSet()
_EXIT_HOOK = []


def _track_pending_backward(node) -> None:
    if node is None:
        return
    if not _EXIT_HOOK:
        atexit.register(_release_pending_backward)
        _EXIT_HOOK.append(True)
    _PENDING_BACKWARD.add(node)


def _release_pending_backward() -> None:
    for node in list(_PENDING_BACKWARD):
        for name in ("inputs", "output"):
            if hasattr(node, name):
                setattr(node, name, None)
    _PENDING_BACKWARD.clear()


def _update_quietly(mi, params) -> None:
    """``params.update()`` with Mitsuba's log at errors only (see ``render_vertices``: the mesh's
    first update warns about a decimated mesh's non-manifold vertices, harmless here)."""
    level = mi.log_level()
    mi.set_log_level(mi.LogLevel.Error)
    try:
        params.update()
    finally:
        mi.set_log_level(level)


def _check_pose_tensor(T):
    import torch

    if not isinstance(T, torch.Tensor):
        T = torch.as_tensor(np.asarray(T, dtype=np.float64))
    if T.shape != (4, 4):
        raise InputError(f"model_to_world must be a 4x4 rigid transform, got shape {tuple(T.shape)}")
    if not T.is_floating_point():
        raise InputError(f"model_to_world must be a floating-point tensor, got dtype {T.dtype}")
    as_rigid(T.detach().cpu().double().numpy(), "model_to_world")   # raises naming the problem
    return T
