"""mirefine.synth.training_crops: path-traced crops consistent with the renderer, occlusion cuts,
shading, exposure, clutter, resumable shards."""
import numpy as np
import pytest

from mirefine.core.errors import InputError
from mirefine.core.geometry import Intrinsics, project_points
from mirefine.data.bop import BopModels
from mirefine.data.shards import load_shard
from mirefine.synth.config import SynthConfig
from mirefine.synth.training_crops import synthesize
from tests.helpers import decoded_markers

SMALL = SynthConfig(size=64, spp=4, shard_size=2, clutter=1, relayout_every=1)


def _moved_affine(gen, k):
    """``(moved, A)`` of clutter model ``k``: its current vertices and the affine map from its rest
    vertices to them (moved = [rest 1] A)."""
    rest = gen._clutter_rest[k]
    moved = np.array(gen.params[f"clutter_{k}.vertex_positions"]).reshape(-1, 3)
    A, *_ = np.linalg.lstsq(np.c_[rest, np.ones(len(rest))], moved, rcond=None)
    return moved, A


def test_synth_crops_are_consistent_and_resumable(lmo_dir, tmp_path):
    models = BopModels(lmo_dir / "models")
    out = tmp_path / "synth"
    info = synthesize(models, 9, 4, out, SMALL, seed=1, log=lambda m: None)
    assert info == {"shards": 2, "written": 2, "seconds": info["seconds"]}
    shard = load_shard(out / "shard_00000.npz")
    assert shard["rgb"].shape == (2, 64, 64, 3) and shard["rgb"].dtype == np.uint8
    assert shard["nocs"].shape == (2, 64, 64, 3) and shard["mask"].dtype == bool and int(shard["obj_id"]) == 9
    model = models.load(9)
    for k in range(2):
        mask = shard["mask"][k]
        assert mask.sum() > 50 and shard["rgb"][k].std() > 5
        rows, cols = np.nonzero(mask)
        # the NOCS at each pixel, de-normalized and projected with the crop's pose and K, lands on it
        uv = project_points(model.from_nocs(shard["nocs"][k][mask]), shard["pose"][k],
                            Intrinsics.from_matrix(shard["K"][k], 64, 64))
        err = np.abs(uv - np.stack([cols, rows], -1))
        assert np.quantile(err, 0.99) < 0.05, err.max()
    # resumable: the two shards are kept, only the new one is written
    again = synthesize(models, 9, 6, out, SMALL, seed=1, log=lambda m: None)
    assert again["shards"] == 3 and again["written"] == 1
    with pytest.raises(InputError, match="made with other settings"):
        synthesize(models, 9, 6, out, SMALL, seed=2, log=lambda m: None)


def test_path_traced_image_is_aligned_with_the_ground_truth(lmo_dir):
    """Mitsuba's own camera (path tracer) and mirefine's renderer see the same geometry: the
    path-traced scene's distance AOV matches the ground truth's on the visible mask."""
    import mitsuba as mi
    import torch

    from mirefine.core.geometry import Cameras
    from mirefine.eval.vsd import depth_to_distance
    from mirefine.synth.training_crops import SynthGenerator

    gen = SynthGenerator(BopModels(lmo_dir / "models"), 8, SynthConfig(size=96, spp=2, clutter=1))
    rng = np.random.default_rng(0)
    gen._relayout(rng)
    _, _, mask, pose, K = gen.render_one(rng)
    aov = mi.load_dict({"type": "aov", "aovs": "dd:depth"})
    d_path = np.array(mi.render(gen.scene, integrator=aov, spp=4))[..., 0]
    with torch.no_grad():
        d_gt = gen.truth.render(pose, Cameras.single(Intrinsics.from_matrix(K, 96, 96))).depth[0].numpy()
    dist = depth_to_distance(d_gt, K)
    err = np.median(np.abs(d_path[mask] - dist[mask]))
    shifted = np.median(np.abs(np.roll(d_path, 2, axis=1)[mask] - dist[mask]))
    assert err < 1.0 and shifted > 2 * err, (err, shifted)


def test_synth_with_photo_boxes_cuts_the_mask_where_anything_is_in_front(lmo_dir, bank):
    """With clutter and distractor boxes, every visible-mask pixel sees the target first: the
    path-traced scene's own distance AOV equals the target's distance there."""
    import mitsuba as mi
    import torch

    from mirefine.core.geometry import Cameras
    from mirefine.eval.vsd import depth_to_distance
    from mirefine.synth.training_crops import SynthGenerator

    cfg = SynthConfig(size=96, spp=2, clutter=2, distractors=4, box_size=(0.8, 1.5))
    gen = SynthGenerator(BopModels(lmo_dir / "models"), 1, cfg, backgrounds=bank)
    rng = np.random.default_rng(3)
    aov = mi.load_dict({"type": "aov", "aovs": "dd:depth"})
    occluded = 0
    for k in range(6):
        gen._relayout(rng)
        _, _, mask, pose, K = gen.render_one(rng)
        Kx = Intrinsics.from_matrix(K, 96, 96)
        with torch.no_grad():
            full = gen.truth.render(pose, Cameras.single(Kx))
        full_mask, dist = full.mask[0].numpy() > 0.5, depth_to_distance(full.depth[0].numpy(), K)
        occluded += (full_mask & ~mask).sum()
        d_path = np.array(mi.render(gen.scene, integrator=aov, spp=8))[..., 0]
        inner = mask & np.roll(mask, 1, 0) & np.roll(mask, -1, 0) & np.roll(mask, 1, 1) & np.roll(mask, -1, 1)
        if inner.sum() > 20:
            # the AOV averages jittered samples within a pixel: a few mm off on slanted surfaces;
            # something clearly in front (15% of the diameter) must not remain in the mask (the averaged
            # AOV also crosses the target's own depth steps, e.g. an ear before the head)
            assert np.median(np.abs(d_path[inner] - dist[inner])) < 0.01 * gen.target.diameter
            assert np.mean(d_path[inner] < dist[inner] - 0.15 * gen.target.diameter) < 0.005
    assert occluded > 0            # the big boxes did hide part of the target somewhere


def test_smooth_shading_changes_normals_and_colours_not_geometry(lmo_dir):
    import mitsuba as mi
    import trimesh

    from mirefine.render import use_variant
    from mirefine.synth.assets import colored_mesh

    use_variant()
    path = BopModels(lmo_dir / "models").model_path(1)
    rough, smooth = (mi.traverse(colored_mesh(path, "m", np.eye(4), s)) for s in (0, 4))
    assert np.array_equal(np.array(rough["vertex_positions"]), np.array(smooth["vertex_positions"]))
    edges = np.asarray(trimesh.load(str(path), process=False, force="mesh").edges_unique)

    def neighbour_angle(params):
        nrm = np.array(params["vertex_normals"]).reshape(-1, 3)
        assert np.allclose(np.linalg.norm(nrm, axis=1), 1.0, atol=1e-4)
        return np.median(np.degrees(np.arccos(np.clip((nrm[edges[:, 0]] * nrm[edges[:, 1]]).sum(1), -1, 1))))

    def neighbour_colour_step(mesh_params):
        c = np.array(mesh_params).reshape(-1, 3)
        return np.abs(c[edges[:, 0]] - c[edges[:, 1]]).mean()

    # the scans are smooth at the vertex scale (about 5 degrees between neighbours on the ape is its
    # curvature), so the normals move little; the colours carry per-vertex scan noise
    assert neighbour_angle(smooth) < 0.95 * neighbour_angle(rough)
    colours = [neighbour_colour_step(p["vertex_color"]) for p in (rough, smooth)]
    assert colours[1] < 0.7 * colours[0], colours            # 0.0087 -> 0.0051 on the ape


def test_smoothed_clutter_normals_move_with_the_clutter(lmo_dir):
    """A relayout moves the clutter; its smoothed normals turn with it (an update of the positions
    alone would make Mitsuba recompute the bumpy ones)."""
    from mirefine.synth.training_crops import SynthGenerator

    gen = SynthGenerator(BopModels(lmo_dir / "models"), 1, SynthConfig(size=32, spp=1, clutter=1, smooth_shading=3))
    rest_v, rest_n = gen._clutter_rest[0], gen._clutter_rest_normals[0]
    gen._relayout(np.random.default_rng(4))
    v = np.array(gen.params["clutter_0.vertex_positions"]).reshape(-1, 3)
    n = np.array(gen.params["clutter_0.vertex_normals"]).reshape(-1, 3)
    # the rigid motion the relayout applied, from the vertices; the normals follow its rotation
    a, b = rest_v - rest_v.mean(0), v - v.mean(0)
    u, _, vt = np.linalg.svd(a.T @ b)
    R = (u @ vt).T
    assert np.allclose(a @ R.T, b, atol=1e-2)
    assert np.allclose(rest_n @ R.T, n, atol=1e-4)


def test_auto_exposure_sets_the_bright_level(lmo_dir):
    from mirefine.synth.training_crops import SynthGenerator

    cfg = SynthConfig(size=64, spp=4, clutter=0, auto_exposure=(0.5, 0.5), light_intensity=(1e4, 1e4),
                      env_radiance=(0.05, 0.05))
    gen = SynthGenerator(BopModels(lmo_dir / "models"), 9, cfg)
    rng = np.random.default_rng(2)
    gen._relayout(rng)
    for _ in range(2):
        rgb = gen.render_one(rng)[0]
        linear = (rgb.astype(np.float64) / 255.0) ** 2.2
        # the 99th percentile of the luminance lands at 0.5 (up to 8-bit rounding)
        assert abs(np.percentile(linear.mean(axis=2), 99.0) - 0.5) < 0.02


def test_folder_made_before_a_setting_existed_resumes(lmo_dir, tmp_path):
    """A synth.json written before ``smooth_shading``/``auto_exposure``/``table_uv_scale`` existed
    holds data made at their defaults: it resumes with the defaults and refuses other values."""
    import json

    models = BopModels(lmo_dir / "models")
    out = tmp_path / "old"
    cfg = SynthConfig(size=16, spp=1, shard_size=1, clutter=0)
    synthesize(models, 9, 1, out, cfg, log=lambda m: None)
    manifest = json.loads((out / "synth.json").read_text())
    for key in ("smooth_shading", "auto_exposure", "table_uv_scale", "marker_board", "clutter_spread", "on_top"):
        del manifest["config"][key]
    (out / "synth.json").write_text(json.dumps(manifest))
    assert synthesize(models, 9, 2, out, cfg, log=lambda m: None)["written"] == 1
    with pytest.raises(InputError, match="made with other settings"):
        synthesize(models, 9, 3, out, SynthConfig(size=16, spp=1, shard_size=1, clutter=0, smooth_shading=2),
                   log=lambda m: None)


def test_marker_board_table_and_tight_clutter(lmo_dir):
    """``marker_board=1`` puts a marker board on the table at every layout; ``clutter_spread=0``
    sets each neighbour's centre exactly where its footprint touches the target's."""
    from mirefine.synth.training_crops import SynthGenerator

    models = BopModels(lmo_dir / "models")
    gen = SynthGenerator(models, 9, SynthConfig(size=32, spp=1, clutter=1, marker_board=1.0, clutter_spread=0.0))
    rng = np.random.default_rng(3)
    for _ in range(2):
        gen._relayout(rng)
        table = np.array(gen.params["table.bsdf.reflectance.data"])
        assert len(decoded_markers(table)) == 9
        _, A = _moved_affine(gen, 0)
        neighbour = gen.clutter_models[0]
        centre = np.r_[neighbour.center, 1.0] @ A
        expected = 0.5 * (gen.target.diameter + neighbour.diameter)
        assert abs(np.linalg.norm(centre[:2]) - expected) < 1e-3 * expected


def test_on_top_rests_a_neighbour_on_the_target_and_occludes_it(lmo_dir):
    """``on_top=1``: one neighbour stands upright on the target's top (its lowest point at the
    target's height, its centre within a quarter footprint of the target's axis), the others stay
    on the table, and seen from above it hides part of the target's mask; ``on_top=0`` never."""
    import torch

    from mirefine.core.geometry import Cameras, Intrinsics
    from mirefine.synth.training_crops import SynthGenerator

    models = BopModels(lmo_dir / "models")
    cfg = SynthConfig(size=48, spp=1, clutter=2, on_top=1.0, elevation_deg=(89.0, 89.5), look_jitter=0.0,
                      fill=(0.8, 0.8))
    gen = SynthGenerator(models, 9, cfg)
    height, quarter = gen.target.bbox_size[2], 0.25 * gen.target.bbox_size[:2]
    rng = np.random.default_rng(5)
    for _ in range(3):
        gen._relayout(rng)
        lows = []
        for k, neighbour in enumerate(gen.clutter_models):
            moved, A = _moved_affine(gen, k)
            np.testing.assert_allclose(A[:3, 2], [0.0, 0.0, 1.0], atol=1e-5)       # upright
            lows.append(moved[:, 2].min())
            if abs(lows[-1] - height) < 1e-3 * height:
                centre = np.r_[neighbour.center, 1.0] @ A
                assert np.all(np.abs(centre[:2]) <= quarter + 1e-3)
        on_target = [abs(z - height) < 1e-3 * height for z in lows]
        assert sum(on_target) == 1 and all(abs(z) < 1e-3 for z, top in zip(lows, on_target) if not top)
        rgb, nocs, mask, pose, K = gen.render_one(rng)
        with torch.no_grad():
            full = gen.truth.render(pose, Cameras.single(Intrinsics.from_matrix(K, 48, 48))).mask[0].numpy() > 0.5
        assert mask.sum() < 0.9 * full.sum() and not (mask & ~full).any()

    flat = SynthGenerator(models, 9, SynthConfig(size=16, spp=1, clutter=2, on_top=0.0))
    for _ in range(3):
        flat._relayout(rng)
        assert all(abs(_moved_affine(flat, k)[0][:, 2].min()) < 1e-3 for k in range(2))
