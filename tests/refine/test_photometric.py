"""mirefine.refine.photometric: the per-view gain and bias against a known affine map and its
outliers, the surface samples away from the rim, the views without texture, the closed-form
normal equations against automatic differentiation, and the term alone recovering a rendered
photograph's pose."""
import numpy as np
import pytest
import torch

from mirefine.core.errors import ConfigError
from mirefine.refine.config import ImageTermsConfig, RefineConfig
from mirefine.refine.image_gauss_newton import normal_equations, photometric_residuals, solve_image
from mirefine.refine.image_terms import ImageTerms
from mirefine.refine.photometric import MIN_SPREAD, SurfaceColours, fit_gain_bias, linearize_surface, surface_points
from tests.helpers import photographed_group


def test_gain_and_bias_are_recovered_also_with_outliers():
    rng = np.random.default_rng(0)
    scan = rng.uniform(0.1, 0.9, 400)
    photo = 0.6 * scan + 0.15 + rng.normal(0, 0.002, 400)
    a, b = fit_gain_bias(scan, photo)
    assert abs(a - 0.6) < 0.005 and abs(b - 0.15) < 0.005
    photo[:40] = 1.0                                                    # a highlight on a tenth of the points
    a, b = fit_gain_bias(scan, photo)
    assert abs(a - 0.6) < 0.05 and abs(b - 0.15) < 0.03, (a, b)


def test_surface_points_keep_away_from_the_rim_and_are_capped():
    masks = np.zeros((2, 40, 40), bool)
    masks[0, 10:30, 5:35] = True
    masks[1, 18:21, 18:21] = True                                       # 3 px wide: nothing 2 px inside
    points = np.random.default_rng(1).normal(size=(2, 40, 40, 3))
    view, X, pixels = surface_points(masks, points, max_per_view=50)
    assert (view == 0).sum() == 50 and (view == 1).sum() == 0
    u, v = pixels[:, 0].astype(int), pixels[:, 1].astype(int)
    assert u.min() >= 7 and u.max() <= 32 and v.min() >= 12 and v.max() <= 27
    np.testing.assert_array_equal(X, points[0, v, u])


class _Flat:
    """A colour model whose luminance is given per point (no KD-tree)."""

    def __init__(self, fn):
        self.fn, self.available = fn, True

    def at(self, points):
        return self.fn(points)


def test_the_fit_makes_the_residuals_vanish_at_the_render_and_views_without_texture_have_no_term():
    H = W = 32
    masks = np.zeros((3, H, W), bool)
    masks[:, 4:28, 4:28] = True
    yy, xx = np.mgrid[0:H, 0:W]
    points = np.zeros((3, H, W, 3))
    points[..., 0], points[..., 1] = xx, yy                             # the model point is the pixel
    scan = lambda X: 0.2 + 0.02 * X[:, 0]                               # noqa: E731  a ramp in u
    luma = np.zeros((3, 1, H, W))
    luma[0, 0] = 0.5 * (0.2 + 0.02 * xx) + 0.1                          # the photograph: gain 0.5, bias 0.1
    luma[1, 0] = 0.9 - 0.5 * (0.2 + 0.02 * xx)                          # anti-correlated: gain 0 kept
    luma[2, 0] = luma[0, 0]
    s = linearize_surface(masks, points, _Flat(scan), luma, 100, min_contrast=0.03)
    assert s.counts.tolist() == [100, 100, 100]
    zero = s.view == 0
    np.testing.assert_allclose(s.reference[zero], luma[0, 0][s.points[zero, 1].astype(int), s.points[zero, 0].astype(int)],
                               atol=1e-9)
    one = s.view == 1
    assert np.ptp(s.reference[one]) == 0                                 # gain 0: the photograph's median
    flat = linearize_surface(masks, points, _Flat(lambda X: np.full(len(X), 0.5)), luma, 100, min_contrast=0.03)
    assert flat.counts.tolist() == [0, 0, 0] and len(flat) == 0
    assert (s.scale >= MIN_SPREAD).all()


@pytest.fixture(scope="module")
def group(default_model):
    terms, cams, T_gt, start = photographed_group(default_model, 3)
    return terms, cams, T_gt, start, default_model


def _photometric_only(terms, model, weight=1.0):
    return ImageTerms(terms.renderer, model, terms.photos, edge_weight=0.0, region_weight=0.0,
                      photometric_weight=weight)


def test_the_term_is_off_for_a_model_without_colours(group):
    from dataclasses import replace

    terms, cams, T_gt, start, model = group
    plain = ImageTerms(terms.renderer, replace(model, colors=None), terms.photos, photometric_weight=1.0)
    assert plain.photometric_weight == 0.0 and plain.linearize(torch.as_tensor(start), cams).surface is None
    assert not SurfaceColours(None).available


def test_the_photometric_normal_equations_match_automatic_differentiation(group):
    from torch.func import jacfwd

    terms, cams, T_gt, start, model = group
    photo = _photometric_only(terms, model, 2.0)
    lin = photo.linearize(torch.as_tensor(start), cams)
    assert len(lin.surface) > 500
    centre = start[:3, :3] @ model.center + start[:3, 3]
    weights = np.array([1.0, 0.5, 1.0])
    H, g = normal_equations(photo, lin, start, cams, centre, model.diameter, 3.0, weights)
    zero = torch.zeros(6, dtype=torch.float64)
    e = photometric_residuals(photo, lin, start, zero, cams, centre, model.diameter)
    J = jacfwd(lambda x: photometric_residuals(photo, lin, start, x, cams, centre, model.diameter))(zero)
    s = lin.surface
    c = torch.as_tensor(s.scale)
    w = 2.0 * torch.as_tensor(weights[s.view] / np.maximum(s.counts, 1)[s.view]) * torch.exp(-0.5 * (e / c) ** 2) / c ** 2
    np.testing.assert_allclose(H.numpy(), (J.T @ (w[:, None] * J)).numpy(), rtol=1e-6, atol=1e-9 * float(H.abs().max()))
    np.testing.assert_allclose(g.numpy(), (J.T @ (w * e)).numpy(), rtol=1e-6, atol=1e-9 * float(g.abs().max()))
    # and the cost the descent evaluates is the weighted mean rho of the same residuals
    cost = photo.evaluate(torch.as_tensor(start), cams, lin, 3.0, weights=weights)
    per = np.array([np.mean(1 - np.exp(-0.5 * (e.numpy()[s.view == k] / s.scale[s.view == k]) ** 2)) for k in range(3)])
    np.testing.assert_allclose(cost.photometric, 2.0 * per, rtol=1e-9)


def test_the_photometric_term_alone_recovers_a_rendered_photographs_pose(group):
    """Contour weights 0: only the scan's colours inside the silhouette move the pose, from 4
    degrees and 4 mm off to within 2% of the diameter."""
    from mirefine.eval.metrics import add

    terms, cams, T_gt, start, model = group
    photo = _photometric_only(terms, model)
    cfg = RefineConfig(solver="gauss_newton", iterations=30, image=ImageTermsConfig(photometric_weight=1.0))
    reports = [type("R", (), {"flagged_at": []})() for _ in range(3)]
    _, hist = solve_image(photo, start, cams, model, cfg, reports)
    T = hist["pose"]
    before = add(start[:3, :3], start[:3, 3], T_gt[:3, :3], T_gt[:3, 3], model.vertices) / model.diameter
    after = add(T[:3, :3], T[:3, 3], T_gt[:3, :3], T_gt[:3, 3], model.vertices) / model.diameter
    assert before > 0.04 and after < 0.02, (before, after)


def test_the_settings_are_checked():
    for field, value in (("photometric_weight", -1.0), ("photometric_scale", 0.0), ("photometric_points", 0)):
        with pytest.raises(ConfigError, match=field):
            ImageTermsConfig(**{field: value})


def test_the_gauss_newton_gradient_is_the_gradient_of_the_evaluated_cost(group):
    """``J^T W e`` of the photometric term is the derivative of what ``evaluate`` returns (the cost
    the descent and the history see), through the pose update."""
    from mirefine.refine.descent import pose_update

    terms, cams, T_gt, start, model = group
    photo = _photometric_only(terms, model, 1.5)
    lin = photo.linearize(torch.as_tensor(start), cams)
    centre = start[:3, :3] @ model.center + start[:3, 3]
    weights = np.array([1.0, 0.3, 1.0])
    _, g = normal_equations(photo, lin, start, cams, centre, model.diameter, 3.0, weights)
    delta = torch.zeros(6, dtype=torch.float64, requires_grad=True)
    cost = photo.evaluate(pose_update(delta, start, centre, model.diameter), cams, lin, 3.0, weights=weights)
    (auto,) = torch.autograd.grad(cost.total, delta)
    np.testing.assert_allclose(g.numpy(), auto.numpy(), rtol=1e-6, atol=1e-9 * float(auto.abs().max()))


def test_weight_zero_leaves_the_image_terms_as_they_were(group):
    """Off, the term leaves no trace; on, it only adds its own cost to the contour's (which the
    start contest compares alone)."""
    terms, cams, T_gt, start, model = group
    off = ImageTerms(terms.renderer, model, terms.photos, photometric_weight=0.0)
    on = ImageTerms(terms.renderer, model, terms.photos, photometric_weight=1.0)
    T = torch.as_tensor(start)
    lin_off = off.linearize(T, cams)
    assert lin_off.surface is None and off.luma is None
    a = off.evaluate(T, cams, lin_off, 3.0)
    contour = on.evaluate(T, cams, on.linearize(T, cams, photometric=False), 3.0)
    both = on.evaluate(T, cams, on.linearize(T, cams), 3.0)
    assert (a.photometric == 0).all() and float(contour.total) == float(a.total)
    np.testing.assert_array_equal(contour.per_view, a.per_view)
    assert float(both.total) == pytest.approx(float(a.total) + both.photometric.sum(), rel=1e-12)
    assert both.photometric.sum() > 0
