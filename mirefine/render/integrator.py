"""The ``mirefine_nocs`` integrator: an AOV-style Mitsuba 3 integrator for NOCS, mask and depth.

Per pixel it returns

* channels 0-2 (``R, G, B``): the NOCS of the visible surface point, interpolated from the mesh's
  per-vertex ``vertex_color`` attribute (which :mod:`mirefine.render.scene` fills with NOCS), 0 on
  background;
* channel 3 (``A``): the hit mask (1 object, 0 background);
* channel 4 (AOV ``depth``): the camera-frame z of the visible point in model units, 0 on background;
* channels 5-7 (AOVs ``color.R, color.G, color.B``), for a model with vertex colours: the colour of
  the visible point, interpolated from the model's per-vertex colours, 0 on background;
* the last channel (AOV ``prim``): the index of the hit triangle, -1 on background (exact in
  float32 up to 2^24 faces). The Gauss-Newton solver intersects the pixel rays with these
  triangles again in torch to get each pixel's Jacobian in closed form.

Rays. Mitsuba's perspective sensor has one field of view, so it cannot express ``fx != fy``.
This integrator therefore generates its own pinhole rays from each view's intrinsics and
extrinsics (``set_views``), through the *centre* of every pixel (1 sample per pixel, OpenCV's
pixel convention, see :mod:`mirefine.core.geometry`). The scene's ``batch`` sensor supplies the film:
``V`` tiles of ``W x H`` side by side, rendered in one launch; its nested sensors only give the
tile count. The view parameters live in opaque Dr.Jit arrays, so new cameras and intrinsics
(new crops) re-use the compiled kernels.

Ray directions are *not* normalized: the camera-frame direction is ``((u-cx)/fx, (v-cy)/fy, 1)``,
so the ray parameter ``t`` of a hit is its camera depth.

Derivatives. Gradients w.r.t. the mesh's vertex positions reach the NOCS and depth of interior
pixels (through the differentiable ray-triangle intersection); the mask is piecewise constant
and its gradient is zero (no silhouette/edge sampling).
"""
from __future__ import annotations

import numpy as np

#: Name under which the integrator is registered with Mitsuba.
INTEGRATOR_NAME = "mirefine_nocs"
#: Channel layout of a render (``H x (V*W) x 6``; 9 with the colour channels before ``prim``).
CHANNELS = ("nocs_x", "nocs_y", "nocs_z", "mask", "depth")
COLOR_CHANNELS = ("color_r", "color_g", "color_b")
PRIM_CHANNEL = "prim"

_CLASSES: dict[str, type] = {}


def _define_class():
    import drjit as dr
    import mitsuba as mi
    from mitsuba.ad.integrators.common import ADIntegrator

    class NocsIntegrator(ADIntegrator):
        """Renders NOCS (RGB), the hit mask (alpha) and camera depth (AOV) through pixel centres."""

        def __init__(self, props=None):
            super().__init__(mi.Properties() if props is None else props)
            self._views = 0
            self._tile_width = 0
            self._vertices = None
            self._colors = None

        def aov_names(self):
            return ["depth"] + (["color.R", "color.G", "color.B"] if self._colors is not None else []) + ["prim"]

        def to_string(self):
            return f"NocsIntegrator[views={self._views}, tile_width={self._tile_width}]"

        def set_views(self, intrinsics: np.ndarray, world_to_camera: np.ndarray, tile_width: int) -> None:
            """Set the cameras of the next renders.

            Args:
                intrinsics: ``(V, 4)`` ``fx, fy, cx, cy`` in pixels of a ``tile_width``-wide tile.
                world_to_camera: ``(V, 4, 4)`` rigid transforms (OpenCV camera frame).
                tile_width: width ``W`` of one view's tile in the batch film.
            """
            intrinsics = np.asarray(intrinsics, dtype=np.float64)
            w2c = np.asarray(world_to_camera, dtype=np.float64)
            R_c2w = np.transpose(w2c[:, :3, :3], (0, 2, 1))           # columns: camera axes in world
            origin = -np.einsum("vij,vj->vi", R_c2w, w2c[:, :3, 3])     # camera centres in world
            # per view: fx, fy, cx, cy | camera x, y, z axes (world) | origin
            packed = np.concatenate([intrinsics, R_c2w[:, :, 0], R_c2w[:, :, 1], R_c2w[:, :, 2], origin], 1)
            self._packed = mi.Float(np.ascontiguousarray(packed, dtype=np.float32).reshape(-1))
            dr.make_opaque(self._packed)
            self._views = len(packed)
            self._tile_width = int(tile_width)
            self._tile_width_opaque = dr.opaque(mi.UInt32, self._tile_width)

        def sample_rays(self, scene, sensor, sampler):
            if self._views == 0:
                raise RuntimeError(f"{INTEGRATOR_NAME}: call set_views() before rendering")
            film = sensor.film()
            size = film.crop_size()
            if size[0] != self._views * self._tile_width:
                raise RuntimeError(f"{INTEGRATOR_NAME}: film width {size[0]} != {self._views} views x "
                                   f"{self._tile_width} px; the views do not match the scene's batch sensor")
            idx = dr.arange(mi.UInt32, dr.prod(size))
            pos = mi.Vector2u()
            pos.y = idx // size[0]
            pos.x = idx - pos.y * size[0]
            view = pos.x // self._tile_width_opaque
            u = mi.Float(pos.x - view * self._tile_width_opaque)   # pixel centre, OpenCV convention
            v = mi.Float(pos.y)
            stride = 16
            base = view * stride

            def get(k):
                return dr.gather(mi.Float, self._packed, base + k)

            fx, fy, cx, cy = get(0), get(1), get(2), get(3)
            axis_x = mi.Vector3f(get(4), get(5), get(6))
            axis_y = mi.Vector3f(get(7), get(8), get(9))
            axis_z = mi.Vector3f(get(10), get(11), get(12))
            origin = mi.Point3f(get(13), get(14), get(15))
            d = axis_x * ((u - cx) / fx) + axis_y * ((v - cy) / fy) + axis_z
            ray = mi.RayDifferential3f(o=origin, d=d)
            weight = mi.Spectrum(1.0)
            return ray, weight, mi.Vector2f(pos)

        def set_object(self, faces, nocs, colors=None) -> None:
            """Set the object's triangles ``(F, 3)``, per-vertex NOCS ``(N, 3)`` and, to render
            them, per-vertex colours ``(N, 3)`` (None: no colour channels)."""
            self._faces = mi.UInt32(np.ascontiguousarray(faces, dtype=np.uint32).reshape(-1))
            self._nocs = mi.Float(np.ascontiguousarray(nocs, dtype=np.float32).reshape(-1))
            self._colors = None if colors is None else \
                mi.Float(np.ascontiguousarray(colors, dtype=np.float32).reshape(-1))
            self._vertex_count = len(nocs)

        def sample(self, mode, scene, sampler, ray, depth=None, δL=None, δaovs=None, state_in=None,
                   active=True, **kwargs):
            """NOCS, hit mask and camera depth along ``ray``.

            Visibility comes from Mitsuba's (non-differentiable) ray tracing; the hit triangle is
            then intersected again with the ray (Moeller-Trumbore) on the vertex positions of
            this render, which makes barycentrics, NOCS and depth differentiable w.r.t. them.
            Those positions are the array given to :meth:`render_views`, else the mesh's buffer.
            Recording the dependence on that array explicitly, and evaluating the hit triangles
            before returning, keeps every render's AD graph its own: Mitsuba's surface-interaction
            derivatives follow the scene's state at backward time, so a second render before
            ``backward`` would steal (or corrupt) the first one's gradient.
            """
            active = mi.Bool(active)
            with dr.suspend_grad():
                hit = scene.ray_intersect_preliminary(ray, coherent=True, active=active)
            valid = active & hit.is_valid()
            prim = dr.select(valid, hit.prim_index, 0)
            # Evaluate visibility now: left lazy, the backward pass would trace the rays again
            # against the scene as it is *then* (e.g. at the pose of a later render).
            dr.eval(prim, valid)
            vertices = self._vertices
            if vertices is None:
                vertices = scene.shapes()[0].vertex_positions_buffer()
            i0 = dr.gather(mi.UInt32, self._faces, prim * 3 + 0, valid)
            i1 = dr.gather(mi.UInt32, self._faces, prim * 3 + 1, valid)
            i2 = dr.gather(mi.UInt32, self._faces, prim * 3 + 2, valid)
            p0 = dr.gather(mi.Point3f, vertices, i0, valid)
            p1 = dr.gather(mi.Point3f, vertices, i1, valid)
            p2 = dr.gather(mi.Point3f, vertices, i2, valid)
            e1, e2 = p1 - p0, p2 - p0
            pvec = dr.cross(ray.d, e2)
            inv_det = dr.rcp(dr.dot(e1, pvec))
            tvec = ray.o - p0
            b1 = dr.dot(tvec, pvec) * inv_det
            qvec = dr.cross(tvec, e1)
            b2 = dr.dot(ray.d, qvec) * inv_det
            t = dr.dot(e2, qvec) * inv_det
            n0 = dr.gather(mi.Vector3f, self._nocs, i0, valid)
            n1 = dr.gather(mi.Vector3f, self._nocs, i1, valid)
            n2 = dr.gather(mi.Vector3f, self._nocs, i2, valid)
            nocs = dr.fma(n1 - n0, b1, dr.fma(n2 - n0, b2, n0))
            nocs = dr.select(valid, nocs, 0.0)
            t = dr.select(valid, t, 0.0)
            aovs = [t]
            if self._colors is not None:
                c0 = dr.gather(mi.Vector3f, self._colors, i0, valid)
                c1 = dr.gather(mi.Vector3f, self._colors, i1, valid)
                c2 = dr.gather(mi.Vector3f, self._colors, i2, valid)
                color = dr.select(valid, dr.fma(c1 - c0, b1, dr.fma(c2 - c0, b2, c0)), 0.0)
                aovs += [color.x, color.y, color.z]
            aovs.append(dr.select(valid, mi.Float(prim), -1.0))
            return mi.Spectrum(nocs), valid, aovs, None

        def render_views(self, scene, vertices=None, sensor=None):
            """Render every pixel of every view, recording derivatives w.r.t. ``vertices``.

            Args:
                vertices: flat ``mi.Float`` (3N) of world-space vertex positions; the mesh's
                    buffer when None. Pass the same array that was written to the mesh.

            Returns the 5 channels of ``CHANNELS`` (then the 3 of ``COLOR_CHANNELS`` for an object
            with colours, then ``PRIM_CHANNEL``) as flat ``mi.Float`` arrays in row-major order over the ``H x (V*W)``
            batch film. Unlike ``mi.render``, whose custom op re-renders
            the scene as it is at backward time, the AD graph is recorded here, so several
            renders may be taken before one ``backward``.
            """
            sensor = scene.sensors()[0] if sensor is None else sensor
            self._vertices = vertices
            try:
                ray, _, _ = self.sample_rays(scene, sensor, None)
                nocs, valid, aovs, _ = self.sample(dr.ADMode.Primal, scene, None, ray)
            finally:
                self._vertices = None
            return (nocs.x, nocs.y, nocs.z, dr.select(valid, mi.Float(1.0), mi.Float(0.0)), *aovs)

    return NocsIntegrator


def integrator_class():
    """The integrator class for the current Mitsuba variant."""
    import mitsuba as mi

    variant = mi.variant()
    if variant not in _CLASSES:
        _CLASSES[variant] = _define_class()
    return _CLASSES[variant]


def register() -> None:
    """Register ``mirefine_nocs`` with Mitsuba for the current variant (idempotent)."""
    import mitsuba as mi

    cls = integrator_class()
    mi.register_integrator(INTEGRATOR_NAME, lambda props: cls(props))
