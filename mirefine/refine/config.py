"""Settings of the refiner: one frozen dataclass, the one place of every default (the CLI reads its
defaults and help texts from here)."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mirefine.core.errors import ConfigError
from mirefine.init.multiview_pnp import MultiViewPnPConfig
from mirefine.init.pnp import PnPConfig
from mirefine.models import DEFAULT_FACE_COUNT
from mirefine.render.backends import BACKEND_NAMES
from mirefine.render.softras import SoftRasConfig

#: The losses the refiner minimizes: ``nocs`` the paper's (rendered vs predicted NOCS), ``image``
#: the image terms alone (silhouette edges and colour regions against the photographs, no network),
#: ``nocs+image`` both, ``auto`` nocs+image where every view has its photograph, else nocs;
#: ``consensus`` no renders at all: the robust multi-view consensus of the views' starting poses
#: (:mod:`mirefine.init.consensus`).
LOSSES = ("nocs", "image", "nocs+image", "auto", "consensus")
#: The losses that start from given poses instead of a network's predictions.
START_LOSSES = ("image", "consensus")
#: The consensus candidates of the image loss's start contest (``ImageTermsConfig.consensus``).
CONSENSUS_KINDS = ("robust", "mean")
#: How a consensus candidate is made of its starts (``ImageTermsConfig.fusion``).
FUSIONS = ("mean", "reprojection")
#: When every start made into one pose competes too (``ImageTermsConfig.contest_all``).
CONTEST_ALL = ("never", "unagreed", "always")
#: What decides between the image loss's start and its descent (``ImageTermsConfig.judge``).
JUDGES = ("none", "cost", "views")
#: The descent's solvers: the paper's Adam, or Levenberg-Marquardt (:mod:`mirefine.refine.gauss_newton`).
SOLVERS = ("adam", "gauss_newton")
#: What a Levenberg-Marquardt step must not raise (:mod:`mirefine.refine.gauss_newton`).
GN_ACCEPT = ("loss", "coverage")


@dataclass(frozen=True)
class ImageTermsConfig:
    """Settings of the image terms (:mod:`mirefine.refine.image_terms`) and of the image-only
    refinement (:mod:`mirefine.refine.image_refine`). Sizes are fractions of the crop's side unless
    they say pixels.

    Attributes:
        crop_margin: the photograph's crop frames the model's projection at the start with this
            margin (the start may be off by a fifth of the object's size and more).
        rim_points: rim points per view and render.
        edge_weight, region_weight: weights of the edge and the colour-region term.
        line_length: half-length of the correspondence lines along the rim normals.
        band: width of the background band of the colour model.
        relinearize_every: steps between renders (the rim and the region targets are fixed in
            between; only their projection moves).
        edge_scale_start, edge_scale_end: the edge term's robust scale in crop pixels, shrinking
            linearly over the descent (coarse to fine).
        contest_scale: the edge scale at which the starting candidates are compared.
        gn_scale_steps: with ``RefineConfig.solver == "gauss_newton"``, the edge scales over which
            the edge scale steps from ``edge_scale_start`` to ``edge_scale_end``
            (:mod:`mirefine.refine.image_gauss_newton`: one render per iteration, the next step
            when the pose settles at this one).
        gn_stage_tolerance: Gauss-Newton moves to the next, finer scale when a step moved the
            pose less than this fraction of the diameter (or no step lowered the cost), and stops
            there at the last one (each render moves the rim's sampling, so the steps do not shrink
            to ``RefineConfig.gn_tolerance``'s NOCS precision).
        gn_max_step: the largest step Gauss-Newton takes, in diameters (``pose_change`` at the
            radius): a longer one is damped, as a refused one is.
        consensus: the consensus candidates of the image loss's contest: ``robust`` (the robust
            consensus, :mod:`mirefine.init.consensus`, and the group's other clusters of at
            least two agreeing starts) or ``mean`` (the mean of all starts and the mean of those
            within a quarter diameter of the start most others are that near, with symmetric
            starts brought to the first view's frame).
        fusion: how a consensus candidate is made of its agreeing starts: ``mean`` (their mean
            pose in the medoid's symmetric frame) or ``reprojection`` (the pose whose projection
            in each of their views best matches that view's own projection of the model:
            :func:`mirefine.init.consensus.reprojection_fusion`; one view's depth fixed by the
            others' lateral evidence). Also the pose of ``loss="consensus"``.
        prior_weight: the image descent's tie to the starts: per view whose start agrees with the
            contest's winner (within 0.1 d, ADD(-S)), ``prior_weight`` times the mean robust
            distance (``rho`` at ``prior_scale`` crop pixels) between the model's projection at
            the pose and at that start. 0: the photographs alone.
        prior_scale: see ``prior_weight``, crop pixels.
        prior_support: the prior holds only where at least this many starts agree with the
            contest's winner (a lone start is no corroborated evidence).
        prior_precision: the prior is as strong as the agreeing starts are precise: its weight is
            ``prior_weight * min(1, (prior_scale / sigma)^2)``, ``sigma`` the crop pixels by which
            the starts' projections scatter about their mean (the inverse-variance weight;
            :mod:`mirefine.refine.start_prior`). False: ``prior_weight`` wherever they agree.
        photometric_weight: the photometric term (:mod:`mirefine.refine.photometric`): the scan's
            colours inside the silhouette against the photographs' luminance, per view an affine
            map from one to the other fitted at each render; per view this weight times the mean
            robust residual of its surface points. 0 (the default): off; a model without colours
            has none.
        photometric_points: surface points per view and render of the photometric term.
        photometric_scale: the photometric residual's robust scale, as a multiple of the
            photograph's robust luminance spread over the view's surface points.
        photometric_contrast: a view gets the photometric term only where the scan's luminance
            at its surface points has at least this standard deviation (texture to align).
        judge: with ``loss="image"``, what decides between the contest's winner and the
            descent's pose: ``none`` (the descent's pose), ``cost`` (the lower image cost, each
            pose rendered on crops of its own at ``contest_scale``) or ``views`` (the descent's
            pose where its image cost is lower in a strict majority of the views, each pose on
            crops of its own).
        contest_all: with ``consensus="robust"``, when all the starts made into one pose
            (``fusion``) also competes: ``never``, ``unagreed`` (where no two starts agree within
            0.1 d, as starts that are all right but noisy in depth do: the consensus is then one
            of them) or ``always`` (where the starts fall into several clusters).
        contest_loose: with ``consensus="robust"``, the robust consensus at this looser
            agreement threshold (a fraction of the diameter; 0: none) also competes where its
            inliers differ from the consensus's: starts that are right but too noisy in depth to
            agree within 0.1 d are averaged, starts 0.3 d and more off (flips, other objects) are
            still left out.
        contest_views: each view's own start also enters the contest (off: only the consensus
            candidates compete). Off: the image cost ranks one view's start, right in
            its own view and carrying its bias and depth error into the others, too often above
            the consensus (docs/benchmarks.md, image_synth).
        wrong_view_cost: a view whose mean cost per rim point (0 to edge_weight + region_weight)
            exceeds this and ``wrong_view_ratio`` times the group's median at a wrong-view check
            gets weight 0 (occluded or wrongly calibrated), and is re-admitted when it fits again.
        wrong_view_ratio: see ``wrong_view_cost``.
        near_px: a view's reported score is the fraction of its rim points within this many crop
            pixels of an edge of their orientation at the refined pose.
        start_agreement: with ``loss="nocs+image"``, the NOCS start contest's candidates (each
            view's own pose, the joint PnP's winner and runners-up) are ranked by their image cost
            among those whose agreement with the predictions is at least this fraction of the best
            candidate's; 1 keeps the agreement's pick (the image cost only breaks its ties), 0
            lets the image cost alone choose.
        accept: with ``loss="nocs+image"``, the photographs judge the descent: its pose is
            returned only where its image cost (at ``contest_scale``, on crops and a render of its
            own, as the contest compares candidates) is not above the start's; else the start is,
            as the safeguard (``RefineConfig.keep_better``) does when the predictions agree less.
            The descent's own loss cannot be the test: it falls in nearly every group, also where
            the network's biased predictions pull a right start off. Off by default: on the
            synthetic validation scenes it changed no result and cost two renders per group
            (docs/history/2026-12-23-acceptance.md).
        overrule: with ``loss="nocs+image"``, where the safeguard (``RefineConfig.keep_better``)
            would return the start because it agrees better with the predictions, the photographs
            decide instead: the refined pose stays where its image cost (as ``accept`` computes
            it) is below the start's. On by default: the safeguard alone vetoes every move the
            photographs make away from a network's biased predictions; on the synthetic validation
            scenes it held the median ADD(-S) at 4-6% of the diameter where the photographs,
            allowed to overrule it, reach 0.6-1.7% (docs/history/2026-12-23-overrule.md).
    """

    crop_margin: float = 0.5
    rim_points: int = 200
    edge_weight: float = 1.0
    region_weight: float = 1.0
    line_length: float = 0.08
    band: float = 0.15
    relinearize_every: int = 3
    edge_scale_start: float = 8.0
    edge_scale_end: float = 1.5
    contest_scale: float = 4.0
    gn_scale_steps: int = 4
    gn_stage_tolerance: float = 2e-3
    gn_max_step: float = 0.1
    consensus: str = "robust"
    fusion: str = "reprojection"
    prior_weight: float = 0.3
    prior_scale: float = 4.0
    prior_support: int = 2
    prior_precision: bool = False
    photometric_weight: float = 0.0
    photometric_points: int = 300
    photometric_scale: float = 1.0
    photometric_contrast: float = 0.03
    judge: str = "none"
    contest_all: str = "never"
    contest_loose: float = 0.25
    contest_views: bool = False
    wrong_view_cost: float = 0.8
    wrong_view_ratio: float = 2.0
    near_px: float = 2.0
    start_agreement: float = 0.5
    accept: bool = False
    overrule: bool = True

    def edge_scale(self, iteration: int, iterations: int) -> float:
        """The edge term's robust scale at ``iteration`` of ``iterations``: linear from
        ``edge_scale_start`` to ``edge_scale_end``."""
        frac = iteration / max(iterations - 1, 1)
        return self.edge_scale_start * (1 - frac) + self.edge_scale_end * frac

    def __post_init__(self):
        for name in ("crop_margin", "line_length", "band", "edge_scale_start", "edge_scale_end", "contest_scale",
                     "wrong_view_ratio", "near_px", "prior_scale", "gn_stage_tolerance", "gn_max_step",
                     "photometric_scale"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v > 0):
                raise ConfigError("ImageTermsConfig", name, f"must be > 0, got {v!r}")
        for name in ("edge_weight", "region_weight", "wrong_view_cost", "prior_weight", "contest_loose",
                     "photometric_weight", "photometric_contrast"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v >= 0):
                raise ConfigError("ImageTermsConfig", name, f"must be >= 0, got {v!r}")
        for name, allowed in (("fusion", FUSIONS), ("judge", JUDGES), ("contest_all", CONTEST_ALL)):
            if getattr(self, name) not in allowed:
                raise ConfigError("ImageTermsConfig", name, f"must be one of {allowed}, got {getattr(self, name)!r}")
        if self.consensus not in CONSENSUS_KINDS:
            raise ConfigError("ImageTermsConfig", "consensus", f"must be one of {CONSENSUS_KINDS}, got {self.consensus!r}")
        if not (0.0 <= self.start_agreement <= 1.0):
            raise ConfigError("ImageTermsConfig", "start_agreement", f"must be in [0, 1], got {self.start_agreement!r}")
        if self.edge_weight + self.region_weight <= 0:
            raise ConfigError("ImageTermsConfig", "edge_weight", "edge_weight + region_weight must be > 0")
        for name in ("rim_points", "relinearize_every", "prior_support", "gn_scale_steps", "photometric_points"):
            v = getattr(self, name)
            if isinstance(v, bool) or int(v) != v or v < 1:
                raise ConfigError("ImageTermsConfig", name, f"must be an integer >= 1, got {v!r}")


@dataclass(frozen=True)
class RefineConfig:
    """Settings of the refiner.

    Attributes:
        iterations: maximum optimization steps (the paper: 50).
        lr_rotation: Adam step size of the 6D rotation parameters (about radians per step).
        lr_translation: Adam step size of the translation, in model diameters per step.
        lr_final_fraction: cosine schedule from the learning rates down to this fraction of them.
        scale_factor: the loss scale ``c = scale_factor * median(e)`` (the paper: 2).
        reference_scale: fixed ``c`` for scoring start candidates, as a fraction of the diameter.
            With the median-based ``c`` the mean rho is nearly the same for every candidate (it
            normalizes itself), so it cannot rank them; at 5% rho saturates near 1 for any
            candidate off by about 10%. docs/refinement.md gives the measurement behind 15%.
        score_scale: a view's reported ``score`` (and the agreement that decides the start and
            the safeguard) counts predicted pixels whose residual is below this fraction of the
            diameter.
        render_size: crop and render resolution in pixels (the paper: 128).
        crop_margin: the crop's side is the predicted mask box's longer side times 1 + this.
        faces: the rendered mesh is decimated to about this many faces (the paper: 1000).
        wrong_view_ratio: a view is dropped as wrong when its median 3D residual is above this
            many times the reference view's ...
        wrong_view_floor: ... and above this fraction of the diameter,
        wrong_view_min_iou: or when its predicted and rendered masks have an IoU below this.
        wrong_view_checks: iterations at which views are checked (dropped or re-admitted). Not at
            0: the reference's initial pose, carried into the other views, can be off enough to
            make good views look wrong.
        early_stop_tol: stop when the pose moved less than this (fraction of the diameter, at
            the object's surface) for ``early_stop_patience`` consecutive iterations.
        early_stop_patience: see ``early_stop_tol``.
        keep_better: return the start instead of the refined pose when the start agrees better
            with the predictions (:meth:`mirefine.refine.scoring.Scorer.agreement`): a safeguard
            for single views, whose depth is weakly constrained.
        every_view_start: when the joint PnP ran, every view's own PnP pose (each scored with the
            main predictions) enters the start contest, not only the paper's pick. The paper's
            score leaves out the frames a pose misses, so a wrong pose that fits one view exactly
            can win it; off by default (docs/refinement.md says why).
        symmetry_steps: continuous symmetries are discretized into this many rotations for the
            loss's symmetric variants.
        pnp: settings of the per-view PnP.
        joint_init: also score the group's joint multi-view PnP as a starting pose (not when the
            caller gives initial poses, nor for a single view). A view whose own PnP failed but
            that has correspondences then takes part too.
        joint_pnp: settings of the joint PnP.
        recrop: where views carry a ``recrop`` (a network that predicts on a crop of the image,
            :meth:`mirefine.nets.group_detect.GroupDetector.predict_at`), crop each view again
            where the joint PnP's pose puts the object and run the joint PnP once more with those
            predictions as further candidates (and the first pose as a hypothesis).
        recrop_missed: a view whose prediction the start misses (predicted and rendered masks'
            IoU below ``wrong_view_min_iou``, so the descent would drop it) and that carries a
            ``recrop`` predicts again on the crop where the start puts the object, and is refined
            with that prediction: such a view's detection found another object.
        backend: the renderer, a name of :data:`mirefine.render.backends.BACKENDS`: ``mitsuba``
            (Mitsuba 3 through Dr.Jit, the default) or ``softras`` (the PyTorch soft rasterizer).
            Same loss, initialization and optimizer for both.
        softras: settings of the soft rasterizer (its sigma and gamma).
        mask_gradient: let gradients flow through the rendered mask in the loss's indicator
            ``S~ S(T)`` (only the soft rasterizer's mask has any). Off by default: through it the
            loss falls by shrinking the overlap where residuals are large (the paper's degenerate
            solution).
        loss: what the descent minimizes, one of :data:`LOSSES`: ``nocs`` (the paper's loss on the
            network's predictions), ``image`` (the image terms on the photographs: the views need
            ``rgb`` and a starting pose, no prediction; :mod:`mirefine.refine.image_refine`),
            ``nocs+image`` (both: the NOCS loss, normalized by its value at the start, plus
            ``image_weight`` times the image cost per view), ``auto`` (nocs+image when every
            view carries its photograph, nocs otherwise) or ``consensus`` (no descent and no
            renders: the robust multi-view consensus of the views' starting poses,
            :mod:`mirefine.init.consensus`; the views need a camera and, some of them, a start).
        image_weight: the image terms' weight in ``nocs+image``. 3: on the synthetic validation
            scenes it widened the basin (87.5% refined from starts at twice the estimator error
            model, against 82.5% at weight 1) and lowered the median ADD(-S) from 1.4% to 0.9% of
            the diameter with a network biased alike in all views, from 1.0% to 0.8% without
            (docs/history/2026-12-23-overrule.md).
        image: settings of the image terms.
        solver: the descent's solver, one of :data:`SOLVERS`: ``adam`` (the paper's: ``iterations``
            steps at ``lr_rotation`` / ``lr_translation``) or ``gauss_newton`` (Levenberg-Marquardt
            with IRLS, :mod:`mirefine.refine.gauss_newton` on the NOCS loss and on ``nocs+image``,
            :mod:`mirefine.refine.image_gauss_newton` on the image loss; ``iterations`` is its cap,
            the learning rates do not apply).
        lm_damping: Levenberg-Marquardt's initial ``lambda`` (relative to the normal matrix's
            diagonal).
        lm_max_rejects: rejected steps in a row (each raising ``lambda`` tenfold) before it stops.
        gn_tolerance: Gauss-Newton stops when an accepted step moved the pose less than this
            fraction of the diameter (at the object's surface).
        gn_wrong_view_checks: the iterations of the wrong-view checks with ``gauss_newton``.
        gn_accept: what a Levenberg-Marquardt step must not raise to be accepted, one of
            :data:`GN_ACCEPT`: ``loss`` (the paper's loss at the iteration's scale) or
            ``coverage`` (the same with every predicted pixel the render misses costing 1).
    """

    iterations: int = 50
    lr_rotation: float = 0.02
    lr_translation: float = 0.01
    lr_final_fraction: float = 0.1
    scale_factor: float = 2.0
    reference_scale: float = 0.15
    score_scale: float = 0.05
    render_size: int = 128
    crop_margin: float = 0.25
    faces: int = DEFAULT_FACE_COUNT
    wrong_view_ratio: float = 3.0
    wrong_view_floor: float = 0.15
    wrong_view_min_iou: float = 0.25
    wrong_view_checks: tuple = (10, 25)
    early_stop_tol: float = 2e-4
    keep_better: bool = True
    every_view_start: bool = False
    early_stop_patience: int = 5
    symmetry_steps: int = 36
    pnp: PnPConfig = PnPConfig()
    joint_init: bool = True
    joint_pnp: MultiViewPnPConfig = MultiViewPnPConfig()
    recrop: bool = True
    recrop_missed: bool = True
    backend: str = "mitsuba"
    softras: SoftRasConfig = SoftRasConfig()
    mask_gradient: bool = False
    loss: str = "nocs"
    image_weight: float = 3.0
    image: ImageTermsConfig = ImageTermsConfig()
    solver: str = "adam"
    lm_damping: float = 1e-3
    lm_max_rejects: int = 1
    gn_tolerance: float = 1e-4
    gn_wrong_view_checks: tuple = (2, 5)
    gn_accept: str = "loss"

    def __post_init__(self):
        if int(self.iterations) != self.iterations or self.iterations < 0:
            raise ConfigError("RefineConfig", "iterations", f"must be an integer >= 0, got {self.iterations!r}")
        if not (np.isfinite(self.image_weight) and self.image_weight >= 0):
            raise ConfigError("RefineConfig", "image_weight", f"must be >= 0, got {self.image_weight!r}")
        for name in ("lr_rotation", "lr_translation", "scale_factor", "reference_scale"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v > 0):
                raise ConfigError("RefineConfig", name, f"must be > 0, got {v!r}")
        if int(self.render_size) != self.render_size or self.render_size < 8:
            raise ConfigError("RefineConfig", "render_size", f"must be an integer >= 8, got {self.render_size!r}")
        if self.solver not in SOLVERS:
            raise ConfigError("RefineConfig", "solver", f"must be one of {SOLVERS}, got {self.solver!r}")
        if self.solver == "gauss_newton" and self.backend != "mitsuba":
            raise ConfigError("RefineConfig", "solver", f"'gauss_newton' needs the mitsuba backend (it re-intersects "
                              f"the rays with the hit triangles the ray tracer reports), got backend {self.backend!r}")
        if self.gn_accept not in GN_ACCEPT:
            raise ConfigError("RefineConfig", "gn_accept", f"must be one of {GN_ACCEPT}, got {self.gn_accept!r}")
        for name in ("lm_damping", "gn_tolerance"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v > 0):
                raise ConfigError("RefineConfig", name, f"must be > 0, got {v!r}")
        if isinstance(self.lm_max_rejects, bool) or int(self.lm_max_rejects) != self.lm_max_rejects \
                or self.lm_max_rejects < 0:
            raise ConfigError("RefineConfig", "lm_max_rejects", f"must be an integer >= 0, got {self.lm_max_rejects!r}")
        if self.loss not in LOSSES:
            raise ConfigError("RefineConfig", "loss", f"must be one of {LOSSES}, got {self.loss!r}")
        if self.backend not in BACKEND_NAMES:
            raise ConfigError("RefineConfig", "backend", f"must be one of {BACKEND_NAMES}, got {self.backend!r}")
