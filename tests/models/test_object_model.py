"""mirefine.models.object_model: loading, box, NOCS, diameter, decimation, units, the bundled model,
bad input."""
import json

import numpy as np
import pytest
import trimesh

from mirefine.core.errors import InputError
from mirefine.models import load_model, model_from_arrays
from mirefine.models.object_model import (
    DEFAULT_OBJECT_DIR,
    load_model_manifest,
    mesh_diameter,
)


@pytest.mark.parametrize("obj_id", [1, 5, 6, 8, 9, 10, 11, 12])
def test_bop_box_and_diameter_match_models_info(lmo_dir, lmo_models_info, obj_id):
    model = load_model(lmo_dir / "models" / f"obj_{obj_id:06d}.ply", units="mm")
    info = lmo_models_info[str(obj_id)]
    np.testing.assert_allclose(model.bbox_min, [info["min_x"], info["min_y"], info["min_z"]], atol=1e-3)
    np.testing.assert_allclose(model.bbox_size, [info["size_x"], info["size_y"], info["size_z"]], atol=1e-3)
    assert model.diameter == pytest.approx(info["diameter"], rel=1e-3)
    nocs = model.nocs
    assert nocs.min() >= -1e-9 and nocs.max() <= 1 + 1e-9


def test_diameter_against_brute_force(rng):
    pts = rng.normal(size=(300, 3)) * [3.0, 1.0, 0.5]
    brute = np.sqrt(((pts[:, None] - pts[None]) ** 2).sum(-1)).max()
    assert mesh_diameter(pts) == pytest.approx(brute, rel=1e-12)


def test_decimation_keeps_full_box_and_shape(lmo_dir):
    full = load_model(lmo_dir / "models" / "obj_000008.ply")
    small = full.decimated(1000)
    assert 900 <= len(small.faces) <= 1000
    np.testing.assert_array_equal(small.bbox_min, full.bbox_min)
    np.testing.assert_array_equal(small.bbox_size, full.bbox_size)
    assert small.diameter == full.diameter
    assert small.nocs.min() >= 0.0 and small.nocs.max() <= 1.0
    # the simplified surface stays close to the full one: 99% of full-mesh vertices within 1%
    # of the diameter
    # (distance to a dense surface sample: an upper bound of the distance to the surface)
    from scipy.spatial import cKDTree

    mesh = trimesh.Trimesh(small.vertices, small.faces, process=False)
    surface, _ = trimesh.sample.sample_surface_even(mesh, 100_000, seed=0)
    dist, _ = cKDTree(surface).query(full.vertices)
    assert np.quantile(dist, 0.99) < 0.01 * full.diameter


def test_nocs_round_trip(default_model, rng):
    pts = rng.uniform(-30, 30, size=(10, 3))
    np.testing.assert_allclose(default_model.from_nocs(default_model.to_nocs(pts)), pts, atol=1e-12)


def test_default_model_matches_its_manifest(default_model):
    info = json.loads((DEFAULT_OBJECT_DIR / "model.json").read_text())
    assert default_model.units == "mm"
    assert len(default_model.faces) <= 1000
    np.testing.assert_allclose(default_model.bbox_min, info["bbox_min"])
    assert default_model.diameter == info["diameter"]


def test_units_conversion(default_model):
    m = default_model.in_units("m")
    assert m.diameter == pytest.approx(default_model.diameter * 1e-3)
    np.testing.assert_allclose(m.nocs, default_model.nocs, atol=1e-12)


def test_missing_file_is_named(tmp_path):
    with pytest.raises(InputError, match="model file not found: .*nope.ply"):
        load_model(tmp_path / "nope.ply")


def test_mesh_without_faces_is_refused(tmp_path):
    path = tmp_path / "cloud.ply"
    trimesh.PointCloud(np.random.default_rng(0).normal(size=(20, 3))).export(path)
    with pytest.raises(InputError, match="cloud.ply: the mesh has no triangle faces"):
        load_model(path)


def test_flat_model_is_refused():
    v = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0]], float)
    with pytest.raises(InputError, match="flat along axis z"):
        model_from_arrays(v, [[0, 1, 2]])


def test_bad_faces_and_units_are_named():
    v = np.eye(3)
    with pytest.raises(InputError, match=r"face indices must lie in \[0, 2\]"):
        model_from_arrays(v, [[0, 1, 5]], bbox_min=[0, 0, 0], bbox_size=[1, 1, 1])
    with pytest.raises(InputError, match="unknown units 'ft'"):
        model_from_arrays(v, [[0, 1, 2]], units="ft")
    with pytest.raises(InputError, match="face_count must be an integer >= 4"):
        model_from_arrays(v, [[0, 1, 2]]).decimated(0)


def test_manifest_errors_name_the_field(tmp_path):
    path = tmp_path / "model.json"
    path.write_text(json.dumps({"mesh": "x.ply", "units": "mm"}))
    with pytest.raises(InputError, match="model.json: missing field 'bbox_min'"):
        load_model_manifest(path)
    path.write_text("{not json")
    with pytest.raises(InputError, match="model.json: invalid JSON"):
        load_model_manifest(path)


def test_a_scans_colours_are_read_and_kept_by_decimation(lmo_dir):
    full = load_model(lmo_dir / "models" / "obj_000001.ply")
    assert full.colors.shape == full.vertices.shape and 0 <= full.colors.min() and full.colors.max() <= 1
    raw = trimesh.load(lmo_dir / "models" / "obj_000001.ply", process=False)
    np.testing.assert_allclose(full.colors, raw.visual.vertex_colors[:, :3] / 255.0)
    small = full.decimated(500)
    assert small.colors.shape == small.vertices.shape
    # each decimated vertex keeps the colour of the scan around it (the ape is red-brown: R > G, B)
    nearest = full.colors[np.argmin(((small.vertices[:, None] - full.vertices[None]) ** 2).sum(-1), axis=1)]
    assert np.median(np.abs(small.colors - nearest)) < 0.05
    assert np.allclose(small.colors.mean(0), full.colors.mean(0), atol=0.02)


def test_colours_are_checked_and_absent_without_vertex_colours(tmp_path, default_model):
    from dataclasses import replace

    assert default_model.colors is not None                          # the bundled ape carries its scan's colours
    plain = tmp_path / "plain.ply"
    trimesh.Trimesh(default_model.vertices, default_model.faces, process=False).export(plain)
    assert load_model(plain).colors is None
    with pytest.raises(InputError, match=r"colors must be \(N, 3\) = \(502, 3\) values in \[0, 1\], got shape \(3,\)"):
        replace(default_model, colors=np.ones(3))
    with pytest.raises(InputError, match=r"range \[0, 2\]"):
        replace(default_model, colors=np.full(default_model.vertices.shape, 2.0) * (np.arange(502) > 0)[:, None])
