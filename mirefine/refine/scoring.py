"""Scoring poses of the group's object against its cropped predictions: the paper's loss at a pose,
the agreement (the fraction of the predicted pixels a render explains) and the paper's
reference-frame score. Every stage of the refiner that compares poses goes through here."""
from __future__ import annotations

import numpy as np

from mirefine.refine.loss import multiview_nocs_loss


class Scorer:
    """Renders poses with ``renderer`` (of ``render_model``, the decimated mesh) and scores them
    with the settings of ``config`` (:class:`mirefine.refine.config.RefineConfig`) for an object of
    ``diameter`` (model units)."""

    #: Renders without gradient kept per (pose, cameras): the contest renders some candidates in the
    #: same crops twice (the paper's score and the agreement).
    CACHED_RENDERS = 8

    def __init__(self, renderer, render_model, config, diameter: float):
        from collections import OrderedDict

        self.renderer, self.render_model, self.config, self.diameter = renderer, render_model, config, float(diameter)
        self._renders: OrderedDict = OrderedDict()

    def render(self, model_to_world, cameras):
        """``renderer.render``, remembered for poses without gradient (a render is a function of
        the pose and the cameras)."""
        import torch

        if isinstance(model_to_world, torch.Tensor) and model_to_world.requires_grad and torch.is_grad_enabled():
            return self.renderer.render(model_to_world, cameras)
        T = np.asarray(model_to_world.detach().cpu() if isinstance(model_to_world, torch.Tensor) else model_to_world,
                       dtype=np.float64)
        key = (T.tobytes(), np.asarray(cameras.intrinsics_array(), np.float64).tobytes(),
               np.asarray(cameras.world_to_camera, np.float64).tobytes())
        if key in self._renders:
            self._renders.move_to_end(key)
            return self._renders[key]
        out = self.renderer.render(model_to_world, cameras)
        self._renders[key] = out
        if len(self._renders) > self.CACHED_RENDERS:
            self._renders.popitem(last=False)
        return out

    def evaluate(self, model_to_world, cameras, points, mask, scale=None, weights=None, out=None):
        """Render at ``model_to_world`` (torch, may require grad) in ``cameras`` and evaluate the
        loss against ``points`` and ``mask`` (:class:`mirefine.refine.crops.CroppedViews`' fields):
        ``(LossTerms, RenderOutput)``. ``out``: that render when already taken (not rendered
        again)."""
        if out is None:
            out = self.render(model_to_world, cameras)
        rendered_mask = out.mask if self.config.mask_gradient else out.mask.detach()
        return multiview_nocs_loss(out.points(self.render_model), rendered_mask, points, mask, scale=scale,
                                   scale_factor=self.config.scale_factor, view_weights=weights), out

    def _explained(self, terms):
        """Per pixel 1 where the render overlaps with a residual below ``score_scale`` diameters."""
        return ((terms.residuals > 0) & (terms.residuals < self.config.score_scale * self.diameter)).float()

    def agreement(self, model_to_world, cameras, points, mask, weights, terms=None) -> float:
        """Fraction of the used views' predicted pixels that the render overlaps with a residual
        below ``score_scale`` x diameter (higher is better; comparable across poses). ``terms``:
        the pose's :class:`LossTerms` when already evaluated (their residuals do not depend on
        the scale or the view weights)."""
        import torch

        if terms is None:
            with torch.no_grad():
                terms, _ = self.evaluate(torch.as_tensor(model_to_world), cameras, points, mask, weights=weights)
        w = torch.as_tensor(weights, dtype=torch.float32)[:, None, None]
        seen = (mask * w).sum()
        return float((self._explained(terms) * w).sum() / seen) if seen > 0 else 0.0

    def view_agreement(self, model_to_world, cameras, points, mask) -> np.ndarray:
        """Per view, :meth:`agreement`'s fraction of its own predicted pixels (0 for an empty mask)."""
        import torch

        with torch.no_grad():
            terms, _ = self.evaluate(torch.as_tensor(model_to_world), cameras, points, mask)
        return (self._explained(terms).sum(dim=(1, 2)) / mask.sum(dim=(1, 2)).clamp(min=1)).numpy()

    def paper_scores(self, model_to_world, cropped, scale: float):
        """The paper's reference-frame criterion for candidate model-to-world poses:

            score(T) = (1/K) sum_f [ L_f(T) / IoU(S~_f, S(T)) ]

        ``L_f`` is view f's loss (sum of rho at the fixed ``scale``) with the candidate carried into
        view f of ``cropped`` (:class:`mirefine.refine.crops.CroppedViews`); frames with zero loss
        (no overlap: degenerate) are left out and K counts the others. A candidate with no counted
        frame scores inf. Returns ``scores (C,)``, ``losses (C, V)`` and ``ious (C, V)``."""
        import torch

        n = len(model_to_world)
        cams = cropped.cameras()
        views = len(cropped.world_to_camera)
        scores, losses, ious = np.full(n, np.inf), np.zeros((n, views)), np.zeros((n, views))
        with torch.no_grad():
            for r, T in enumerate(model_to_world):
                terms, _ = self.evaluate(torch.as_tensor(T), cams, cropped.points, cropped.mask, scale=scale)
                losses[r] = terms.per_view.numpy()
                ious[r] = terms.iou.numpy()
                counted = (losses[r] > 0) & (ious[r] > 0)
                if counted.any():
                    scores[r] = float(np.mean(losses[r][counted] / ious[r][counted]))
        return scores, losses, ious
