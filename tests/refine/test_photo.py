"""mirefine.refine.photo: oriented edge distance maps, the colour model and the crops."""
import numpy as np

from mirefine.core.geometry import Intrinsics
from mirefine.refine.photo import (
    EDGE_BINS,
    color_posterior,
    crop_photos,
    edge_distance_maps,
    frames,
    framing_crop,
    normal_bins,
)


def _step_image(column=40, size=96):
    """A vertical step edge between columns ``column - 1`` and ``column`` (dark left, bright right)."""
    img = np.full((size, size, 3), 0.2, np.float32)
    img[:, column:] = 0.8
    return img


def test_a_vertical_edge_is_found_in_its_orientation_bin_only():
    """The step's gradient is horizontal (bin 0): that map holds the distance to the edge, the
    perpendicular bin (EDGE_BINS // 2) sees no edge at all."""
    d = edge_distance_maps(_step_image())
    assert d.shape == (EDGE_BINS, 96, 96)
    row = d[0, 48]
    assert row[39:41].min() == 0.0
    assert np.allclose(row[10], 29, atol=1.5) and np.allclose(row[70], 30, atol=1.5)
    assert d[EDGE_BINS // 2].min() >= 96 - 1e-3


def test_edges_follow_contrast_not_brightness():
    """Scaling the photograph's contrast (exposure) keeps the same edges."""
    a = edge_distance_maps(_step_image())
    dim = 0.5 + (_step_image() - 0.5) * 0.2
    assert np.array_equal(a, edge_distance_maps(dim))


def test_normal_bins_are_directions_modulo_180_degrees():
    n = np.array([[1.0, 0.0], [-1.0, 0.0], [0.0, 1.0], [0.0, -1.0], [np.cos(0.3), np.sin(0.3)]])
    assert normal_bins(n).tolist() == [0, 0, EDGE_BINS // 2, EDGE_BINS // 2, int(0.3 / np.pi * EDGE_BINS)]


def test_color_posterior_separates_object_and_background_colours():
    rng = np.random.default_rng(0)
    img = np.zeros((40, 40, 3), np.float32)
    img[..., 2] = 0.7 + 0.05 * rng.standard_normal((40, 40))            # blue background
    img[10:30, 10:30] = [0.8, 0.2, 0.1]                                   # red object
    inside = np.zeros((40, 40), bool)
    inside[12:28, 12:28] = True
    band = np.zeros((40, 40), bool)
    band[2:38, 2:38] = True
    band[8:32, 8:32] = False
    p = color_posterior(np.clip(img, 0, 1), inside, band)
    assert p[10:30, 10:30].min() > 0.9
    assert p[:5].max() < 0.1


def test_crops_frame_the_model_at_the_start_with_the_margin(default_model):
    """The crop's square holds the projected model with ``margin``; its intrinsics are the full
    image's shifted and scaled (fx != fy kept); masks from elsewhere are cropped alike, unknown
    views get 0.5."""
    from types import SimpleNamespace

    K = Intrinsics(600.0, 580.0, 320.0, 240.0, 640, 480)
    T = np.eye(4)
    T[:3, 3] = [20.0, -10.0, 600.0]
    crop = framing_crop(default_model, T, K, 64, 0.5)
    from mirefine.core.geometry import project_points

    uv = project_points(default_model.vertices, T, K)
    assert (uv.min(0) >= [crop.x0, crop.y0]).all() and (uv.max(0) <= [crop.x0 + crop.side, crop.y0 + crop.side]).all()
    assert np.isclose(crop.side, (uv.max(0) - uv.min(0)).max() * 1.5)
    rgb = np.random.default_rng(0).integers(0, 255, (480, 640, 3), dtype=np.uint8)
    mask = np.zeros((480, 640), bool)
    mask[200:300, 300:400] = True
    views = [SimpleNamespace(rgb=rgb, intrinsics=K, world_to_camera=np.eye(4))] * 2
    photos = crop_photos(views, [T, T], default_model, 64, 0.5, masks=[mask, None])
    assert photos.rgb.shape == (2, 64, 64, 3) and photos.rgb.dtype == np.float32 and photos.rgb.max() <= 1.0
    assert photos.edges.shape == (2, EDGE_BINS, 64, 64)
    ck = photos.intrinsics[0]
    assert np.isclose(ck.fx / ck.fy, 600.0 / 580.0) and ck.width == 64
    assert photos.masks.shape == (2, 64, 64) and set(np.unique(photos.masks[1])) == {0.5}
    assert photos.masks[0].max() == 1.0


def test_frames_refuses_poses_behind_the_camera_or_off_the_image(default_model):
    K = Intrinsics(600.0, 580.0, 320.0, 240.0, 640, 480)
    T = np.eye(4)
    T[:3, 3] = [20.0, -10.0, 600.0]
    assert frames(default_model, T, K)
    behind, off, near, bad = T.copy(), T.copy(), T.copy(), T.copy()
    behind[2, 3] = -600.0
    off[0, 3] = 2000.0                          # 2000 mm to the side at 600 mm: far off the image
    near[2, 3] = 1.0                            # the camera inside the object
    bad[0, 0] = np.nan
    assert not any(frames(default_model, P, K) for P in (behind, off, near, bad))
