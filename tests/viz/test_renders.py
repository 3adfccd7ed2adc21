"""mirefine.viz.renders: a rendering as a NOCS | depth picture."""
import numpy as np

from mirefine.viz.renders import depth_to_rgb8, render_sheet


def test_depth_shades_near_bright_far_dark_and_leaves_the_background_black():
    depth = np.array([[0.0, 400.0], [450.0, 500.0]])
    mask = depth > 0
    img = depth_to_rgb8(depth, mask)
    assert img.dtype == np.uint8 and img.shape == (2, 2, 3)
    assert img[0, 0].tolist() == [0, 0, 0] and img[0, 1, 0] == 255 and img[1, 1, 0] == 64
    assert 64 < img[1, 0, 0] < 255
    assert depth_to_rgb8(np.zeros((3, 3)), np.zeros((3, 3), bool)).max() == 0     # nothing visible


def test_the_sheet_puts_nocs_beside_depth():
    nocs = np.zeros((4, 5, 3))
    nocs[1:3, 1:4] = [1.0, 0.5, 0.0]
    mask = nocs.any(-1)
    sheet = render_sheet(nocs, mask, np.where(mask, 300.0, 0.0), gap=2)
    assert sheet.shape == (4, 12, 3)
    assert sheet[1, 1].tolist() == [255, 128, 0] and (sheet[:, 5:7] == 255).all()
    assert (sheet[:, 7:].any(-1) == mask).all()
