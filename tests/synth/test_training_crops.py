"""mirefine.synth.training_crops: path-traced crops consistent with the renderer, occlusion cuts,
shading, exposure, clutter, scanned distractors, resumable shards."""
import json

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
    rest = gen._rest[f"clutter_{k}"][0]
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
    rest_v, rest_n = gen._rest["clutter_0"]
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


def test_place_touching_puts_the_footprints_gap_apart():
    """Pushed in along the returned direction, the neighbour's footprint stops ``gap`` short of
    the target's: no pair of points within the band across the direction is closer along it than
    ``gap``, one pair is exactly ``gap`` apart; whatever the yaw, the neighbour rests on the table."""
    from types import SimpleNamespace

    from mirefine.synth.scans import place_touching

    rng = np.random.default_rng(0)
    target_xy = rng.normal(size=(400, 2)) * [40.0, 20.0]
    verts = rng.normal(size=(300, 3)) * [60.0, 30.0, 25.0] + [5.0, -3.0, 0.0]
    model = SimpleNamespace(vertices=verts)
    for gap in (0.0, 3.5):
        for _ in range(5):
            P, u = place_touching(rng, target_xy, model, gap, band=3.0)
            moved = verts @ P[:3, :3].T + P[:3, 3]
            across = np.array([-u[1], u[0]])
            pairs = np.abs((moved[:, :2] @ across)[:, None] - (target_xy @ across)[None]) < 3.0
            along = (moved[:, :2] @ u)[:, None] - (target_xy @ u)[None]
            assert pairs.any() and abs(along[pairs].min() - gap) < 1e-9
            assert abs(moved[:, 2].min()) < 1e-9 and np.allclose(P[:3, 2], [0, 0, 1])


def test_scan_distractors_stand_beside_the_target_and_are_background(lmo_dir, distractors_dir):
    """With the LM distractor scans: every layout stands ``real_distractors`` of them on the table
    (the centre piece always, touching the target's footprint), parks the rest under it, and the
    pixels where a scan is the first surface seen are never in the target's mask, while the mask
    keeps every target pixel nothing is in front of."""
    import copy

    from mirefine.core.geometry import invert_rigid
    from mirefine.synth.scans import PARKED_DEPTH, parked
    from mirefine.synth.training_crops import SynthGenerator

    cfg = SynthConfig(size=64, spp=2, clutter=0, real_distractors=3, centre_piece=2, distractor_faces=400,
                      fill=(0.4, 0.5), elevation_deg=(20.0, 40.0))
    gen = SynthGenerator(BopModels(lmo_dir / "models"), 1, cfg, distractor_models=distractors_dir)
    assert gen.scans.obj_ids == [2, 4, 7, 13, 14, 15]
    assert all(len(m.faces) <= 440 for m in gen.scans.meshes)
    vise = gen.scans.obj_ids.index(2)
    rng = np.random.default_rng(2)
    seen = 0
    for _ in range(4):
        gen._relayout(rng)
        lows = [np.array(gen.params[f"scan_{k}.vertex_positions"]).reshape(-1, 3)[:, 2].min() for k in range(6)]
        standing = [k for k, z in enumerate(lows) if abs(z) < 1e-2]
        assert len(standing) == 3 and vise in standing
        assert all(z < -0.5 * PARKED_DEPTH for k, z in enumerate(lows) if k not in standing)
        vise_xy = np.array(gen.params[f"scan_{vise}.vertex_positions"]).reshape(-1, 3)[:, :2]
        # touching: the closest pair of footprint points is within the gap (5% of the diameter) plus
        # the band and the meshes' vertex spacing
        closest = np.min(np.linalg.norm(vise_xy[:, None] - gen._target_xy[None, ::4], axis=-1))
        assert closest < 0.05 * gen.target.diameter + 4.0, closest
        state = copy.deepcopy(rng)
        _, _, mask, pose, K = gen.render_one(rng)
        w2c = pose @ invert_rigid(gen.table_from_model)
        hit_with, _ = gen._first_hit_distance(w2c, Intrinsics.from_matrix(K, 64, 64))
        gen._move(f"scan_{vise}", parked())
        gen.params.update()
        _, _, mask_without, pose2, _ = gen.render_one(state)
        np.testing.assert_allclose(pose2, pose)
        hit_without, _ = gen._first_hit_distance(w2c, Intrinsics.from_matrix(K, 64, 64))
        vise_px = hit_with < hit_without - 1.0
        seen += vise_px.sum()
        assert not (mask & vise_px).any() and not (mask & ~mask_without).any()
        assert (mask != (mask_without & ~vise_px)).sum() <= 3
    assert seen > 100            # the benchvise was in the crops


def test_scan_distractor_errors(lmo_dir, distractors_dir, tmp_path):
    from mirefine.core.errors import ConfigError
    from mirefine.synth.training_crops import SynthGenerator

    models = BopModels(lmo_dir / "models")
    tiny = dict(size=16, spp=1, clutter=0, shard_size=1, distractor_faces=100)
    with pytest.raises(InputError, match=r"centre piece obj_id 5 is not in the distractor models folder .*\[2, 4, 7"):
        SynthGenerator(models, 1, SynthConfig(**tiny, centre_piece=5), distractor_models=distractors_dir)
    with pytest.raises(InputError, match="7 real distractors per layout asked, but .* has 6 objects"):
        SynthGenerator(models, 1, SynthConfig(**tiny, real_distractors=7), distractor_models=distractors_dir)
    with pytest.raises(InputError, match="needs a distractor models folder"):
        SynthGenerator(models, 1, SynthConfig(**tiny, centre_piece=2))
    with pytest.raises(InputError, match=r"per layout \(--real-distractors\) need a distractor models folder"):
        SynthGenerator(models, 1, SynthConfig(**tiny, real_distractors=2))
    with pytest.raises(InputError, match="is the targets' own models folder"):
        synthesize(models, 1, 1, tmp_path / "a", SynthConfig(**tiny), distractor_models=lmo_dir / "models",
                   log=lambda m: None)
    with pytest.raises(ConfigError, match="--real-distractors"):
        SynthConfig(real_distractors=0)
    with pytest.raises(ConfigError, match="--distractor-faces"):
        SynthConfig(distractor_faces=2)
    # a folder made with the distractors resumes only with them
    out = tmp_path / "s"
    synthesize(models, 1, 1, out, SynthConfig(**tiny, real_distractors=1), distractor_models=distractors_dir,
               log=lambda m: None)
    assert json.loads((out / "synth.json").read_text())["distractor_models"]["obj_ids"] == [2, 4, 7, 13, 14, 15]
    with pytest.raises(InputError, match="distractor models"):
        synthesize(models, 1, 2, out, SynthConfig(**tiny, real_distractors=1), log=lambda m: None)


def test_hard_negatives_put_the_target_away_and_stand_another_model_in_its_place(lmo_dir):
    """``negatives``: in a negative layout the target lies under the table, the chosen clutter model
    stands upright where it stood (on the table, its footprint centred on the target's axis), the
    centre ray of a top-down camera hits that model, and the crop's mask and NOCS are empty; in the
    other layouts the target is back at its place and visible. The draws come after the rest of the
    layout, so with the same seed the other clutter lands where it lands without negatives."""
    from mirefine.synth.training_crops import SynthGenerator

    models = BopModels(lmo_dir / "models")
    base = dict(size=32, spp=1, clutter=2, elevation_deg=(89.0, 89.5), look_jitter=0.0, fill=(0.8, 0.8))
    gen = SynthGenerator(models, 8, SynthConfig(**base, negatives=0.5, negative_objects=(1,)))
    plain = SynthGenerator(models, 8, SynthConfig(**base))
    k_ape = gen.clutter_ids.index(1)
    rest_target = gen._rest["target"][0]
    seen = {True: 0, False: 0}
    rng, rng_plain = np.random.default_rng(11), np.random.default_rng(11)
    for _ in range(8):
        gen._relayout(rng)
        plain._relayout(rng_plain)
        rng_plain.uniform()                                   # the negative draw, to keep the streams in step
        if gen.negative and gen._negative_slots:
            rng_plain.choice(gen._negative_slots)
            rng_plain.uniform(0, 2 * np.pi)
        target = np.array(gen.params["target.vertex_positions"]).reshape(-1, 3)
        rgb, nocs, mask, pose, K = gen.render_one(rng)
        plain.render_one(rng_plain)
        seen[gen.negative] += 1
        if gen.negative:
            assert target[:, 2].max() < 0.0                   # under the table
            moved, A = _moved_affine(gen, k_ape)
            np.testing.assert_allclose(A[:3, 2], [0.0, 0.0, 1.0], atol=1e-5)
            assert abs(moved[:, 2].min()) < 1e-3
            centre = np.r_[gen.clutter_models[k_ape].center, 1.0] @ A
            assert np.all(np.abs(centre[:2]) < 1e-3)
            w2c = pose @ np.linalg.inv(gen.table_from_model)        # the camera of the table frame
            hit, _ = gen._first_hit_distance(w2c, Intrinsics.from_matrix(K, 32, 32))
            cam_height = np.linalg.inv(w2c)[2, 3]
            assert hit[16, 16] < cam_height - 0.5 * gen.clutter_models[k_ape].bbox_size[2]   # hits the ape
            assert not mask.any() and not nocs.any()
        else:
            np.testing.assert_allclose(target, rest_target, atol=1e-4)
            assert mask.sum() > 50
        other = 1 - k_ape                                      # the clutter that is never a stand-in
        np.testing.assert_allclose(_moved_affine(gen, other)[0], _moved_affine(plain, other)[0], atol=1e-4)
    assert seen[True] >= 2 and seen[False] >= 2


def test_hard_negative_errors(lmo_dir):
    from mirefine.synth.training_crops import SynthGenerator

    models = BopModels(lmo_dir / "models")
    with pytest.raises(InputError, match=r"--negative-objects \[6\]: not among this scene's clutter models \[1, 5\]"):
        SynthGenerator(models, 8, SynthConfig(size=16, spp=1, clutter=2, negatives=0.3, negative_objects=(6,)))
    with pytest.raises(InputError, match=r"hard negatives \(--negatives 0.3\) need clutter models"):
        SynthGenerator(models, 8, SynthConfig(size=16, spp=1, clutter=0, negatives=0.3))
    with pytest.raises(InputError, match=r"negatives \(--negatives\) must be a share in \[0, 1\]"):
        SynthConfig(negatives=1.5)
    with pytest.raises(InputError, match=r"negative_objects \(--negative-objects\) needs a share of negative layouts"):
        SynthConfig(negative_objects=(1,))
