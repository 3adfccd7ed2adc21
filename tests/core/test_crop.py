"""mirefine.core.crop: square crops around a mask, and crop intrinsics whose render lands exactly on
the resampled full render."""
import numpy as np
import pytest

from mirefine.core.crop import Crop, crop_around_mask
from mirefine.core.errors import InputError
from mirefine.core.geometry import Cameras
from mirefine.render import MitsubaRenderer
from mirefine.synth.scenarios import CameraRig, Corruption, make_scenario


def test_render_with_crop_intrinsics_matches_the_cropped_full_render(default_model):
    """Any crop (non-integer scale): the crop render and the nearest-neighbour resampled full
    render differ only where resampling moved a sample by up to half a full-image pixel."""
    sc = make_scenario(default_model, CameraRig(views=1), Corruption.none(), seed=2)
    crop = crop_around_mask(sc.gt_mask[0], size=128, margin=0.3)
    r = MitsubaRenderer(default_model, 128, 128)
    small = r.render(np.eye(4), Cameras((crop.intrinsics(sc.cameras.intrinsics[0]),), sc.cameras.world_to_camera[:1]))
    sampled = crop.sample(sc.gt_mask[0], fill=False)
    mask = small.mask[0].numpy() > 0.5
    assert (mask & sampled).sum() / (mask | sampled).sum() > 0.9
    both = mask & sampled
    err = np.abs(small.nocs[0].numpy()[both] - crop.sample(sc.gt_nocs[0])[both]).max(-1)
    assert np.median(err) < 0.01


def test_crop_intrinsics_render_lands_on_resampled_pixels_exactly(default_model):
    """With an odd integer scale (3 full px per crop px) every crop pixel centre is a full pixel
    centre, so the crop render equals the resampled full render pixel for pixel."""
    sc = make_scenario(default_model, CameraRig(views=1), Corruption.none(), seed=5)
    rows, cols = np.nonzero(sc.gt_mask[0])
    side = 3 * 64
    cx, cy = int(cols.mean()), int(rows.mean())
    crop = Crop(cx - side / 2 - 0.5, cy - side / 2 - 0.5, float(side), 64)
    u, _ = crop.sample_coordinates()
    assert np.allclose(u, np.round(u))
    r = MitsubaRenderer(default_model, 64, 64)
    small = r.render(np.eye(4), Cameras((crop.intrinsics(sc.cameras.intrinsics[0]),), sc.cameras.world_to_camera[:1]))
    np.testing.assert_array_equal(small.mask[0].numpy() > 0.5, crop.sample(sc.gt_mask[0], fill=False))
    np.testing.assert_allclose(small.nocs[0].numpy(), crop.sample(sc.gt_nocs[0]), atol=1e-5)


def test_crop_around_mask():
    mask = np.zeros((100, 200), bool)
    mask[20:40, 50:90] = True                 # 40 wide, 20 high
    crop = crop_around_mask(mask, size=64, margin=0.5)
    assert crop.side == pytest.approx(60.0)
    assert crop.x0 + crop.side / 2 == pytest.approx(69.5) and crop.y0 + crop.side / 2 == pytest.approx(29.5)
    assert crop_around_mask(np.zeros((10, 10), bool)) is None
    with pytest.raises(InputError, match="mask must be 2D"):
        crop_around_mask(np.zeros(10, bool))
    out = crop.sample(mask.astype(np.uint8))
    assert out.shape == (64, 64) and 0 < out.mean() < 1
