"""Meshes and textures of the path-traced training scenes: vertex-coloured scans, textured boxes, table tops, marker boards."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from mirefine.core.geometry import invert_rigid
from mirefine.models.ply import check_ply


def _yaw(angle: float) -> np.ndarray:
    """A 4x4 rotation by ``angle`` (rad) about the table's vertical (z) axis."""
    c, s = np.cos(angle), np.sin(angle)
    P = np.eye(4)
    P[:2, :2] = [[c, -s], [s, c]]
    return P


def _camera_to_mitsuba(w2c: np.ndarray):
    """Mitsuba ``to_world`` of an OpenCV world-to-camera transform (Mitsuba's camera has x left, y up)."""
    import mitsuba as mi

    c2w = invert_rigid(w2c) @ np.diag([-1.0, -1.0, 1.0, 1.0])
    return mi.ScalarTransform4f(c2w.tolist())


def _table_texture(rng, size=256) -> np.ndarray:
    """A procedural table top: one muted random colour with smooth variation, stripes and grain."""
    import cv2

    base = rng.uniform(0.15, 0.8) * np.array([1.0, rng.uniform(0.75, 1.0), rng.uniform(0.5, 1.0)])[rng.permutation(3)]
    low = rng.uniform(0, 1, size=(8, 8, 3)).astype(np.float32)
    low = (0.75 * base + 0.25 * low * base.mean() * 2).astype(np.float32)        # mostly one, muted colour
    img = cv2.resize(low, (size, size), interpolation=cv2.INTER_CUBIC)
    stripes = np.sin(np.linspace(0, rng.uniform(5, 60), size))[None, :, None] * rng.uniform(0, 0.15)
    img = img * rng.uniform(0.3, 0.9) + stripes + rng.normal(size=(size, size, 1)) * 0.03
    return np.clip(img, 0.02, 0.98).astype(np.float32)


def marker_board_texture(rng, size=256, grid=3) -> np.ndarray:
    """A board of fiducial markers: a ``grid`` x ``grid`` tiling of random 4x4 ArUco markers
    (OpenCV's dictionary) on a white board, in a random grey-to-white tint, with mild grain."""
    import cv2

    dictionary = cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_4X4_250)
    cell = size // grid
    side = int(round(cell * rng.uniform(0.6, 0.8)))
    board = np.ones((size, size), dtype=np.float32)
    for i in range(grid):
        for j in range(grid):
            m = cv2.aruco.generateImageMarker(dictionary, int(rng.integers(250)), side).astype(np.float32) / 255.0
            o = (cell - side) // 2
            board[i * cell + o:i * cell + o + side, j * cell + o:j * cell + o + side] = m
    white, black = rng.uniform(0.6, 0.95), rng.uniform(0.02, 0.12)
    tint = rng.uniform(0.9, 1.0, size=3).astype(np.float32)
    img = (black + (white - black) * board)[..., None] * tint + rng.normal(size=(size, size, 1)) * 0.02
    return np.clip(img, 0.01, 0.99).astype(np.float32)


def laplacian_smooth(values: np.ndarray, edges: np.ndarray, passes: int) -> np.ndarray:
    """``passes`` rounds of replacing each vertex's value by the mean over itself and its edge
    neighbours (umbrella operator; values (V, C), edges (E, 2) of vertex indices)."""
    x = np.asarray(values, dtype=np.float64)
    if passes <= 0:
        return x.copy()
    i, j = edges[:, 0], edges[:, 1]
    degree = 1.0 + np.bincount(i, minlength=len(x)) + np.bincount(j, minlength=len(x))
    for _ in range(int(passes)):
        acc = x.copy()
        np.add.at(acc, i, x[j])
        np.add.at(acc, j, x[i])
        x = acc / degree[:, None]
    return x


def colored_mesh(path, name: str, to_world: np.ndarray, smooth_shading: int = 0):
    """A ``mi.Mesh`` of a vertex-coloured PLY with a linear-RGB ``vertex_color`` attribute.

    Mitsuba's own PLY loader keeps 8-bit colours as 0..255 values with the alpha channel (it
    warns: "color attributes are expected to be in the [0, 1] range"), which a BSDF renders
    black; so the mesh is built here from trimesh's reading, sRGB converted to linear.
    ``smooth_shading`` > 0 smooths the shading normals and the colours over the mesh by that many
    Laplacian passes (:func:`laplacian_smooth`); the vertex positions are never changed.
    """
    import trimesh

    if Path(path).suffix.lower() == ".ply":
        check_ply(path)
    tm = trimesh.load(str(path), process=False, force="mesh")
    colors = getattr(tm.visual, "vertex_colors", None)
    rgb = None if colors is None or len(colors) != len(tm.vertices) else np.asarray(colors)[:, :3] / 255.0
    return colored_mesh_from_arrays(name, tm.vertices, tm.faces, rgb, to_world, smooth_shading, tm)


def colored_mesh_from_arrays(name: str, vertices, faces, rgb, to_world: np.ndarray, smooth_shading: int = 0,
                             tm=None):
    """A ``mi.Mesh`` of vertices, faces and per-vertex sRGB colours in [0, 1] (None: grey), as
    :func:`colored_mesh` builds it (e.g. from a decimated :class:`mirefine.models.ObjectModel`);
    ``tm``: the same mesh as a trimesh, when the caller has one (its edges and normals)."""
    import mitsuba as mi
    import trimesh

    if tm is None:
        tm = trimesh.Trimesh(np.asarray(vertices, dtype=np.float64), np.asarray(faces), process=False)
    v = np.asarray(vertices, dtype=np.float64) @ to_world[:3, :3].T + to_world[:3, 3]
    f = np.asarray(faces)
    rgb = np.full((len(v), 3), 0.5) if rgb is None else np.asarray(rgb, dtype=np.float64)
    mesh = mi.Mesh(name, vertex_count=len(v), face_count=len(f), has_vertex_normals=True, has_vertex_texcoords=False)
    params = mi.traverse(mesh)
    params["vertex_positions"] = mi.Float(v.astype(np.float32).reshape(-1))
    params["faces"] = mi.UInt32(f.astype(np.uint32).reshape(-1))
    params.update()
    if smooth_shading > 0:
        edges = np.asarray(tm.edges_unique)
        rgb = np.clip(laplacian_smooth(rgb, edges, smooth_shading), 0.0, 1.0)
        normals = laplacian_smooth(np.asarray(tm.vertex_normals) @ to_world[:3, :3].T, edges, smooth_shading)
        normals /= np.maximum(np.linalg.norm(normals, axis=1, keepdims=True), 1e-12)
        params["vertex_normals"] = mi.Float(normals.astype(np.float32).reshape(-1))
        params.update()
    else:
        mesh.recompute_vertex_normals()
    linear = np.where(rgb <= 0.04045, rgb / 12.92, ((rgb + 0.055) / 1.055) ** 2.4)
    mesh.add_attribute("vertex_color", 3, mi.Float(linear.astype(np.float32).reshape(-1)))
    return mesh


def box_mesh(name: str):
    """A ``mi.Mesh`` of the cube [-1, 1]^3 with each face's own [0, 1]^2 texture coordinates
    (24 vertices; Mitsuba's built-in ``cube`` maps a texture to one texel here)."""
    import mitsuba as mi

    verts, uvs, faces = [], [], []
    for axis in range(3):
        for sign in (-1.0, 1.0):
            a, b = [i for i in range(3) if i != axis]
            base = len(verts)
            for du, dv in ((0, 0), (1, 0), (1, 1), (0, 1)):
                p = np.zeros(3)
                p[axis], p[a], p[b] = sign, 2 * du - 1, 2 * dv - 1
                verts.append(p)
                uvs.append((du, dv))
            quad = [(0, 1, 2), (0, 2, 3)] if (sign > 0) == (axis != 1) else [(0, 2, 1), (0, 3, 2)]
            faces += [[base + i for i in tri] for tri in quad]
    mesh = mi.Mesh(name, vertex_count=24, face_count=12, has_vertex_normals=False, has_vertex_texcoords=True)
    params = mi.traverse(mesh)
    params["vertex_positions"] = mi.Float(np.asarray(verts, dtype=np.float32).reshape(-1))
    params["vertex_texcoords"] = mi.Float(np.asarray(uvs, dtype=np.float32).reshape(-1))
    params["faces"] = mi.UInt32(np.asarray(faces, dtype=np.uint32).reshape(-1))
    params.update()
    return mesh
