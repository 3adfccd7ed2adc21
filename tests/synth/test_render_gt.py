"""render-gt, cameras-from-gt, eval and overlay on the real LM-O sample and generated scenes."""
import json
import shutil

import numpy as np
import pytest

from mirefine.cli import main
from mirefine.data.bop import BopScene


@pytest.fixture(scope="module")
def lmo_small(lmo_dir, tmp_path_factory):
    """Three LM-O images (scene folder copied without images, rgb linked) for fast tests."""
    root = tmp_path_factory.mktemp("lmo")
    src = lmo_dir / "test" / "000002"
    dst = root / "test" / "000002"
    dst.mkdir(parents=True)
    keep = ["3", "8", "17"]
    for name in ("scene_camera.json", "scene_gt.json", "scene_gt_info.json"):
        data = json.loads((src / name).read_text())
        (dst / name).write_text(json.dumps({k: data[k] for k in keep}))
    (dst / "rgb").symlink_to(src / "rgb")
    shutil.copy(lmo_dir / "camera.json", root / "camera.json")
    return root, dst


def test_render_gt_with_occlusion_on_lmo(lmo_dir, lmo_small, tmp_path, capsys):
    _, scene_dir = lmo_small
    out = tmp_path / "gt"
    assert main(["render-gt", "--models", str(lmo_dir / "models_eval"), "--scene", str(scene_dir), "-o", str(out),
                 "--quiet"]) == 0
    text = capsys.readouterr().out
    assert "px_count_visib" in text
    scene = BopScene(scene_dir)
    files = sorted(out.glob("*.npz"))
    assert len(files) == sum(len(v) for v in scene.gt.values())
    for g in scene.gt[3]:
        data = np.load(out / f"{3:06d}_{g.obj_id:06d}.npz")
        mask = data["mask"]
        assert mask.shape == (480, 640) and data["nocs"].shape == (480, 640, 3)
        # our visible pixels: never fewer than BOP's (clutter without a model occludes nothing here)
        # up to rasterization differences along the outline
        assert mask.sum() >= 0.85 * g.px_count_visib, (g.obj_id, mask.sum(), g.px_count_visib)
    # occlusion: visible masks of different objects never overlap
    masks = [np.load(f)["mask"] for f in files if f.name.startswith("000003_")]
    assert np.max(np.sum(masks, axis=0)) <= 1
