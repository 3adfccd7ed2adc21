"""Real scanned distractor objects in the training scenes: objects that stand in the test
photographs but are never targets (LM-O: the benchvise, camera, cup, iron, lamp and phone of
Linemod, ``../shared/data/lm_distractors``).

Their meshes are decimated for the path tracer (trimesh's quadric decimation, the scan's colours
carried over, :meth:`mirefine.models.ObjectModel.decimated`) and all of them are in the Mitsuba
scene from the start; a layout places a random subset on the table and parks the others under it,
where no camera above the table sees them (moving vertices is a parameter update; adding or
removing meshes would reload the scene). One of them may be the *centre piece* (LM-O: the
benchvise in the middle of every frame): it stands touching the target in every layout. The
visible mask needs nothing of its own: the distractors are surfaces of the path-traced scene like
any occluder, and the target's mask is cut by what is in front of it; their own pixels are
background (mask 0).
"""
from __future__ import annotations

import numpy as np

from mirefine.core.errors import InputError
from mirefine.synth.assets import _yaw

#: How far below the table the unused distractors are parked (mm).
PARKED_DEPTH = 1.0e5


class ScanDistractors:
    """The distractor objects of one BOP models folder, decimated, and their places per layout.

    Args:
        models: the :class:`mirefine.data.bop.BopModels` of the distractors (never targets).
        face_count: the faces each scan is decimated to (None: the full scans).
        per_layout: how many of them stand in each layout (None: all), the centre piece included.
        centre_piece: the obj_id that stands touching the target in every layout, or None.
    """

    def __init__(self, models, face_count: int | None = 4000, per_layout: int | None = None,
                 centre_piece: int | None = None):
        self.models = models
        self.obj_ids = sorted(models.info)
        if not self.obj_ids:
            raise InputError(f"{models.path}: the distractor models folder lists no objects in models_info.json")
        if centre_piece is not None and centre_piece not in self.obj_ids:
            raise InputError(f"centre piece obj_id {centre_piece} is not in the distractor models folder "
                             f"{models.path} (it has {self.obj_ids})")
        if per_layout is not None and not 1 <= per_layout <= len(self.obj_ids):
            raise InputError(f"{per_layout} real distractors per layout asked, but {models.path} has "
                             f"{len(self.obj_ids)} objects ({self.obj_ids})")
        self.face_count, self.per_layout, self.centre_piece = face_count, per_layout, centre_piece
        self.meshes = [models.load(o, face_count=face_count) for o in self.obj_ids]

    def __len__(self) -> int:
        return len(self.obj_ids)

    def describe(self) -> dict:
        """What a synth folder's manifest records of them (a resumed run must match it)."""
        return {"path": str(self.models.path), "obj_ids": self.obj_ids}

    def chosen(self, rng) -> list[int]:
        """Indices of the distractors standing in this layout (the centre piece first)."""
        n = len(self.obj_ids) if self.per_layout is None else self.per_layout
        if self.centre_piece is None:
            return sorted(rng.choice(len(self.obj_ids), size=n, replace=False).tolist())
        c = self.obj_ids.index(self.centre_piece)
        rest = [i for i in range(len(self.obj_ids)) if i != c]
        return [c] + sorted(rng.choice(rest, size=n - 1, replace=False).tolist())


def place_touching(rng, target_xy: np.ndarray, model, gap: float, band: float = 3.0):
    """``(P, u)``: a pose on the table (random yaw, resting on its lowest point at z = 0) for
    ``model`` beside the target, pushed in along the random unit direction ``-u`` until its
    footprint comes within ``gap`` of the target's: for every pair of footprint points (target
    ``a``, model ``b``) less than ``band`` (mm) apart across ``u``, ``b . u >= a . u + gap``, with
    equality for one pair (0: touching, as objects stand against each other in the LM-O captures).

    ``target_xy``: the target's vertices' (x, y) in the table frame (footprints are the vertical
    projections of the vertices, so a neighbour may overhang the target but not go through it).
    """
    ang = rng.uniform(0, 2 * np.pi)
    u = np.array([np.cos(ang), np.sin(ang)])
    across = np.array([-u[1], u[0]])
    P = _yaw(rng.uniform(0, 2 * np.pi))
    turned = model.vertices[:, :2] @ P[:2, :2].T
    a = target_xy[:: max(1, len(target_xy) // 3000)]
    close = np.abs((turned @ across)[:, None] - (a @ across)[None, :]) < band        # (model, target) pairs
    if close.any():
        need = ((a @ u)[None, :] - (turned @ u)[:, None])[close].max()
    else:                                   # no overlap across u: the support functions meet
        need = float(np.max(a @ u)) - float(np.min(turned @ u))
    P[:2, 3] = (need + gap) * u
    P[2, 3] = -float(model.vertices[:, 2].min())      # the decimated mesh's own lowest point
    return P, u


def parked() -> np.ndarray:
    """The pose that keeps an unused distractor under the table, out of every camera's sight."""
    P = np.eye(4)
    P[2, 3] = -PARKED_DEPTH
    return P


def scan_distractors(distractor_models, config):
    """The :class:`ScanDistractors` of a models folder (path or BopModels) under ``config`` (a
    :class:`~mirefine.synth.config.SynthConfig`), or None."""
    if distractor_models is None:
        if config.centre_piece is not None:
            raise InputError(f"a centre piece (obj_id {config.centre_piece}) needs a distractor models folder "
                             "(--distractor-models)")
        if config.real_distractors is not None:
            raise InputError(f"{config.real_distractors} real distractors per layout (--real-distractors) need a "
                             "distractor models folder (--distractor-models)")
        return None
    if isinstance(distractor_models, ScanDistractors):
        return distractor_models
    from mirefine.data.bop import BopModels

    if not isinstance(distractor_models, BopModels):
        distractor_models = BopModels(distractor_models)
    return ScanDistractors(distractor_models, config.distractor_faces, config.real_distractors, config.centre_piece)
