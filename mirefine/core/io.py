"""Writing results safely: never over an input, never half-written, never silently replaced."""
from __future__ import annotations

import contextlib
import os
import tempfile
from pathlib import Path
from typing import Iterable, Iterator

import numpy as np

from mirefine.core.errors import InputError, OutputExists


def read_json(path, what: str = "JSON file"):
    """Parse a JSON file; errors name the file (and where it broke)."""
    import json

    path = Path(path)
    if not path.is_file():
        raise InputError(f"{what} not found: {path}")
    try:
        return json.loads(path.read_text())
    except json.JSONDecodeError as exc:
        raise InputError(f"{path}: malformed JSON at line {exc.lineno}, column {exc.colno}: {exc.msg}") from None


def refuse_inputs(path: Path, inputs: Iterable, what: str) -> None:
    """Raise when ``path`` is one of the input files or lies in (or is) one of the input folders."""
    target = path.resolve()
    for src in inputs:
        if src is None or not Path(src).exists():
            continue
        source = Path(src).resolve()
        if source.is_dir():
            if target == source or source in target.parents:
                raise InputError(f"{what} {path} is inside the input folder {src}; refusing to write among the inputs")
        elif target == source:
            raise InputError(f"{what} {path} is also an input; refusing to overwrite an input")


def _check_ancestors(path: Path, what: str) -> None:
    """Raise when an existing ancestor of ``path`` is a file, so no folder can be made there."""
    for parent in path.parents:
        if parent.exists():
            if not parent.is_dir():
                raise InputError(f"{what} {path}: {parent} is a file, not a folder")
            return


def check_output_dir(path, what: str = "output folder", inputs: Iterable = ()) -> Path:
    """Validate an output folder without creating it: an error when ``path`` or one of its
    ancestors is a file, or when it is (or lies in) one of the ``inputs`` folders."""
    path = Path(path)
    refuse_inputs(path, inputs, what)
    if path.exists() and not path.is_dir():
        raise InputError(f"{what} {path} is a file; expected a folder")
    _check_ancestors(path, what)
    return path


def make_dir(path, what: str = "output folder", inputs: Iterable = ()) -> Path:
    """:func:`check_output_dir`, then create the folder (and its parents)."""
    path = check_output_dir(path, what, inputs)
    path.mkdir(parents=True, exist_ok=True)
    return path


def check_output_path(path, overwrite: bool = False, inputs: Iterable = (), what: str = "output") -> Path:
    """Validate an output path before any work is done.

    Raises :class:`InputError` when ``path`` is one of ``inputs`` or lies in an input folder
    (``inputs`` holds files and folders), exists and ``overwrite`` is False, is a directory, or
    has a file where a parent folder should be. Creates nothing: the parent folder is made when
    the file is written (:func:`atomic_path`), so a run that fails leaves no empty folders.
    """
    path = Path(path)
    refuse_inputs(path, inputs, what)
    if path.is_dir():
        raise InputError(f"{what} {path} is a directory; expected a file path")
    if path.exists() and not overwrite:
        raise OutputExists(f"{what} {path} already exists")
    _check_ancestors(path, what)
    return path


@contextlib.contextmanager
def atomic_path(path) -> Iterator[Path]:
    """Yield a temporary path beside ``path``; on success it is renamed onto ``path`` at once.

    Readers never see a partial file; on error the temporary file is removed and ``path`` is
    left as it was.
    """
    path = Path(path)
    make_dir(path.parent, what=f"the folder of {path}")
    fd, tmp = tempfile.mkstemp(prefix=f".{path.stem}.", suffix=path.suffix, dir=path.parent)
    os.close(fd)
    umask = os.umask(0)
    os.umask(umask)
    os.chmod(tmp, 0o666 & ~umask)           # mkstemp makes 0600; results are ordinary files
    tmp = Path(tmp)
    try:
        yield tmp
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()


def load_npz(path, what: str, required=()) -> dict:
    """Every array of the ``.npz`` archive ``path`` (pickles refused), with one clear error naming
    the file for each way it can be unreadable: missing, truncated, not an archive (a text file,
    a bare ``.npy``), or lacking one of the ``required`` arrays."""
    import zipfile

    path = Path(path)
    if not path.is_file():
        raise InputError(f"{what} not found: {path}")
    broken = (ValueError, OSError, EOFError, zipfile.BadZipFile)
    try:
        data = np.load(path, allow_pickle=False)
    except broken as exc:
        detail = "" if "pickle" in str(exc) else f": {type(exc).__name__}: {exc}"
        raise InputError(f"{path}: not a readable {what} (expected a .npz archive of arrays{detail})") from None
    if not isinstance(data, np.lib.npyio.NpzFile):
        raise InputError(f"{path}: not a {what}: a single .npy array, expected a .npz archive of arrays")
    with data:
        missing = [k for k in required if k not in data.files]
        if missing:
            raise InputError(f"{path}: missing array {', '.join(repr(k) for k in missing)} (a {what} holds "
                             f"{', '.join(required)}; this one has {sorted(data.files)})")
        try:
            return {k: data[k] for k in data.files}
        except broken as exc:
            raise InputError(f"{path}: {what} is damaged (truncated?): {type(exc).__name__}: {exc}") from None


def save_npz(path, **arrays) -> Path:
    """Write arrays to a compressed ``.npz`` atomically (``path`` must end in ``.npz``)."""
    path = Path(path)
    if path.suffix != ".npz":
        raise InputError(f"{path}: expected a file name ending in .npz")
    for name, value in arrays.items():
        value = np.asarray(value)
        if value.dtype.kind == "f" and not np.all(np.isfinite(value)):
            raise InputError(f"refusing to write {path}: array {name!r} holds NaN or inf")
    with atomic_path(path) as tmp:
        with open(tmp, "wb") as fh:
            np.savez_compressed(fh, **arrays)
    return path


def save_png(path, image: np.ndarray) -> Path:
    """Write an 8-bit image atomically. ``image`` is ``(H, W)`` gray or ``(H, W, 3)`` RGB."""
    import cv2

    image = np.asarray(image)
    if image.dtype != np.uint8:
        raise InputError(f"{path}: PNG images must be uint8, got {image.dtype}")
    if image.ndim == 3:
        image = image[..., ::-1]  # RGB -> OpenCV's BGR
    with atomic_path(path) as tmp:
        if not cv2.imwrite(str(tmp), np.ascontiguousarray(image)):
            raise InputError(f"cannot write PNG {path}")
    return Path(path)


def nocs_to_rgb8(nocs: np.ndarray, mask: np.ndarray | None = None) -> np.ndarray:
    """NOCS in [0, 1] ``(H, W, 3)`` to an 8-bit RGB image (background black)."""
    img = np.clip(np.asarray(nocs, dtype=np.float64), 0.0, 1.0) * 255.0 + 0.5
    img = img.astype(np.uint8)
    if mask is not None:
        img[~np.asarray(mask, dtype=bool)] = 0
    return img
