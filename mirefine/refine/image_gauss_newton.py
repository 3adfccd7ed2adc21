"""A second-order solver for the image terms (``RefineConfig.solver == "gauss_newton"`` with
``loss == "image"``): Levenberg-Marquardt with iteratively reweighted least squares on the 6-DoF
pose update, as :mod:`mirefine.refine.gauss_newton` does for the NOCS loss.

The image cost (:mod:`mirefine.refine.image_terms`) is a weighted sum of robust terms
``a_i rho(e_i, c_i)`` with ``rho(e, c) = 1 - exp(-e^2 / 2c^2)``, over residuals that are smooth
functions of the pose once a render has fixed the rim (its model points, their normals' bins and
the region targets):

* the edge residual: the distance map of the rim point's orientation bin, sampled bilinearly at
  its projection (``c``: the edge scale of the iteration, coarse to fine);
* the region residual: the projection's offset along its normal from the correspondence line's
  target, times the square root of the target's weight (``c = 3``);
* the starts' prior (:class:`mirefine.refine.start_prior.StartPrior`), where there is one: each
  model point's reprojection offset from an agreeing start's (a 2-vector, ``rho`` of its length);
* with the photometric term, each surface point's luminance residual
  (:mod:`mirefine.refine.photometric`; ``c``: the point's scale), its slope the blurred
  photograph's.

Per iteration: render once and fix the rim (``ImageTerms.linearize``); the residuals' Jacobians
with respect to the update ``delta`` (axis-angle rotation about the box centre, translation in
diameters: :func:`mirefine.refine.descent.pose_update`) in closed form through the rim
points' projection and the bilinear samples' slopes (:func:`projection_jacobian`; checked
against automatic differentiation of :func:`residual_parts`); IRLS weights ``w = a exp(-e^2 / 2c^2) / c^2``; the step solves ``(J^T W J + lambda
diag) delta = -J^T W e``; it is accepted where the image cost (with the prior) at the same render
and scale does not rise, else ``lambda`` rises tenfold and the step is tried again
(``RefineConfig.lm_max_rejects``). The edge scale shrinks from ``edge_scale_start`` to
``edge_scale_end`` in ``ImageTermsConfig.gn_scale_steps`` steps, each taken when the pose settles
at the scale before (a step moved it less than ``gn_stage_tolerance`` diameters, or no step lowered
the cost); at the finest scale the solver stops when the pose settles, or at
``RefineConfig.iterations``. The wrong-view checks run at
``RefineConfig.gn_wrong_view_checks``.
"""
from __future__ import annotations

import numpy as np

from mirefine.core.geometry import pose_change
from mirefine.refine.contour import project_rim
from mirefine.refine.descent import pose_update
from mirefine.refine.image_terms import sample_bilinear
from mirefine.refine.photo import bilinear_with_gradient

#: The region residual's robust scale (the image terms' own, :meth:`ImageTerms.evaluate`).
REGION_SCALE = 3.0


def residual_parts(terms, lin, T0, delta, cams, centre, diameter: float, prior=None) -> tuple:
    """The residuals at ``pose_update(delta, T0)`` (torch, differentiable in ``delta``): the edge
    distances ``(M,)``, the weighted region offsets ``(M,)`` and the prior's reprojection offsets
    ``(Q, P, 2)`` (an empty tensor without a prior)."""
    import torch

    T = pose_update(delta, T0, centre, diameter)
    rim = lin.rim
    uv, _ = project_rim(rim, T, cams)
    d = sample_bilinear(terms._edges.to(uv.dtype), rim.view, lin.bins, uv)
    normals = torch.as_tensor(rim.normals, dtype=uv.dtype)
    moved = ((uv - torch.as_tensor(rim.pixels, dtype=uv.dtype)) * normals).sum(1)
    r = (moved - torch.as_tensor(lin.target, dtype=uv.dtype)) * torch.as_tensor(np.sqrt(lin.target_weight),
                                                                                 dtype=uv.dtype)
    if prior is None:
        return d, r, torch.zeros((0, 0, 2), dtype=uv.dtype)
    M = prior.w2c @ T
    cam = torch.einsum("mij,pj->mpi", M[:, :3, :3], prior.points) + M[:, None, :3, 3]
    z = cam[..., 2].clamp(min=1e-6)
    p = torch.stack([prior.K[:, None, 0] * cam[..., 0] / z + prior.K[:, None, 2],
                     prior.K[:, None, 1] * cam[..., 1] / z + prior.K[:, None, 3]], -1) - prior.targets
    return d, r, p


def photometric_residuals(terms, lin, T0, delta, cams, centre, diameter: float):
    """The photometric residuals ``(S,)`` at ``pose_update(delta, T0)`` (torch, differentiable in
    ``delta``; empty without the term)."""
    import torch

    if lin.surface is None or not len(lin.surface):
        return torch.zeros(0, dtype=torch.float64)
    return terms.photometric_residuals(pose_update(delta, T0, centre, diameter), cams, lin.surface)


def projection_jacobian(X, w2c, K, centre, diameter: float):
    """``(uv (N, 2), J (N, 2, 6))``: the pixel positions of the reference-frame points ``X``
    ``(N, 3)`` in the cameras ``w2c`` ``(N, 4, 4)`` (reference to camera) with ``K`` ``(N, 4)``
    (fx fy cx cy), and their derivatives with respect to :func:`pose_update`'s ``delta`` at 0, in
    closed form: the update moves ``X`` by ``-[X - c]x w + diameter tau``, the camera turns that
    by its rotation, the pinhole divides by the depth."""
    R, t = w2c[:, :3, :3], w2c[:, :3, 3]
    cam = np.einsum("nij,nj->ni", R, X) + t
    z = np.maximum(cam[:, 2], 1e-6)
    fx, fy = K[:, 0], K[:, 1]
    uv = np.stack([fx * cam[:, 0] / z + K[:, 2], fy * cam[:, 1] / z + K[:, 3]], 1)
    dpi = np.zeros((len(X), 2, 3))
    dpi[:, 0, 0], dpi[:, 0, 2] = fx / z, -fx * cam[:, 0] / z ** 2
    dpi[:, 1, 1], dpi[:, 1, 2] = fy / z, -fy * cam[:, 1] / z ** 2
    a = X - np.asarray(centre, np.float64)
    skew = np.zeros((len(X), 3, 3))
    skew[:, 0, 1], skew[:, 0, 2], skew[:, 1, 2] = -a[:, 2], a[:, 1], -a[:, 0]
    skew[:, 1, 0], skew[:, 2, 0], skew[:, 2, 1] = a[:, 2], -a[:, 1], a[:, 0]
    move = np.concatenate([-skew, np.broadcast_to(diameter * np.eye(3), (len(X), 3, 3))], 2)   # (N, 3, 6)
    return uv, np.einsum("nij,njk,nkl->nil", dpi, R, move)


def normal_equations(terms, lin, T0, cams, centre, diameter: float, scale: float, weights, prior=None):
    """``(H, g)``, the IRLS normal matrix ``J^T W J`` ``(6, 6)`` and gradient ``J^T W e`` ``(6,)``
    at ``T0`` (module docstring), with the views' ``weights``; the Jacobians in closed form
    (:func:`projection_jacobian`, :func:`bilinear_with_gradient`)."""
    import torch

    T0 = np.asarray(T0, np.float64)
    rim = lin.rim
    W2C = np.asarray(cams.world_to_camera, np.float64)
    Ks = cams.intrinsics_array()
    Xw = rim.points @ T0[:3, :3].T + T0[:3, 3]
    uv, Juv = projection_jacobian(Xw, W2C[rim.view], Ks[rim.view], centre, diameter)
    d, grad = bilinear_with_gradient(terms.photos.edges, rim.view, lin.bins, uv)
    Jd = np.einsum("mk,mkj->mj", grad, Juv)
    sw = np.sqrt(lin.target_weight)
    r = (((uv - rim.pixels) * rim.normals).sum(1) - lin.target) * sw
    Jr = np.einsum("mk,mkj->mj", rim.normals, Juv) * sw[:, None]
    per_point = np.asarray(weights, np.float64)[rim.view] / np.maximum(rim.counts, 1)[rim.view]
    wd = terms.edge_weight * per_point * np.exp(-0.5 * (d / scale) ** 2) / scale ** 2
    wr = terms.region_weight * per_point * np.exp(-0.5 * (r / REGION_SCALE) ** 2) / REGION_SCALE ** 2
    H = (Jd * wd[:, None]).T @ Jd + (Jr * wr[:, None]).T @ Jr
    g = Jd.T @ (wd * d) + Jr.T @ (wr * r)
    surface = lin.surface
    if surface is not None and len(surface):
        Xs = surface.points @ T0[:3, :3].T + T0[:3, 3]
        suv, Js = projection_jacobian(Xs, W2C[surface.view], Ks[surface.view], centre, diameter)
        seen, sgrad = bilinear_with_gradient(terms.luma, surface.view, np.zeros_like(surface.view), suv)
        e = seen - surface.reference
        Je = np.einsum("mk,mkj->mj", sgrad, Js)
        c = surface.scale
        we = (terms.photometric_weight * np.asarray(weights, np.float64)[surface.view]
              / np.maximum(surface.counts, 1)[surface.view] * np.exp(-0.5 * (e / c) ** 2) / c ** 2)
        H = H + (Je * we[:, None]).T @ Je
        g = g + Je.T @ (we * e)
    if prior is not None:
        P = prior.points.numpy()
        Q = len(prior.targets)
        X = np.broadcast_to(P @ T0[:3, :3].T + T0[:3, 3], (Q,) + P.shape).reshape(-1, 3)
        puv, Jp = projection_jacobian(X, np.repeat(prior.w2c.numpy(), len(P), 0), np.repeat(prior.K.numpy(), len(P), 0),
                                      centre, diameter)
        e = puv - prior.targets.numpy().reshape(-1, 2)
        wp = prior.weight / len(P) * np.exp(-0.5 * (e * e).sum(1) / prior.scale ** 2) / prior.scale ** 2
        H = H + np.einsum("n,nki,nkj->ij", wp, Jp, Jp)
        g = g + np.einsum("n,nki,nk->i", wp, Jp, e)
    return torch.as_tensor(H), torch.as_tensor(g)


def solve_image(terms, T_start, cams, model, cfg, reports, prior=None, check_views=None) -> tuple:
    """Levenberg-Marquardt from ``T_start`` (model to the reference camera; module docstring):
    ``(weights, history)`` as :func:`mirefine.refine.image_refine._descend` returns them.
    ``check_views(terms, T, cams, lin, scale, icfg, reports, iteration)`` gives new view weights
    at the wrong-view checks."""
    import torch

    icfg = cfg.image
    diameter = model.diameter
    centre = T_start[:3, :3] @ model.center + T_start[:3, 3]
    radius = 0.5 * diameter
    V = len(cams)
    weights = np.ones(V)
    lam = float(cfg.lm_damping)
    steps = int(icfg.gn_scale_steps)
    hist = {"loss_history": [], "scale_history": [], "residual_history": [], "pose_history": [],
            "iterations": 0, "converged": False}
    T = np.asarray(T_start, dtype=np.float64).copy()

    def cost(P, lin, scale):
        with torch.no_grad():
            Pt = torch.as_tensor(P)
            c = terms.evaluate(Pt, cams, lin, scale, weights=weights)
            total = float(c.total) + (0.0 if prior is None else float(prior.cost(Pt)))
        return total, c

    stage = 0                                           # the scale's step: it advances when the pose settles
    for it in range(int(cfg.iterations)):
        scale = icfg.edge_scale(stage, steps)
        lin = terms.linearize(torch.as_tensor(T), cams)
        if it in cfg.gn_wrong_view_checks and V > 1 and check_views is not None:
            weights = check_views(terms, torch.as_tensor(T), cams, lin, scale, icfg, reports, it)
        base, c0 = cost(T, lin, scale)
        hist["pose_history"].append(T.copy())
        hist["loss_history"].append(base)
        hist["scale_history"].append(scale)
        used = weights > 0
        hist["residual_history"].append(float(np.nanmedian(c0.edge_px[used]))
                                        if np.any(np.isfinite(c0.edge_px[used])) else float("nan"))
        hist["iterations"] = it + 1
        if len(lin.rim) == 0:
            break
        H, g = normal_equations(terms, lin, T, cams, centre, diameter, scale, weights, prior)
        accepted, move = False, 0.0
        for _ in range(int(cfg.lm_max_rejects) + 1):
            A = H + lam * torch.diag(torch.diagonal(H)) + 1e-12 * torch.eye(6, dtype=torch.float64)
            delta = -torch.linalg.solve(A, g)
            if not torch.isfinite(delta).all():
                raise FloatingPointError(f"image gauss_newton: non-finite step at iteration {it}")
            T_new = pose_update(delta, T, centre, diameter).numpy()
            move = pose_change(T, T_new, radius) / diameter
            if move <= icfg.gn_max_step and cost(T_new, lin, scale)[0] <= base:
                accepted = True
                lam = max(lam / 10.0, 1e-9)
                break
            lam *= 10.0
        if accepted:
            T = T_new
        if not accepted or move < icfg.gn_stage_tolerance:   # settled at this scale
            if stage == steps - 1:
                hist["converged"] = True
                break
            stage += 1
    hist["pose"] = T
    return weights, hist
