"""Reading datasets in the BOP format (https://bop.felk.cvut.cz, bop_toolkit's
``docs/bop_datasets_format.md``): models, models_info.json, scenes with scene_camera.json,
scene_gt.json, scene_gt_info.json, test targets, and images (loaded lazily).

All lengths are in millimetres as in BOP; rotations are 3x3 matrices (stored row-major in the
files); ``cam_*_m2c`` map model to camera, ``cam_*_w2c`` world to camera. Rotations read from
files are checked with a tolerance of 1e-2 and projected onto SO(3) (LM-O's ground truth
deviates from orthonormality by up to 2e-3, too much for the renderer's 1e-4 check).
"""
from __future__ import annotations

from dataclasses import dataclass
from dataclasses import field as dc_field
from functools import cached_property
from pathlib import Path

import numpy as np

from mirefine.core.errors import InputError
from mirefine.core.geometry import Intrinsics, as_rotation, rigid, rotation_from_file
from mirefine.core.io import read_json
from mirefine.data.jsonio import field, numbers, read_json_object
from mirefine.models import ObjectModel, load_model


@dataclass(frozen=True)
class ModelInfo:
    """One entry of models_info.json (mm).

    Attributes:
        obj_id: object id.
        diameter: largest distance between two model vertices.
        bbox_min, bbox_size: ``(3,)`` axis-aligned box of the full model (``min_x..``, ``size_x..``).
        symmetries_discrete: ``(S, 4, 4)`` model-frame transforms under which the object looks
            the same (translation in mm); may be empty.
        symmetries_continuous: list of ``(axis (3,), offset (3,))`` rotation axes.
    """

    obj_id: int
    diameter: float
    bbox_min: np.ndarray
    bbox_size: np.ndarray
    symmetries_discrete: np.ndarray = dc_field(default_factory=lambda: np.zeros((0, 4, 4)))
    symmetries_continuous: tuple = ()

    @property
    def is_symmetric(self) -> bool:
        return len(self.symmetries_discrete) > 0 or len(self.symmetries_continuous) > 0


def _list_field(rec: dict, key: str, where: str) -> list:
    """An optional list field (absent: empty)."""
    value = rec.get(key, [])
    if not isinstance(value, list):
        raise InputError(f"{where}, field {key!r}: expected a list, got {value!r}")
    return value


def load_models_info(path) -> dict[int, ModelInfo]:
    """Parse models_info.json; errors name the file, the object and the field."""
    path = Path(path)
    raw = read_json_object(path, "models_info.json")
    out = {}
    for key, rec in raw.items():
        where = f"{path}, object {key}"
        try:
            obj_id = int(key)
        except ValueError:
            raise InputError(f"{path}: object key {key!r} is not an integer obj_id") from None
        diameter = float(numbers(field(rec, "diameter", where), 1, f"{where}, field 'diameter'")[0])
        if diameter <= 0:
            raise InputError(f"{where}, field 'diameter': must be > 0, got {diameter}")
        bmin = np.array([float(numbers(field(rec, f"min_{a}", where), 1, f"{where}, field 'min_{a}'")[0]) for a in "xyz"])
        bsize = np.array([float(numbers(field(rec, f"size_{a}", where), 1, f"{where}, field 'size_{a}'")[0]) for a in "xyz"])
        if np.any(bsize <= 0):
            raise InputError(f"{where}: size_x/size_y/size_z must be > 0, got {bsize.tolist()}")
        disc = []
        for i, s in enumerate(_list_field(rec, "symmetries_discrete", where)):
            m = numbers(s, 16, f"{where}, symmetries_discrete[{i}]").reshape(4, 4)
            as_rotation(m[:3, :3], f"{where}, symmetries_discrete[{i}] rotation", atol=1e-3)
            disc.append(m)
        cont = []
        for i, s in enumerate(_list_field(rec, "symmetries_continuous", where)):
            axis = numbers(field(s, "axis", f"{where}, symmetries_continuous[{i}]"), 3,
                           f"{where}, symmetries_continuous[{i}].axis")
            offset = numbers(field(s, "offset", f"{where}, symmetries_continuous[{i}]"), 3,
                             f"{where}, symmetries_continuous[{i}].offset")
            if np.linalg.norm(axis) == 0:
                raise InputError(f"{where}, symmetries_continuous[{i}].axis: must be non-zero")
            cont.append((axis / np.linalg.norm(axis), offset))
        out[obj_id] = ModelInfo(obj_id, diameter, bmin, bsize,
                                np.array(disc).reshape(-1, 4, 4), tuple(cont))
    return out


@dataclass(frozen=True)
class CameraRecord:
    """One image's entry of scene_camera.json.

    Attributes:
        im_id: image id.
        intrinsics: pinhole intrinsics with the image size.
        depth_scale: multiply stored depth values by it to get mm.
        world_to_camera: ``(4, 4)`` from ``cam_R_w2c``/``cam_t_w2c`` (mm), or None when absent.
    """

    im_id: int
    intrinsics: Intrinsics
    depth_scale: float
    world_to_camera: np.ndarray | None = None


@dataclass(frozen=True)
class GtRecord:
    """One annotated object instance of an image (scene_gt.json + scene_gt_info.json).

    Attributes:
        im_id, obj_id: ids; ``instance``: index of this entry in the image's list.
        model_to_camera: ``(4, 4)`` from ``cam_R_m2c``/``cam_t_m2c`` (mm).
        bbox_obj, bbox_visib: ``(x, y, w, h)`` in px, or None without scene_gt_info.json.
        px_count_visib: visible pixels, ``visib_fract``: visible fraction (None when absent).
    """

    im_id: int
    obj_id: int
    instance: int
    model_to_camera: np.ndarray
    bbox_obj: tuple | None = None
    bbox_visib: tuple | None = None
    px_count_visib: int | None = None
    visib_fract: float | None = None


def _image_size_for(scene_dir: Path) -> tuple[int, int] | None:
    """(width, height) from the dataset's camera.json (two folders up), if there is one."""
    for candidate in (scene_dir.parent.parent / "camera.json", scene_dir.parent / "camera.json"):
        if candidate.is_file():
            cam = read_json(candidate, "camera.json")
            return tuple(int(numbers(field(cam, k, str(candidate)), 1, f"{candidate}, field {k!r}")[0])
                         for k in ("width", "height"))
    return None


class BopScene:
    """One scene folder (``.../test/000002``): cameras and ground truth, images on demand.

    Args:
        path: the scene folder.
        image_size: ``(width, height)``; read from the dataset's camera.json, else from the
            first RGB image, when not given.
    """

    def __init__(self, path, image_size: tuple[int, int] | None = None):
        self.path = Path(path)
        if not self.path.is_dir():
            raise InputError(f"scene folder not found: {self.path}")
        try:
            self.scene_id = int(self.path.name)
        except ValueError:
            raise InputError(f"{self.path}: a BOP scene folder is named by its scene id (e.g. 000002)") from None
        self._image_size = image_size

    #: the scene's annotation files and image folders: what a run reads and must never write over
    INPUT_FILES = ("scene_camera.json", "scene_gt.json", "scene_gt_info.json")
    INPUT_FOLDERS = ("rgb", "gray", "depth", "mask", "mask_visib")

    def input_paths(self) -> list[Path]:
        """The scene's annotation files and image folders that exist (see ``io.check_output_path``'s ``inputs``)."""
        return [self.path / n for n in self.INPUT_FILES + self.INPUT_FOLDERS if (self.path / n).exists()]

    # -------------------------------------------------------------------- image size
    @cached_property
    def image_size(self) -> tuple[int, int]:
        if self._image_size is not None:
            return tuple(int(v) for v in self._image_size)
        size = _image_size_for(self.path)
        if size is not None:
            return size
        for folder in ("rgb", "gray"):
            files = sorted((self.path / folder).glob("*.png")) + sorted((self.path / folder).glob("*.jpg"))
            if files:
                import cv2

                img = cv2.imread(str(files[0]), cv2.IMREAD_UNCHANGED)
                if img is None:
                    raise InputError(f"cannot read image {files[0]}")
                return img.shape[1], img.shape[0]
        raise InputError(f"{self.path}: cannot tell the image size (no camera.json two folders up, no "
                         "rgb/ images); pass image_size=(width, height)")

    # ------------------------------------------------------------------------ cameras
    @cached_property
    def cameras(self) -> dict[int, CameraRecord]:
        path = self.path / "scene_camera.json"
        raw = read_json_object(path, "scene_camera.json")
        width, height = self.image_size
        out = {}
        for key, rec in raw.items():
            where = f"{path}, image {key}"
            im_id = _int_key(key, path)
            K = numbers(field(rec, "cam_K", where), 9, f"{where}, field 'cam_K'")
            try:
                intr = Intrinsics.from_matrix(K, width, height)
            except InputError as exc:
                raise InputError(f"{where}, field 'cam_K': {exc}") from None
            w2c = None
            if "cam_R_w2c" in rec or "cam_t_w2c" in rec:
                R = numbers(field(rec, "cam_R_w2c", where), 9, f"{where}, field 'cam_R_w2c'")
                t = numbers(field(rec, "cam_t_w2c", where), 3, f"{where}, field 'cam_t_w2c'")
                w2c = rigid(rotation_from_file(R, f"{where}, cam_R_w2c"), t, f"{where}, cam_R_w2c/cam_t_w2c")
            scale = float(numbers(rec.get("depth_scale", 1.0), 1, f"{where}, field 'depth_scale'")[0])
            out[im_id] = CameraRecord(im_id, intr, scale, w2c)
        return dict(sorted(out.items()))

    @property
    def im_ids(self) -> list[int]:
        return list(self.cameras)

    @property
    def has_extrinsics(self) -> bool:
        return all(c.world_to_camera is not None for c in self.cameras.values())

    # ---------------------------------------------------------------------- ground truth
    @cached_property
    def gt(self) -> dict[int, list[GtRecord]]:
        path = self.path / "scene_gt.json"
        raw = read_json_object(path, "scene_gt.json")
        info_path = self.path / "scene_gt_info.json"
        info = read_json_object(info_path, "scene_gt_info.json") if info_path.is_file() else {}
        out = {}
        for key, recs in raw.items():
            im_id = _int_key(key, path)
            if not isinstance(recs, list):
                raise InputError(f"{path}, image {key}: expected a list of object instances")
            infos = info.get(key, [])
            if not isinstance(infos, list) or not all(isinstance(x, dict) for x in infos):
                raise InputError(f"{info_path}, image {key}: expected a list of objects, one per instance")
            if infos and len(infos) != len(recs):
                raise InputError(f"{info_path}, image {key}: {len(infos)} entries but scene_gt.json has {len(recs)}")
            items = []
            for i, rec in enumerate(recs):
                where = f"{path}, image {key}, instance {i}"
                obj_id = int(numbers(field(rec, "obj_id", where), 1, f"{where}, field 'obj_id'")[0])
                R = numbers(field(rec, "cam_R_m2c", where), 9, f"{where}, field 'cam_R_m2c'")
                t = numbers(field(rec, "cam_t_m2c", where), 3, f"{where}, field 'cam_t_m2c'")
                T = rigid(rotation_from_file(R, f"{where}, cam_R_m2c"), t, f"{where}, cam_R_m2c/cam_t_m2c")
                extra = infos[i] if infos else {}
                items.append(GtRecord(im_id, obj_id, i, T,
                                      tuple(extra["bbox_obj"]) if "bbox_obj" in extra else None,
                                      tuple(extra["bbox_visib"]) if "bbox_visib" in extra else None,
                                      extra.get("px_count_visib"), extra.get("visib_fract")))
            out[im_id] = items
        return dict(sorted(out.items()))

    def gt_of(self, obj_id: int) -> dict[int, GtRecord]:
        """The first instance of ``obj_id`` in every image that has one (im_id -> record)."""
        out = {}
        for im_id, recs in self.gt.items():
            for rec in recs:
                if rec.obj_id == obj_id:
                    out[im_id] = rec
                    break
        return out

    def obj_ids(self) -> list[int]:
        return sorted({r.obj_id for recs in self.gt.values() for r in recs})

    # -------------------------------------------------------------------------- images
    def image_path(self, im_id: int, kind: str = "rgb") -> Path:
        for ext in (".png", ".jpg", ".tif"):
            p = self.path / kind / f"{im_id:06d}{ext}"
            if p.is_file():
                return p
        raise InputError(f"{self.path}: no {kind} image for im_id {im_id} (looked for {kind}/{im_id:06d}.png/.jpg/.tif)")

    def _read(self, im_id: int, kind: str, color: bool, what: str) -> np.ndarray:
        import cv2

        path = self.image_path(im_id, kind)
        img = cv2.imread(str(path), cv2.IMREAD_COLOR if color else cv2.IMREAD_UNCHANGED)
        if img is None:
            raise InputError(f"cannot read {what} {path}")
        self._check_size(img, path)
        return img

    def load_rgb(self, im_id: int) -> np.ndarray:
        """``(H, W, 3)`` uint8 RGB."""
        return self._read(im_id, "rgb", True, "image")[..., ::-1].copy()

    def load_depth(self, im_id: int) -> np.ndarray:
        """``(H, W)`` float64 depth in mm (stored values times depth_scale)."""
        return self._read(im_id, "depth", False, "depth image").astype(np.float64) * self.cameras[im_id].depth_scale

    def has_depth(self) -> bool:
        return (self.path / "depth").is_dir() and any((self.path / "depth").iterdir())

    def _check_size(self, img, path) -> None:
        if (img.shape[1], img.shape[0]) != tuple(self.image_size):
            raise InputError(f"{path}: image is {img.shape[1]}x{img.shape[0]} but the scene's images are "
                             f"{self.image_size[0]}x{self.image_size[1]}")

    def __repr__(self) -> str:
        return f"BopScene({str(self.path)!r})"


def _int_key(key, path) -> int:
    try:
        return int(key)
    except ValueError:
        raise InputError(f"{path}: key {key!r} is not an integer im_id") from None


class BopModels:
    """A BOP models folder: ``obj_XXXXXX.ply`` (mm) and models_info.json; models cached.

    ``face_count`` decimates the loaded meshes (the box and diameter stay models_info's).
    """

    def __init__(self, path, info_path=None):
        self.path = Path(path)
        if not self.path.is_dir():
            raise InputError(f"models folder not found: {self.path}")
        info_path = Path(info_path) if info_path else self.path / "models_info.json"
        if not info_path.is_file() and (self.path.parent / "models" / "models_info.json").is_file():
            info_path = self.path.parent / "models" / "models_info.json"   # models_eval/ without its own
        self.info = load_models_info(info_path)
        self._cache: dict = {}

    def info_of(self, obj_id: int) -> ModelInfo:
        """``obj_id``'s models_info entry, or an error listing the objects there are."""
        if obj_id not in self.info:
            raise InputError(f"unknown obj_id {obj_id}: {self.path} has models {sorted(self.info)}")
        return self.info[obj_id]

    def model_path(self, obj_id: int) -> Path:
        return self.path / f"obj_{obj_id:06d}.ply"

    def load(self, obj_id: int, face_count: int | None = None) -> ObjectModel:
        key = (obj_id, face_count)
        if key not in self._cache:
            info = self.info_of(obj_id)
            model = load_model(self.model_path(obj_id), units="mm", bbox_min=info.bbox_min,
                               bbox_size=info.bbox_size, diameter=info.diameter, face_count=face_count)
            self._cache[key] = model
        return self._cache[key]


def load_targets(path) -> list[dict]:
    """BOP test targets (e.g. test_targets_bop19.json): dicts with scene_id, im_id, obj_id, inst_count."""
    raw = read_json(path, "targets file")
    if not isinstance(raw, list):
        raise InputError(f"{path}: expected a list of targets")
    out = []
    for i, t in enumerate(raw):
        where = f"{path}, target {i}"
        out.append({k: int(numbers(field(t, k, where), 1, f"{where}, field {k!r}")[0])
                    for k in ("scene_id", "im_id", "obj_id", "inst_count")})
    return out
