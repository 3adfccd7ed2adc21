"""No command writes over its inputs, none leaves partial outputs when it refuses, and damaged
files get one-line errors that name them (found by trying users' mistakes on every command)."""
import hashlib

import numpy as np
import pytest

from mirefine.cli import main
from mirefine.core.errors import InputError


def digest(folder):
    """Every file under ``folder`` with its content hash: what must stay as it was."""
    return {str(p.relative_to(folder)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(folder.rglob("*")) if p.is_file()}


@pytest.fixture
def tiny_scene_rgb(tmp_path, default_model, rgb_scene_writer):
    return rgb_scene_writer(tmp_path, default_model, seed=3)


# ------------------------------------------------------------------------------ commands
def test_refine_never_writes_over_the_scene_or_its_init(tiny_bop, tmp_path, capsys):
    from mirefine.data.results import PoseEstimate, write_results

    models_dir, scene_dir, sc = tiny_bop
    before = digest(scene_dir)
    base = ["refine", "--models", str(models_dir), "--scene", str(scene_dir), "--obj-id", "1", "--views", "2",
            "--quiet", "--overwrite"]
    # the report beside SCENE/scene_gt.csv would be SCENE/scene_gt.json
    assert main(base + ["-o", str(scene_dir / "scene_gt.csv")]) == 2
    assert "report" in (err := capsys.readouterr().err) and "scene_gt.json is also an input" in err
    assert main(base + ["-o", str(scene_dir / "pred" / "res.csv")]) == 2
    assert "inside the input folder" in capsys.readouterr().err
    init = tmp_path / "init.csv"
    write_results(init, [PoseEstimate(3, i, 1, 1.0, sc.gt_poses[i][:3, :3], sc.gt_poses[i][:3, 3], 0.1)
                         for i in range(6)])
    kept = init.read_bytes()
    assert main(base + ["--init", str(init), "-o", str(init)]) == 2
    assert "is also an input" in capsys.readouterr().err
    assert main(base + ["--init", str(tmp_path / "pnpp"), "-o", str(tmp_path / "r.csv")]) == 2
    assert "--init " in (err := capsys.readouterr().err) and "expected 'pnp' or an existing BOP results CSV" in err
    for t in ([0.0, 0.0, 0.0], [1e300, 0.0, 500.0], [0.0, 0.0, -500.0]):   # at the camera, off the image, behind it
        bad = tmp_path / "bad_init.csv"
        write_results(bad, [PoseEstimate(3, i, 1, 1.0, sc.gt_poses[i][:3, :3], np.array(t), 0.1) for i in range(6)],
                      overwrite=True)
        assert main(base + ["--init", str(bad), "-o", str(tmp_path / "r.csv")]) == 2
        assert "the pose of obj_id 1 in image 0 puts the object's centre" in capsys.readouterr().err
    assert main(base + ["--checkpoint", str(init), "-o", str(tmp_path / "r.csv")]) == 2
    assert "--checkpoint is used only by --group-detect" in capsys.readouterr().err
    (tmp_path / "file").write_text("x")
    assert main(base + ["-o", str(tmp_path / "file" / "r.csv")]) == 2
    assert "file is a file, not a folder" in capsys.readouterr().err
    assert init.read_bytes() == kept and digest(scene_dir) == before and not (tmp_path / "r.csv").exists()


def test_overlay_and_render_gt_refuse_the_scene_before_writing(tiny_bop, tiny_scene_rgb, tmp_path, capsys):
    from mirefine.data.results import PoseEstimate, write_results

    models_dir, scene_dir, _, sc = tiny_scene_rgb
    res = tmp_path / "res.csv"
    write_results(res, [PoseEstimate(1, i, 1, 1.0, sc.gt_poses[i][:3, :3], sc.gt_poses[i][:3, 3], 0.1)
                        for i in range(4)])
    before = digest(scene_dir)
    assert main(["overlay", "--models", str(models_dir), "--scene", str(scene_dir), "--results", str(res), "-o",
                 str(scene_dir / "rgb"), "--overwrite"]) == 2            # its overlays are named like the photos
    assert "overlay folder" in (err := capsys.readouterr().err) and "inside the input folder" in err
    assert main(["overlay", "--models", str(models_dir), "--scene", str(scene_dir), "--results", str(res), "-o",
                 str(scene_dir), "--overwrite"]) == 2
    assert "is the input scene" in capsys.readouterr().err
    assert digest(scene_dir) == before
    # render-gt: one existing output among many stops the run before the first file is written
    models_dir, scene_dir, _ = tiny_bop
    before = digest(scene_dir)
    out = tmp_path / "gt"
    out.mkdir()
    (out / "000005_000001.npz").write_bytes(b"mine")
    assert main(["render-gt", "--models", str(models_dir), "--scene", str(scene_dir), "-o", str(out), "--quiet"]) == 2
    assert "000005_000001.npz already exists" in capsys.readouterr().err
    assert sorted(p.name for p in out.iterdir()) == ["000005_000001.npz"]
    assert digest(scene_dir) == before


def test_backgrounds_wants_an_npz_outside_its_photos(tmp_path, capsys):
    import cv2

    photos = tmp_path / "photos"
    photos.mkdir()
    cv2.imwrite(str(photos / "a.png"), np.full((300, 300, 3), 90, np.uint8))
    before = digest(photos)
    assert main(["backgrounds", "--images", str(photos), "-o", str(photos / "a.png"), "--overwrite"]) == 2
    assert "inside the input folder" in capsys.readouterr().err
    assert main(["backgrounds", "--images", str(photos), "-o", str(tmp_path / "bank.zip")]) == 2
    assert "expected a file name ending in .npz" in capsys.readouterr().err
    assert digest(photos) == before and not (tmp_path / "bank.zip").exists()


def test_predict_checks_every_output_and_image_before_writing(tiny_scene_rgb, tmp_path, capsys):
    models_dir, scene_dir, ckpt, _ = tiny_scene_rgb
    out = tmp_path / "pred"
    out.mkdir()
    (out / "000002_000001.npz").write_bytes(b"mine")
    base = ["predict", "--models", str(models_dir), "--scene", str(scene_dir), "--obj-id", "1", "--checkpoint",
            str(ckpt), "--quiet"]
    assert main(base + ["-o", str(out)]) == 2
    assert "000002_000001.npz already exists" in capsys.readouterr().err
    assert sorted(p.name for p in out.iterdir()) == ["000002_000001.npz"]
    (scene_dir / "rgb" / "000003.png").unlink()
    assert main(base + ["-o", str(tmp_path / "p2")]) == 2
    assert "no rgb image for im_id 3" in capsys.readouterr().err and not (tmp_path / "p2").exists()
    assert main(base + ["-o", str(scene_dir / "rgb")]) == 2
    assert "inside the input folder" in capsys.readouterr().err


def test_pipeline_checks_its_output_before_predicting(tiny_scene_rgb, tmp_path, capsys):
    models_dir, scene_dir, ckpt, _ = tiny_scene_rgb
    taken = tmp_path / "res.csv"
    taken.write_text("mine")
    for out, message in ((taken, "already exists"), (tmp_path / "res.txt", "expected a .csv")):
        assert main(["pipeline", "--models", str(models_dir), "--scene", str(scene_dir), "--obj-id", "1",
                     "--checkpoint", str(ckpt), "--pred", str(tmp_path / "p"), "-o", str(out), "--quiet"]) == 2
        assert message in capsys.readouterr().err
    assert not (tmp_path / "p").exists() and taken.read_text() == "mine"


def test_synth_settings_are_checked_and_an_unknown_object_writes_nothing(tiny_bop, tmp_path):
    from mirefine.data.bop import BopModels
    from mirefine.synth.config import SynthConfig
    from mirefine.synth.training_crops import synthesize

    for kwargs, message in (({"table_uv_scale": float("inf")}, r"table_uv_scale \(--table-uv-scale\) must be positive and finite"),
                            ({"clutter_spread": float("inf")}, r"clutter_spread \(--clutter-spread\) must be non-negative and finite"),
                            ({"clutter": -2}, r"clutter \(--clutter\) must be a non-negative integer"),
                            ({"distractors": -1}, r"distractors \(--distractors\) must be a non-negative integer")):
        with pytest.raises(InputError, match=message):
            SynthConfig(**kwargs)
    models_dir, _, _ = tiny_bop
    with pytest.raises(InputError, match=r"unknown obj_id 2: .* has models \[1\]"):
        synthesize(BopModels(models_dir), 2, 10, tmp_path / "synth")
    assert not (tmp_path / "synth").exists()


def test_no_command_writes_into_the_models_folder(tiny_bop, tiny_scene_rgb, tmp_path, capsys):
    """The models folder is an input of every command that reads it (it was protected by eval and
    overlay only): refine, predict, pipeline and render refuse outputs inside it."""
    models_dir, scene_dir, _ = tiny_bop
    before = digest(models_dir)
    assert main(["refine", "--models", str(models_dir), "--scene", str(scene_dir), "--obj-id", "1", "--views", "2",
                 "--quiet", "-o", str(models_dir / "r.csv")]) == 2
    assert "inside the input folder" in capsys.readouterr().err
    mesh = next(models_dir.glob("obj_*.ply"))
    assert main(["render", str(mesh), "--K", "40 40 16 16", "--size", "32x32", "--R", "1 0 0 0 1 0 0 0 1",
                 "--t", "0 0 400", "-o", str(models_dir / "x.npz")]) == 2
    assert "inside the input folder" in capsys.readouterr().err
    assert digest(models_dir) == before
    rgb_models, rgb_scene, ckpt, _ = tiny_scene_rgb
    before = digest(rgb_models)
    base = ["--models", str(rgb_models), "--scene", str(rgb_scene), "--obj-id", "1", "--checkpoint", str(ckpt), "--quiet"]
    assert main(["predict", *base, "-o", str(rgb_models / "pred")]) == 2
    assert "-o/--output" in (err := capsys.readouterr().err) and "inside the input folder" in err
    assert main(["pipeline", *base, "--pred", str(rgb_models / "pred"), "-o", str(tmp_path / "r.csv")]) == 2
    assert "inside the input folder" in capsys.readouterr().err
    assert digest(rgb_models) == before and not (tmp_path / "r.csv").exists()
