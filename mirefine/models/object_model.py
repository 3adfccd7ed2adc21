"""Object models: triangle mesh, units, bounding box, per-vertex NOCS, diameter, decimation.

NOCS (normalized object coordinates, the paper's ``pi_M``) map a model point ``p`` to
``(p - bbox_min) / bbox_size`` per axis, so the model's box maps onto ``[0, 1]^3``. The box is
always the one of the *full* model's vertices (for BOP models it equals models_info.json's
``min_x, size_x, ...``); a decimated mesh keeps the box and diameter of the model it came from,
so the NOCS it renders are the NOCS a network trained on the full model predicts.
"""
from __future__ import annotations

from dataclasses import dataclass, field, replace
from functools import cached_property
from pathlib import Path

import numpy as np

from mirefine.core.errors import InputError
from mirefine.core.geometry import UNITS, unit_scale
from mirefine.models.ply import check_ply

#: Face count the paper decimates meshes to for refinement.
DEFAULT_FACE_COUNT = 1000

_MESH_SUFFIXES = (".ply", ".obj", ".off", ".stl", ".glb", ".gltf")


def mesh_diameter(vertices: np.ndarray) -> float:
    """Largest distance between two vertices (as bop_toolkit's ``calc_pts_diameter``).

    Computed on the convex hull's vertices, which hold the farthest pair, in chunks so that
    memory stays bounded for any mesh.
    """
    vertices = np.asarray(vertices, dtype=np.float64)
    pts = vertices
    if len(vertices) > 64:
        try:
            from scipy.spatial import ConvexHull

            pts = vertices[ConvexHull(vertices).vertices]
        except Exception:  # degenerate (flat) point sets: fall back to all vertices
            pts = vertices
    best = 0.0
    for start in range(0, len(pts), 1024):
        block = pts[start:start + 1024]
        d2 = ((block[:, None, :] - pts[None, :, :]) ** 2).sum(-1)
        best = max(best, float(d2.max()))
    return float(np.sqrt(best))


@dataclass(frozen=True, eq=False)
class ObjectModel:
    """A triangle mesh of an object with the data the pipeline needs.

    Attributes:
        vertices: ``(N, 3)`` float64 vertex positions in ``units``.
        faces: ``(F, 3)`` int64 vertex indices.
        units: length unit of ``vertices`` (``"mm"`` for BOP models), see ``geometry.UNITS``.
        bbox_min: ``(3,)`` minimum corner of the full model's axis-aligned box, in ``units``.
        bbox_size: ``(3,)`` extent of that box per axis (all > 0), in ``units``.
        diameter: largest vertex-to-vertex distance of the full model, in ``units``.
        name: a label for messages (the file name by default).
        source: the file the model was read from, if any.
        colors: ``(N, 3)`` float64 per-vertex RGB in [0, 1] (a scanned model's colours, e.g. the
            ``red green blue`` of BOP's PLY files), or None; the image terms of the refinement
            render them.
    """

    vertices: np.ndarray
    faces: np.ndarray
    units: str
    bbox_min: np.ndarray
    bbox_size: np.ndarray
    diameter: float
    name: str = "model"
    source: Path | None = field(default=None)
    colors: np.ndarray | None = field(default=None)

    def __post_init__(self) -> None:
        v = np.ascontiguousarray(self.vertices, dtype=np.float64)
        f = np.ascontiguousarray(self.faces, dtype=np.int64)
        if v.ndim != 2 or v.shape[1] != 3 or len(v) == 0:
            raise InputError(f"{self.name}: vertices must have shape (N, 3) with N > 0, got {v.shape}")
        if not np.all(np.isfinite(v)):
            raise InputError(f"{self.name}: vertices hold non-finite values")
        if f.ndim != 2 or f.shape[1] != 3 or len(f) == 0:
            raise InputError(f"{self.name}: the mesh has no triangle faces (faces shape {f.shape}); "
                             "a point cloud cannot be rendered")
        if f.min() < 0 or f.max() >= len(v):
            raise InputError(f"{self.name}: face indices must lie in [0, {len(v) - 1}], "
                             f"got [{f.min()}, {f.max()}]")
        if self.units not in UNITS:
            raise InputError(f"{self.name}: unknown units {self.units!r}; expected one of {sorted(UNITS)}")
        bmin = np.asarray(self.bbox_min, dtype=np.float64).reshape(3)
        bsize = np.asarray(self.bbox_size, dtype=np.float64).reshape(3)
        if not np.all(np.isfinite(bsize)) or np.any(bsize <= 0):
            raise InputError(f"{self.name}: bounding box size must be > 0 on every axis "
                             f"(NOCS divide by it), got {bsize.tolist()}")
        if not (np.isfinite(self.diameter) and self.diameter > 0):
            raise InputError(f"{self.name}: diameter must be > 0, got {self.diameter}")
        if self.colors is not None:
            c = np.ascontiguousarray(self.colors, dtype=np.float64)
            if c.shape != v.shape or not np.all(np.isfinite(c)) or c.min() < 0 or c.max() > 1:
                raise InputError(f"{self.name}: colors must be (N, 3) = {v.shape} values in [0, 1], got shape "
                                 f"{c.shape}" + (f", range [{c.min():.3g}, {c.max():.3g}]" if c.size else ""))
            c.setflags(write=False)
            object.__setattr__(self, "colors", c)
        v.setflags(write=False)
        f.setflags(write=False)
        bmin.setflags(write=False)
        bsize.setflags(write=False)
        object.__setattr__(self, "vertices", v)
        object.__setattr__(self, "faces", f)
        object.__setattr__(self, "bbox_min", bmin)
        object.__setattr__(self, "bbox_size", bsize)
        object.__setattr__(self, "diameter", float(self.diameter))

    # ----------------------------------------------------------------------------- NOCS
    @property
    def nocs(self) -> np.ndarray:
        """``(N, 3)`` per-vertex NOCS in [0, 1] (w.r.t. the full model's box)."""
        return self.to_nocs(self.vertices)

    def to_nocs(self, points) -> np.ndarray:
        """Normalize model points (in ``units``) to NOCS: ``(p - bbox_min) / bbox_size``."""
        return (np.asarray(points, dtype=np.float64) - self.bbox_min) / self.bbox_size

    def from_nocs(self, nocs) -> np.ndarray:
        """De-normalize NOCS to model points in ``units``: ``bbox_min + nocs * bbox_size``."""
        return self.bbox_min + np.asarray(nocs, dtype=np.float64) * self.bbox_size

    @property
    def center(self) -> np.ndarray:
        """Centre of the bounding box, in ``units`` (the refiner rotates about it)."""
        return self.bbox_min + 0.5 * self.bbox_size

    # ------------------------------------------------------------------------ derived
    def decimated(self, face_count: int = DEFAULT_FACE_COUNT) -> "ObjectModel":
        """A copy simplified to about ``face_count`` faces by quadric edge collapse.

        Uses ``fast_simplification`` through trimesh; vertices are clamped into this model's box.
        Keeps the box and diameter of this model,
        so NOCS stay consistent with the full model. Returns ``self`` when the mesh already has
        at most ``face_count`` faces.
        """
        if isinstance(face_count, bool) or int(face_count) != face_count or face_count < 4:
            raise InputError(f"face_count must be an integer >= 4, got {face_count!r}")
        if len(self.faces) <= face_count:
            return self
        import trimesh

        mesh = trimesh.Trimesh(self.vertices.copy(), self.faces.copy(), process=False)  # writable copies
        simple = mesh.simplify_quadric_decimation(face_count=int(face_count))
        simple.remove_unreferenced_vertices()
        # Edge collapse can move vertices slightly outside the full model's box (0.3% of its size
        # for LM-O's ape at 1000 faces); clamping them back keeps NOCS in [0, 1] and the
        # NOCS <-> point relation exact, at a cost far below the decimation error itself.
        vertices = np.clip(np.asarray(simple.vertices), self.bbox_min, self.bbox_min + self.bbox_size)
        return replace(self, vertices=vertices, faces=np.asarray(simple.faces), colors=self.colors_at(vertices),
                       name=f"{self.name}@{len(simple.faces)}f")

    @cached_property
    def _vertex_tree(self):
        """A KD-tree of the vertices, built on first use (the photometric term looks colours up at
        every render)."""
        from scipy.spatial import cKDTree

        return cKDTree(self.vertices)

    def colors_at(self, points) -> np.ndarray | None:
        """The colours at model ``points`` ``(M, 3)``: each the mean of its 4 nearest vertices'
        colours, weighted by inverse distance (a decimated mesh keeps the scan's colours where
        its vertices are); None for a model without colours."""
        if self.colors is None:
            return None
        dist, idx = self._vertex_tree.query(np.asarray(points, dtype=np.float64), k=min(4, len(self.vertices)))
        dist, idx = dist.reshape(len(idx), -1), idx.reshape(len(idx), -1)
        w = 1.0 / np.maximum(dist, 1e-9 * self.diameter)
        return np.clip((self.colors[idx] * w[..., None]).sum(1) / w.sum(1, keepdims=True), 0.0, 1.0)

    def in_units(self, units: str) -> "ObjectModel":
        """A copy with every length converted to ``units``."""
        s = unit_scale(self.units, units)
        return replace(self, vertices=self.vertices * s, units=units, bbox_min=self.bbox_min * s,
                       bbox_size=self.bbox_size * s, diameter=self.diameter * s)

    def __repr__(self) -> str:
        return (f"ObjectModel({self.name!r}, {len(self.vertices)} vertices, {len(self.faces)} faces, "
                f"units={self.units!r}, diameter={self.diameter:.4g})")


def model_from_arrays(vertices, faces, units: str = "mm", name: str = "model", bbox_min=None,
                      bbox_size=None, diameter: float | None = None, source: Path | None = None,
                      colors=None) -> ObjectModel:
    """Build an :class:`ObjectModel`; box and diameter default to those of ``vertices``."""
    v = np.asarray(vertices, dtype=np.float64)
    if v.ndim != 2 or v.shape[-1] != 3 or len(v) == 0:
        raise InputError(f"{name}: vertices must have shape (N, 3) with N > 0, got {v.shape}")
    lo = v.min(0) if bbox_min is None else np.asarray(bbox_min, dtype=np.float64)
    size = (v.max(0) - v.min(0)) if bbox_size is None else np.asarray(bbox_size, dtype=np.float64)
    if bbox_size is None and np.any(size <= 0):
        axes = "".join("xyz"[i] for i in np.flatnonzero(size <= 0))
        raise InputError(f"{name}: the model is flat along axis {axes} (bounding box size "
                         f"{size.tolist()}); NOCS need a box of non-zero size on every axis")
    d = mesh_diameter(v) if diameter is None else float(diameter)
    return ObjectModel(v, np.asarray(faces), units, lo, size, d, name, source, colors)


def load_model(path, units: str = "mm", bbox_min=None, bbox_size=None, diameter: float | None = None,
               face_count: int | None = None) -> ObjectModel:
    """Read a triangle mesh (PLY, OBJ, ...) with trimesh.

    Args:
        path: mesh file.
        units: the unit the file's coordinates are in (BOP models: ``"mm"``). Nothing in a mesh
            file says it, so it is the caller's statement.
        bbox_min, bbox_size, diameter: the full model's box and diameter when known (e.g. from
            BOP's models_info.json); computed from the file's vertices otherwise.
        face_count: decimate to about this many faces after reading (box and diameter stay
            those of the full mesh).
    """
    path = Path(path)
    if not path.is_file():
        raise InputError(f"model file not found: {path}")
    if path.suffix.lower() not in _MESH_SUFFIXES:
        raise InputError(f"{path}: unsupported mesh format {path.suffix!r}; expected one of {_MESH_SUFFIXES}")
    import trimesh

    if path.suffix.lower() == ".ply":
        check_ply(path)                   # trimesh reads a truncated PLY without complaint
    try:
        mesh = trimesh.load(str(path), process=False, force="mesh")
    except Exception as exc:  # trimesh raises many types on malformed files
        raise InputError(f"{path}: not a readable {path.suffix[1:].upper()} mesh ({type(exc).__name__}: {exc})") from None
    faces = np.asarray(getattr(mesh, "faces", np.zeros((0, 3))))
    if faces.ndim != 2 or len(faces) == 0:
        raise InputError(f"{path}: the mesh has no triangle faces; a point cloud cannot be rendered")
    model = model_from_arrays(mesh.vertices, faces, units, path.name, bbox_min, bbox_size, diameter, path,
                              _vertex_colors(mesh))
    return model.decimated(face_count) if face_count is not None else model


def _vertex_colors(mesh) -> np.ndarray | None:
    """The mesh file's per-vertex RGB in [0, 1], or None when it has none (trimesh then reports
    a texture or its default colour, which is not the object's)."""
    visual = getattr(mesh, "visual", None)
    if visual is None or getattr(visual, "kind", None) != "vertex":
        return None
    colors = np.asarray(visual.vertex_colors)
    if colors.ndim != 2 or len(colors) != len(mesh.vertices) or colors.shape[1] < 3:
        return None
    return colors[:, :3].astype(np.float64) / 255.0


#: Folder of the bundled default object (a small derived fixture of LM-O, see its model.json).
DEFAULT_OBJECT_DIR = Path(__file__).resolve().parent.parent.parent / "scenes" / "default_object"


def load_model_manifest(path) -> ObjectModel:
    """Load a model described by a ``model.json`` manifest: ``mesh`` (file beside it), ``units``,
    ``bbox_min``, ``bbox_size``, ``diameter`` (of the full model) and ``name``."""
    import json

    path = Path(path)
    if not path.is_file():
        raise InputError(f"model manifest not found: {path}")
    try:
        info = json.loads(path.read_text())
    except json.JSONDecodeError as exc:
        raise InputError(f"{path}: invalid JSON: {exc}") from exc
    for key in ("mesh", "units", "bbox_min", "bbox_size", "diameter"):
        if key not in info:
            raise InputError(f"{path}: missing field {key!r}")
    model = load_model(path.parent / info["mesh"], units=info["units"], bbox_min=info["bbox_min"],
                       bbox_size=info["bbox_size"], diameter=info["diameter"])
    return replace(model, name=str(info.get("name", model.name)))


def default_model() -> ObjectModel:
    """The bundled default object: LM-O's ape (obj 1) decimated to 1000 faces, in mm, with the
    full model's box and diameter (so the demo runs without the shared data)."""
    return load_model_manifest(DEFAULT_OBJECT_DIR / "model.json")
