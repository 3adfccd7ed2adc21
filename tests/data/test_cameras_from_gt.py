"""mirefine.data.cameras_from_gt: camera motion from an object's ground truth on LM-O, and the
predictions it does not link."""
import shutil

import numpy as np
import pytest

from mirefine.cli import main
from mirefine.core.errors import InputError
from mirefine.data.bop import BopScene


def test_cameras_from_gt_on_lmo(lmo_dir, tmp_path, capsys):
    out = tmp_path / "000002"
    assert main(["cameras-from-gt", "--scene", str(lmo_dir / "test" / "000002"), "--obj-id", "1", "-o", str(out)]) == 0
    text = capsys.readouterr().out
    assert "obj  5" in text and "position median" in text
    scene = BopScene(out)
    assert scene.has_extrinsics and (out / "rgb").is_symlink()
    im = scene.im_ids[0]
    np.testing.assert_allclose(scene.cameras[im].world_to_camera, scene.gt_of(1)[im].model_to_camera, atol=1e-9)
    assert not (out / "pred").exists()          # a link would let a predict there write into the source's pred/
    with pytest.raises(InputError, match="is the input scene"):
        from mirefine.data.cameras_from_gt import cameras_from_gt

        cameras_from_gt(BopScene(lmo_dir / "test" / "000002"), 1, lmo_dir / "test" / "000002")
    assert main(["cameras-from-gt", "--scene", str(lmo_dir / "test" / "000002"), "--obj-id", "1", "-o", str(out)]) == 2
    assert "not empty; add --overwrite to replace it" in capsys.readouterr().err


def test_cameras_from_gt_does_not_link_the_predictions(tiny_bop, tmp_path, capsys):
    """A linked pred/ would let `predict --overwrite` on the new scene write into the source's."""
    models_dir, scene_dir, _ = tiny_bop
    out = tmp_path / "ds" / "test" / "000003"
    out.parent.mkdir(parents=True)
    shutil.copy(scene_dir.parent.parent / "camera.json", tmp_path / "ds" / "camera.json")   # the image size
    assert main(["cameras-from-gt", "--scene", str(scene_dir), "--obj-id", "1", "-o", str(out)]) == 0
    assert f"--pred {scene_dir / 'pred'}" in capsys.readouterr().out
    assert (scene_dir / "pred").is_dir() and not (out / "pred").exists()
    (out / "pred").symlink_to(scene_dir / "pred", target_is_directory=True)      # as the older version made it
    assert main(["cameras-from-gt", "--scene", str(scene_dir), "--obj-id", "1", "-o", str(out), "--overwrite"]) == 0
    assert not (out / "pred").exists() and (scene_dir / "pred").is_dir()
    assert main(["refine", "--models", str(models_dir), "--scene", str(out), "--obj-id", "1", "--views", "3",
                 "--pred", str(scene_dir / "pred"), "-o", str(tmp_path / "r.csv"), "--quiet"]) == 0
