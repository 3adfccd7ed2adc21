"""A second-order solver for the paper's loss (``RefineConfig.solver == "gauss_newton"``):
Levenberg-Marquardt with iteratively reweighted least squares on the 6-DoF pose update.

The loss is a sum of robust squared 3D residuals ``rho(|p~ - X(T)|, c)`` over the pixels where
the predicted and the rendered masks overlap (:mod:`mirefine.refine.loss`). Per iteration:

1. **Render once** (no gradient) at the current pose: the mask, the hit triangle of every pixel
   (``RenderOutput.prim``) and, through :class:`mirefine.refine.scoring.Scorer`, the paper's loss
   with its scale ``c = scale_factor * median(e)`` and each view's symmetric variant.
2. **Jacobians in closed form**: the rendered point of a pixel is the intersection of its fixed
   ray with the hit triangle, posed. :func:`hit_points` intersects the rays with the model-frame
   triangles in torch (float64) and :func:`hit_jacobians` gives its derivative through the pose
   update (``(N, 3, 6)`` for all overlap pixels at once, no renderer derivative needed).
3. **IRLS step**: with ``rho(e) = 1 - exp(-e^2 / 2c^2)`` the weights are ``w = exp(-e^2 / 2c^2) / c^2``
   (rho'(e) / e, up to the constant), the step solves ``(J^T W J + lambda diag(J^T W J)) delta =
   J^T W r``. The update is :func:`mirefine.refine.descent.compose_update`'s (rotation about the
   box centre, translation in diameters), here with an axis-angle rotation.
4. **Step acceptance** (``RefineConfig.gn_accept``): a step is accepted when the paper's loss at
   the iteration's ``c`` does not rise (``loss``), or the *coverage loss* (``coverage``: every
   predicted pixel of a used view costs 1 unless the render overlaps it, then ``rho``; it cannot
   gain by sliding off the prediction, but rejected more good steps: on the synthetic groups of
   the cat and the can, median ADD 0.42% of the diameter against 0.36% with ``loss`` and 0.34%
   with Adam, docs/benchmarks.md). A rejected step raises ``lambda`` tenfold and is tried again
   (``RefineConfig.lm_max_rejects``); an accepted one lowers it and its render serves the next
   iteration.

Stopping: the pose moved less than ``RefineConfig.gn_tolerance`` diameters, or
``RefineConfig.iterations`` iterations (the cap). The wrong-view checks run at
``RefineConfig.gn_wrong_view_checks`` and the safeguard as in the Adam descent
(:mod:`mirefine.refine.descent`), with which this shares its inputs and its :class:`Descent`.
A descent that settles before a check is due runs that check at the settled pose, and goes on
where it drops or re-admits a view: Gauss-Newton often settles in one or two steps, and a view
whose predictions are wrong would otherwise never be checked (Adam, at 50 steps, always is).
"""
from __future__ import annotations

from dataclasses import replace
from typing import Sequence

import numpy as np

from mirefine.core.geometry import Cameras, pose_change
from mirefine.refine.crops import CroppedViews
from mirefine.refine.descent import Descent, check_views, pose_update  # noqa: F401  (pose_update: this API)
from mirefine.refine.loss import rho
from mirefine.refine.scoring import Scorer


def pixel_rays(cameras: Cameras):
    """``(V, H, W, 3)`` float64 camera-frame ray directions ``((u - cx)/fx, (v - cy)/fy, 1)``
    through the pixel centres, as the renderer traces them."""
    import torch

    K = torch.as_tensor(cameras.intrinsics_array(), dtype=torch.float64)        # (V, 4) fx fy cx cy
    v, u = torch.meshgrid(torch.arange(cameras.height, dtype=torch.float64),
                          torch.arange(cameras.width, dtype=torch.float64), indexing="ij")
    x = (u[None] - K[:, 2, None, None]) / K[:, 0, None, None]
    y = (v[None] - K[:, 3, None, None]) / K[:, 1, None, None]
    return torch.stack([x, y, torch.ones_like(x)], -1)


def hit_points(model_to_cameras, rays, view, triangles):
    """``(N, 3)`` model-frame points where each ray (camera-frame direction ``rays (N, 3)`` from
    the origin of camera ``view[n]``) meets its triangle ``triangles (N, 3, 3)`` (model frame),
    with ``model_to_cameras (V, 4, 4)`` (torch, differentiable): Moeller-Trumbore in the model
    frame, the triangle's plane extended beyond its edges."""
    import torch

    R = model_to_cameras[:, :3, :3]
    t = model_to_cameras[:, :3, 3]
    origin = -torch.einsum("vji,vj->vi", R, t)[view]                  # camera centres, model frame
    d = torch.einsum("nji,nj->ni", R[view], rays)
    a, b, c = triangles[:, 0], triangles[:, 1], triangles[:, 2]
    e1, e2 = b - a, c - a
    pvec = torch.cross(d, e2, dim=1)
    inv_det = 1.0 / (e1 * pvec).sum(1)
    tvec = origin - a
    b1 = (tvec * pvec).sum(1) * inv_det
    qvec = torch.cross(tvec, e1, dim=1)
    b2 = (d * qvec).sum(1) * inv_det
    return a + b1[:, None] * e1 + b2[:, None] * e2


def hit_jacobians(T, model_to_cameras, rays, view, triangles, points, centre, diameter: float):
    """``(N, 3, 6)`` derivatives of :func:`hit_points` with respect to :func:`pose_update`'s
    ``delta`` at 0, in closed form. ``T``: the model-to-reference pose, ``model_to_cameras``
    ``(V, 4, 4)`` the views' ``Xi_f @ T``, ``points`` ``(N, 3)`` the current hits (model frame).

    A fixed point ``Y`` of the reference frame has model coordinates ``T^-1 U(delta)^-1 Y``,
    which move by ``dX = R_T^T ([Y - c]x w - diameter tau)``; the ray's hit slides along the
    ray's model-frame direction ``u`` to stay on the triangle's plane (normal ``n``):
    ``dX_hit = (I - u n^T / (n . u)) dX``."""
    import torch

    T = torch.as_tensor(T, dtype=torch.float64)
    Rt = T[:3, :3].transpose(0, 1)                                   # reference -> model rotation
    Y = points @ T[:3, :3].transpose(0, 1) + T[:3, 3]                  # hits in the reference frame
    arm = Y - torch.as_tensor(centre, dtype=torch.float64)
    zero = torch.zeros_like(arm[:, 0])
    skew = torch.stack([torch.stack([zero, -arm[:, 2], arm[:, 1]], 1), torch.stack([arm[:, 2], zero, -arm[:, 0]], 1),
                        torch.stack([-arm[:, 1], arm[:, 0], zero], 1)], 1)              # [Y - c]x
    free = torch.cat([torch.einsum("ij,njk->nik", Rt, skew), (-diameter * Rt).expand(len(points), 3, 3)], 2)
    u = torch.einsum("nji,nj->ni", model_to_cameras[view, :3, :3], rays)
    n = torch.cross(triangles[:, 1] - triangles[:, 0], triangles[:, 2] - triangles[:, 0], dim=1)
    project = torch.eye(3, dtype=torch.float64) - u[:, :, None] * n[:, None, :] / (n * u).sum(1)[:, None, None]
    return project @ free


def rescaled(terms, weights, scale_factor: float):
    """``terms`` (:class:`mirefine.refine.loss.LossTerms`, evaluated at a fixed scale) at the
    paper's scale ``scale_factor * median(e)`` of their own residuals, without rendering again."""
    import torch

    e = terms.residuals
    w = torch.as_tensor(np.asarray(weights), dtype=e.dtype)[:, None, None]
    active = (e > 0) & (w > 0)
    if not active.any():
        return replace(terms, scale=float("nan"))
    c = float(scale_factor * e[active].median())
    per_view = (rho(e, c) * (e > 0) * w).sum((1, 2))
    return replace(terms, total=per_view.sum(), per_view=per_view, scale=c)


def solve(scorer: Scorer, T_pr: np.ndarray, cameras: Cameras, cropped: CroppedViews, reference: int,
          reports: Sequence, centre_model, image=None) -> Descent:
    """Levenberg-Marquardt from the start ``T_pr`` (model to the reference camera); the arguments
    are :func:`mirefine.refine.descent.descend`'s (module docstring). With ``image``
    (:class:`mirefine.refine.descent.ImageLoss`, ``nocs+image``) the loss is the Adam descent's:
    the NOCS loss over its value at the start plus ``image.weight`` times the image cost per view;
    the image terms add their normal equations (:mod:`mirefine.refine.image_gauss_newton`, one
    render of them per iteration) and their edge scale steps from coarse to fine as the pose
    settles; the solver stops at the finest, when a step moves less than
    ``ImageTermsConfig.gn_stage_tolerance``."""
    import torch

    from mirefine.refine.image_gauss_newton import normal_equations as image_normal_equations

    cfg = scorer.config
    diameter = scorer.diameter
    points, mask = cropped.points, cropped.mask
    centre = T_pr[:3, :3] @ centre_model + T_pr[:3, 3]
    V = len(cameras)
    rays = pixel_rays(cameras)
    w2c = torch.as_tensor(np.array(cameras.world_to_camera, dtype=np.float64))
    vertices = torch.as_tensor(np.array(scorer.render_model.vertices, dtype=np.float64))
    faces = torch.as_tensor(np.array(scorer.render_model.faces, dtype=np.int64))
    pred_pixels = mask.sum((1, 2)).double().numpy()
    out = Descent(np.asarray(T_pr, dtype=np.float64).copy(), np.ones(V))
    radius = 0.5 * diameter
    lam = float(cfg.lm_damping)

    def evaluate(T, scale=None):
        with torch.no_grad():
            return scorer.evaluate(torch.as_tensor(T), cameras, points, mask, scale=scale, weights=out.weights)

    def coverage(terms) -> float:                   # per_view carries the view weights already
        return float(np.sum(out.weights * (pred_pixels - terms.overlap.numpy())) + terms.per_view.sum())

    T = out.pose
    current = evaluate(T)
    first = current[0]
    norm = max(float(first.total), 1e-9)
    steps = int(image.config.gn_scale_steps) if image is not None else 1
    stage = 0

    def image_cost(P, lin, scale) -> float:        # image.weight times the image cost per view
        with torch.no_grad():
            c = image.terms.evaluate(torch.as_tensor(P), image.cameras, lin, scale, weights=out.weights)
        return image.weight * float(c.total) / len(image.cameras)
    pending = sorted(int(k) for k in cfg.gn_wrong_view_checks) if V > 1 else []

    def run_check(it) -> bool:
        """The wrong-view check at iteration ``it``; True where it changed the views' weights."""
        nonlocal current
        new = check_views(scorer, torch.as_tensor(T), cameras, cropped, reference, reports, it)
        if np.array_equal(new, out.weights):
            return False
        out.weights = new
        current = evaluate(T)
        return True

    for it in range(int(cfg.iterations) + 1):
        if pending and it >= pending[0]:
            pending.pop(0)
            run_check(it)
        if it == int(cfg.iterations):
            break
        terms, render = current
        c = terms.scale
        if not np.isfinite(c) or c <= 0:
            break
        out.pose_history.append(T.copy())
        out.loss_history.append(float(terms.total))
        out.scale_history.append(c)
        used = torch.as_tensor(out.weights > 0)[:, None, None]
        sel = (terms.residuals > 0) & used & (render.prim >= 0)
        out.residual_history.append(float(terms.residuals[sel].median()) if sel.any() else float("nan"))
        if not sel.any():
            break
        view, yy, xx = torch.nonzero(sel, as_tuple=True)
        pred = points[terms.symmetry, torch.arange(V)] if points.dim() == 5 else points
        target = pred[view, yy, xx].double()
        tri = vertices[faces[render.prim[view, yy, xx]]]
        ray = rays[view, yy, xx]

        M = w2c @ torch.as_tensor(T)
        X0 = hit_points(M, ray, view, tri)
        J = hit_jacobians(T, M, ray, view, tri, X0, centre, diameter)       # (N, 3, 6)
        r = target - X0
        e2 = (r * r).sum(1)
        w = torch.exp(-0.5 * e2 / c ** 2) / c ** 2 * torch.as_tensor(out.weights)[view]
        H = torch.einsum("n,nij,nik->jk", w, J, J)
        g = torch.einsum("n,nij,ni->j", w, J, r)
        mode = cfg.gn_accept
        base = coverage(terms) if mode == "coverage" else float(terms.total)
        extra = 0.0
        if image is not None:                           # the photographs' terms, the NOCS loss normalized
            edge_scale = image.config.edge_scale(stage, steps)
            lin = image.terms.linearize(torch.as_tensor(T), image.cameras)
            Hi, gi = image_normal_equations(image.terms, lin, T, image.cameras, centre, diameter, edge_scale,
                                            out.weights)
            k = image.weight / len(image.cameras)
            H, g = H / norm + k * Hi, g / norm - k * gi   # g here is -J^T W e of the image residuals' sign
            extra = image_cost(T, lin, edge_scale)
            image.history.append(extra)
            base = base / norm + extra
        accepted, move = False, 0.0
        for _ in range(int(cfg.lm_max_rejects) + 1):
            A = H + lam * torch.diag(torch.diagonal(H)) + 1e-12 * torch.eye(6, dtype=torch.float64)
            delta = torch.linalg.solve(A, g)
            if not torch.isfinite(delta).all():
                raise FloatingPointError(f"gauss_newton: non-finite step at iteration {it}")
            T_new = pose_update(delta, T, centre, diameter).numpy()
            trial = evaluate(T_new, scale=c)
            value = coverage(trial[0]) if mode == "coverage" else float(trial[0].total)
            if image is not None:
                value = value / norm + image_cost(T_new, lin, edge_scale)
            if value <= base:
                accepted = True
                lam = max(lam / 10.0, 1e-9)
                break
            lam *= 10.0
        out.iterations = it + 1
        if accepted:
            move = pose_change(T, T_new, radius) / diameter
            T = T_new
            current = (rescaled(trial[0], out.weights, cfg.scale_factor), trial[1])      # no second render
        if image is not None and stage < steps - 1:
            if not accepted or move < image.config.gn_stage_tolerance:
                stage += 1                              # settled at this edge scale: the next, finer one
            continue
        if not accepted or move < (cfg.gn_tolerance if image is None else image.config.gn_stage_tolerance):
            # no step lowers the loss, or the pose settled (each render of the image terms moves their
            # rim): a minimum, unless a wrong-view check still due changes the views
            if pending:
                pending.pop(0)
                if run_check(it + 1):
                    continue
                pending.clear()                         # the same pose would give the same answer
            out.converged = True
            break
    out.pose = T
    out.render = current[1]
    if cfg.keep_better:                 # both poses' residuals are at hand: no render
        out.agreement_init, out.agreement_final = (scorer.agreement(P, cameras, points, mask, out.weights, terms=t)
                                                   for P, t in ((T_pr, first), (out.pose, current[0])))
        if out.agreement_init > out.agreement_final:
            out.set_aside, out.pose = out.pose, np.asarray(T_pr, dtype=np.float64).copy()
            out.kept_initial = True
            out.render = None
    return out
