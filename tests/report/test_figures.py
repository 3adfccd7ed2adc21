"""mirefine.report.figures: a view's crop holds the model at the refined and true poses, each pose's
outline in its colour; the crop keeps its size where the object leaves the image; the bar chart
draws one bar per object and series."""
import numpy as np

from mirefine.report.figures import COLOURS, bar_chart, crop_square, view_thumbnail


def _scene(default_model):
    from mirefine.core.geometry import Intrinsics, look_at

    model = default_model.decimated(600)
    K = Intrinsics(500.0, 500.0, 159.5, 119.5, 320, 240).matrix
    T = look_at([0, -600, 0], model.center, up=(0, 0, 1))
    return model, K, T


def _has(img, colour, tol=40):
    return bool((np.abs(img.astype(int) - np.array(colour)).max(-1) < tol).sum() > 10)


def test_the_thumbnail_outlines_each_pose_in_its_colour(default_model):
    model, K, T = _scene(default_model)
    shifted = T.copy()
    shifted[0, 3] += 25.0                                        # a start 25 mm to the side
    rgb = np.full((240, 320, 3), 128, np.uint8)
    thumb = view_thumbnail(rgb, model.vertices, model.faces, K, {"start": shifted, "refined": T, "truth": None}, 96)
    assert thumb.shape == (96, 96, 3) and thumb.dtype == np.uint8
    assert _has(thumb, COLOURS["refined"]) and _has(thumb, COLOURS["start"]) and not _has(thumb, COLOURS["truth"])
    x0, y0, side = crop_square(model.vertices, K, {"refined": T}, (320, 240))
    cam = model.vertices @ T[:3, :3].T + T[:3, 3]
    u = K[0, 0] * cam[:, 0] / cam[:, 2] + K[0, 2]
    v = K[1, 1] * cam[:, 1] / cam[:, 2] + K[1, 2]
    assert x0 < u.min() and u.max() < x0 + side and y0 < v.min() and v.max() < y0 + side   # the model is inside


def test_a_crop_past_the_image_edge_is_padded_not_shrunk(default_model):
    model, K, T = _scene(default_model)
    edge = T.copy()
    edge[0, 3] += 230.0                                          # the object half out of the image
    thumb = view_thumbnail(np.zeros((240, 320, 3), np.uint8), model.vertices, model.faces, K,
                           {"refined": edge}, 80)
    assert thumb.shape == (80, 80, 3) and _has(thumb, COLOURS["refined"])


def test_the_bar_chart_has_a_bar_per_object_and_series():
    svg = bar_chart({"ape": {"start": 40.0, "refined": 80.0}, "can": {"start": 90.0, "refined": None}})
    assert svg.startswith("<svg") and svg.count("<rect") == 3 and "ape refined: 80.0" in svg
    assert bar_chart({}) == ""
