"""Settings of the path-traced training crops (``mirefine synth``): one frozen dataclass, its
fields documented one by one; the CLI takes its defaults and help from here."""
from __future__ import annotations

from dataclasses import dataclass

from mirefine.core.errors import ConfigError, InputError


@dataclass(frozen=True)
class SynthConfig:
    """Settings of the synthetic data (documented per field).

    Attributes:
        size: crop size in pixels (square).
        spp: path-tracing samples per pixel.
        max_depth: path length of the ``path`` integrator.
        shard_size: images per shard file.
        distance: camera distance range in mm.
        elevation_deg: camera elevation above the table.
        fill: range of the fraction of the crop the object's diameter spans (sets the focal length;
            a range teaches the network several scales, which full-image detection needs).
        look_jitter: the camera aims up to this fraction of the diameter off the object's centre.
        clutter: number of other models placed around the target.
        distractors: number of photo-textured boxes placed around the target.
        box_size: side range of the boxes in units of the target's diameter.
        relayout_every: the clutter and the table texture change every this many images.
        light_intensity: point-light intensity range (W/sr, scene in mm).
        env_radiance: constant environment radiance range.
        roughness, specular: ranges of the target's principled BSDF.
        smooth_shading: Laplacian smoothing passes over the shading normals and the vertex colours
            of every scanned model (0: the scans' own). The geometry and hence the ground truth do
            not change; the scans' per-vertex colour noise goes (their normals are already smooth at
            the vertex scale). Most of the grain camera images lack is render noise: raise ``spp``.
        auto_exposure: None (the render as lit) or a range: the linear image is scaled so that its
            99th-percentile luminance lands at a random value in it, as a camera's auto-exposure
            does (the real LM-O frames are bright; unscaled renders of these scenes are dim).
        table_uv_scale: how many times the table's photograph repeats over the 3 m table (larger:
            finer background detail in the crop).
        marker_board: the share of layouts whose table wears a procedural board of fiducial markers
            (a 3 x 3 grid of random ArUco markers per texture tile, as in the capture setups of
            LINEMOD-like datasets) instead of a photograph; 0 keeps the photographs only.
        clutter_spread: scales the random part of the clutter's and the boxes' distance from the
            target (1: up to one diameter of the neighbour beyond touching; smaller packs them
            tighter, so they occlude the target more often).
        on_top: the share of layouts in which one neighbour rests on the target's top instead of
            on the table (as in capture setups where objects are stacked: in the LM-O frames a toy
            car sits on the eggbox), so the network sees the target occluded from above; the
            neighbour is a random one of the clutter models no larger than the target (the
            smallest when none is), placed upright at a random yaw, its centre within a quarter of
            the target's footprint of the target's axis. 0 keeps every neighbour on the table.
        real_distractors: with a folder of scanned distractor objects (``--distractor-models``,
            objects of the test photographs that are never targets): how many of them stand in
            each layout, a random subset (None: all of them); their pixels are background.
        distractor_faces: the faces each distractor scan is decimated to for the path tracer
            (None: the full scans).
        centre_piece: the obj_id of the distractor folder that stands touching the target in
            every layout, as the benchvise (2) stands in the middle of every LM-O frame (None: the
            distractors stand around the target like the clutter).
        negatives: the share of layouts that are **hard negatives**: the target is put away under
            the table and one of ``negative_objects`` stands in its place, so its crops show an
            object the network must not take for the target (empty mask, no NOCS), at the target's
            scale and framing. 0: none (and no random draws: a folder's other crops are as without
            the setting); 1: a folder of negatives only, to mix into training at a chosen weight.
        negative_objects: the obj_ids of the clutter (other models of the dataset) that stand in for
            the target in a negative layout, one at random per layout (None: any clutter model),
            e.g. the ape for the driller, whose box lands on the ape in LM-O's photographs.
    """

    size: int = 128
    spp: int = 16
    max_depth: int = 4
    shard_size: int = 50
    distance: tuple = (400.0, 1000.0)
    elevation_deg: tuple = (10.0, 80.0)
    fill: tuple = (0.35, 0.9)
    look_jitter: float = 0.25
    clutter: int = 3
    distractors: int = 0
    box_size: tuple = (0.3, 1.2)
    relayout_every: int = 10
    light_intensity: tuple = (1e5, 8e5)
    env_radiance: tuple = (0.1, 0.6)
    roughness: tuple = (0.15, 0.9)
    specular: tuple = (0.0, 0.8)
    smooth_shading: int = 0
    auto_exposure: tuple | None = None
    table_uv_scale: float = 6.0
    marker_board: float = 0.0
    clutter_spread: float = 1.0
    on_top: float = 0.0
    real_distractors: int | None = None
    distractor_faces: int | None = 4000
    centre_piece: int | None = None
    negatives: float = 0.0
    negative_objects: tuple | None = None

    def __post_init__(self):
        def fail(name, problem):
            raise ConfigError("SynthConfig", name, problem, flag=FLAGS.get(name))

        for name in ("size", "spp", "shard_size", "relayout_every"):
            v = getattr(self, name)
            if int(v) != v or v < 1:
                fail(name, f"must be a positive integer, got {v!r}")
        if int(self.smooth_shading) != self.smooth_shading or self.smooth_shading < 0:
            fail("smooth_shading", f"must be a non-negative integer, got {self.smooth_shading!r}")
        if self.auto_exposure is not None:
            lo_hi = tuple(self.auto_exposure)
            if len(lo_hi) != 2 or not (0.0 < lo_hi[0] <= lo_hi[1]):
                fail("auto_exposure", f"must be None or (low, high) with 0 < low <= high, got {self.auto_exposure!r}")
        for name in ("clutter", "distractors"):
            v = getattr(self, name)
            if int(v) != v or v < 0:
                fail(name, f"must be a non-negative integer, got {v!r}")
        if not 0 < self.table_uv_scale < float("inf"):
            fail("table_uv_scale", f"must be positive and finite, got {self.table_uv_scale!r}")
        if not 0.0 <= self.marker_board <= 1.0:
            fail("marker_board", f"must be a share in [0, 1], got {self.marker_board!r}")
        if not 0 <= self.clutter_spread < float("inf"):
            fail("clutter_spread", f"must be non-negative and finite, got {self.clutter_spread!r}")
        if not 0.0 <= self.on_top <= 1.0:
            fail("on_top", f"must be a share in [0, 1], got {self.on_top!r}")
        if self.real_distractors is not None and (int(self.real_distractors) != self.real_distractors
                                                  or self.real_distractors < 1):
            fail("real_distractors", f"must be None (all) or a positive integer, got {self.real_distractors!r}")
        if self.distractor_faces is not None and (int(self.distractor_faces) != self.distractor_faces
                                                  or self.distractor_faces < 4):
            fail("distractor_faces", f"must be None (full scans) or an integer >= 4, got {self.distractor_faces!r}")
        if self.centre_piece is not None and int(self.centre_piece) != self.centre_piece:
            fail("centre_piece", f"must be None or an obj_id, got {self.centre_piece!r}")
        if not 0.0 <= self.negatives <= 1.0:
            fail("negatives", f"must be a share in [0, 1], got {self.negatives!r}")
        if self.negative_objects is not None:
            ids = tuple(self.negative_objects)
            if not ids or any(int(o) != o for o in ids):
                fail("negative_objects", f"must be None or obj_ids, got {self.negative_objects!r}")
            if self.negatives == 0:
                fail("negative_objects", "needs a share of negative layouts (negatives > 0)")

    def negative_slots(self, clutter_ids: list) -> list:
        """The indices into ``clutter_ids`` (a scene's clutter models) that may stand in for the
        target in a hard-negative layout (empty: no negatives)."""
        if self.negatives <= 0:
            return []
        if not clutter_ids:
            raise InputError(f"hard negatives (--negatives {self.negatives}) need clutter models to stand in for "
                             "the target (--clutter >= 1)")
        if self.negative_objects is None:
            return list(range(len(clutter_ids)))
        wanted = {int(o) for o in self.negative_objects}
        missing = sorted(wanted - set(clutter_ids))
        if missing:
            raise InputError(f"--negative-objects {missing}: not among this scene's clutter models {sorted(set(clutter_ids))} "
                             f"(raise --clutter, now {self.clutter}, or name other objects of the dataset)")
        return [k for k, o in enumerate(clutter_ids) if o in wanted]


#: The command-line spelling of SynthConfig's fields, for its error messages (``mirefine synth``).
FLAGS = {name: "--" + name.replace("_", "-") for name in (
    "size", "spp", "shard_size", "smooth_shading", "auto_exposure", "clutter", "distractors", "table_uv_scale",
    "marker_board", "clutter_spread", "on_top", "real_distractors", "distractor_faces", "centre_piece", "negatives",
    "negative_objects")}
