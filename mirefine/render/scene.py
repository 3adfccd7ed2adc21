"""Mitsuba 3 scene of one object model seen by ``V`` views (the ``batch`` sensor).

The scene holds

* ``object``: the model's triangle mesh (vertex positions are overwritten per render with the
  posed vertices; the per-vertex ``vertex_color`` attribute holds the model's NOCS);
* a ``batch`` sensor whose film is ``V`` tiles of ``W x H`` pixels side by side (``hdrfilm``,
  RGBA + the ``depth`` AOV, ``box`` filter, no border), with a ``stratified`` 1-spp sampler
  without jitter, so every pixel is one ray through its centre;
* the ``mirefine_nocs`` integrator (:mod:`mirefine.render.integrator`), which generates those
  rays from each view's intrinsics.

The plugin choices live in the template ``scenes/nocs_scene.json`` (a ``mi.load_dict``
description); this module fills in the per-scene parts (film size, one nested sensor per view,
the mesh) and checks that the template keeps the settings the conventions depend on.
"""
from __future__ import annotations

import copy
from pathlib import Path

import numpy as np

from mirefine.core.errors import InputError
from mirefine.core.io import read_json
from mirefine.models import ObjectModel
from mirefine.render.integrator import INTEGRATOR_NAME

#: Key of the object mesh in the scene (its parameters are ``object.vertex_positions`` etc.).
OBJECT_KEY = "object"


def build_mesh(model: ObjectModel, name: str = OBJECT_KEY):
    """A ``mi.Mesh`` of ``model`` with NOCS in its ``vertex_color`` attribute."""
    import mitsuba as mi

    mesh = mi.Mesh(name, vertex_count=len(model.vertices), face_count=len(model.faces),
                   has_vertex_normals=False, has_vertex_texcoords=False)
    params = mi.traverse(mesh)
    params["vertex_positions"] = mi.Float(model.vertices.astype(np.float32).reshape(-1))
    params["faces"] = mi.UInt32(model.faces.astype(np.uint32).reshape(-1))
    params.update()
    mesh.add_attribute("vertex_color", 3, mi.Float(model.nocs.astype(np.float32).reshape(-1)))
    return mesh


#: The scene template.
TEMPLATE_PATH = Path(__file__).resolve().parent.parent.parent / "scenes" / "nocs_scene.json"

#: Settings of the template the renderer's conventions depend on: (path, required value).
REQUIRED = [(("integrator", "type"), INTEGRATOR_NAME), (("sensor", "type"), "batch"),
            (("sensor", "film", "type"), "hdrfilm"), (("sensor", "film", "pixel_format"), "rgba"),
            (("sensor", "film", "sample_border"), False), (("sensor", "film", "rfilter", "type"), "box"),
            (("sensor", "sampler", "sample_count"), 1)]

_TEMPLATE: dict = {}


def load_template(path=TEMPLATE_PATH) -> dict:
    """Read and check the scene template (cached)."""
    path = Path(path)
    if path not in _TEMPLATE:
        tpl = read_json(path, "scene template")
        tpl.pop("_doc", None)
        for keys, value in REQUIRED:
            node = tpl
            for k in keys:
                node = node.get(k, {}) if isinstance(node, dict) else {}
            if node != value:
                raise InputError(f"{path}: {'.'.join(keys)} must be {value!r} (the renderer's conventions "
                                 f"depend on it), got {node!r}")
        _TEMPLATE[path] = tpl
    return copy.deepcopy(_TEMPLATE[path])


def scene_dict(mesh, views: int, width: int, height: int) -> dict:
    """The ``mi.load_dict`` description of the scene: the template plus film size, one nested
    sensor per view and the mesh (see the module doc)."""
    scene = load_template()
    scene["sensor"]["film"].update(width=views * width, height=height)
    for i in range(views):
        scene["sensor"][f"view_{i:03d}"] = {"type": "perspective", "fov": 45.0}
    scene[OBJECT_KEY] = mesh
    return scene


def build_scene(model: ObjectModel, views: int, width: int, height: int, colors: bool = False):
    """Load the scene for ``model`` and ``views`` tiles of ``width x height`` (with its vertex
    colours as channels when ``colors``)."""
    import mitsuba as mi

    scene = mi.load_dict(scene_dict(build_mesh(model), views, width, height))
    scene.integrator().set_object(model.faces, model.nocs, model.colors if colors else None)
    return scene
