"""mirefine.viz.outlines: outlines of rendered masks drawn in their colours, zoomed views, and captions."""
import numpy as np

from mirefine.viz.outlines import (
    BLUE,
    GREEN,
    draw_outlines,
    full_masks,
    labelled,
    outline,
    projected_silhouette,
    zoom,
)


def test_the_outline_of_a_square_is_its_border_in_its_colour():
    mask = np.zeros((40, 40), bool)
    mask[10:30, 10:30] = True
    assert len(outline(mask)) == 1
    img = draw_outlines(np.zeros((40, 40, 3), np.uint8), [(mask, GREEN)], thickness=1)
    on, inside = img[10, 20].astype(int), img[20, 20]
    assert on[1] > 100 and on[0] == on[2] == 0 and not inside.any()       # green on the border (anti-aliased), not inside
    blue = draw_outlines(img, [(mask, BLUE)], 1)[10, 20].astype(int)
    assert blue[2] > blue[0] and blue[2] > 100                            # drawn over it: blue


def test_zoom_frames_the_mask():
    image = np.zeros((200, 300, 3), np.uint8)
    mask = np.zeros((200, 300), bool)
    mask[90:110, 140:160] = True
    image[mask] = 255
    out = zoom(image, mask, margin=0.5, size=64)
    assert out.shape == (64, 64, 3) and 0.1 < (out[..., 0] > 0).mean() < 0.6


def test_full_masks_render_each_views_pose(default_model):
    from mirefine.core.geometry import Intrinsics, look_at

    small = default_model.decimated(300)
    K = Intrinsics(200.0, 200.0, 31.5, 31.5, 64, 64)
    near = look_at([0, -400, 0], small.center, up=(0, 0, 1))
    far = look_at([0, -1600, 0], small.center, up=(0, 0, 1))
    masks = full_masks(small, np.stack([near, far]), [K, K])
    assert masks.shape == (2, 64, 64) and masks.dtype == bool
    assert masks[0].sum() > 8 * masks[1].sum() > 0              # four times as near: about 16 times the area


def test_a_caption_darkens_its_band_and_writes_each_line_in_its_colour():
    image = np.full((120, 200, 3), 200, np.uint8)
    out = labelled(image, ["image 3", "1 ape: ADD 2.0%"], [(255, 255, 255), (90, 230, 90)])
    assert (image == 200).all() and out.shape == image.shape                 # a copy
    first, second = out[4:26, :120], out[26:46, :120]
    assert first.min() < 100 and (first.max(axis=(0, 1)) == 255).all()       # dark band, white text
    green = second.reshape(-1, 3)[second.reshape(-1, 3)[:, 1] > 150]
    assert len(green) and (green[:, 1] > green[:, 0]).all()                  # the second line in green
    assert (out[100:, 150:] == 200).all()                                     # the rest untouched
    assert (labelled(image, "one line")[:4, :60] < 200).all()


def test_the_projected_silhouette_is_the_rendered_mask(default_model):
    """The union of projected triangles against Mitsuba's mask at the same pose: the same
    silhouette within one rim pixel (OpenCV fills the pixels an edge touches, Mitsuba those whose
    centre is covered), and a zoomed crop of it is the crop of the full-image silhouette resized."""
    import cv2

    from mirefine.core.geometry import Intrinsics, look_at

    small = default_model.decimated(800)
    K = Intrinsics(400.0, 400.0, 79.5, 59.5, 160, 120)
    T = look_at([80, -500, 120], small.center, up=(0, 0, 1))
    rendered = full_masks(small, T[None], [K])[0]
    mine = projected_silhouette(small.vertices, small.faces, K.matrix, T, (160, 120))
    assert mine.shape == (120, 160) and rendered.sum() > 500
    assert (rendered & ~mine).sum() <= 5                                  # nothing of the render missing
    grown = cv2.dilate(rendered.astype(np.uint8), np.ones((3, 3), np.uint8)) > 0
    assert (mine & ~grown).sum() == 0 and (mine & rendered).sum() / (mine | rendered).sum() > 0.95
    x0, y0, side, size = 40, 20, 80, 160                                 # a crop zoomed twice
    crop = projected_silhouette(small.vertices, small.faces, K.matrix, T, (size, size), (x0, y0), size / side)
    full = np.zeros((200, 240), np.uint8)
    full[:120, :160] = mine
    want = cv2.resize(full[y0:y0 + side, x0:x0 + side], (size, size), interpolation=cv2.INTER_NEAREST) > 0
    assert (crop & want).sum() / (crop | want).sum() > 0.95
    behind = np.diag([1.0, 1.0, -1.0, 1.0]) @ T                          # every vertex behind the camera
    assert not projected_silhouette(small.vertices, small.faces, K.matrix, behind, (160, 120)).any()
