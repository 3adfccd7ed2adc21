"""mirefine.synth.render_gt: ground-truth renders with occlusion on the real LM-O sample."""

import numpy as np

from mirefine.cli import main
from mirefine.data.bop import BopScene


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
