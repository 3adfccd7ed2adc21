"""A bank of real photographs for the synthetic scenes' table tops and distractor boxes.

The photographs come from packages that ship them (Debian's desktop wallpaper packages, see
``scripts/get_backgrounds.sh``), never from the test frames. ``build_bank`` cuts each image into a
few random square patches (several scales), stores them as one compact ``uint8`` array, and
``BackgroundBank.sample`` draws a patch with a random flip, quarter turn and colour change, as a
linear-RGB float texture for Mitsuba.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from mirefine.core.errors import InputError
from mirefine.core.io import atomic_path, load_npz

IMAGE_SUFFIXES = (".jpg", ".jpeg", ".png", ".webp")


def collect_images(folders) -> list[Path]:
    """All image files under ``folders`` (recursive, sorted; preview thumbnails skipped)."""
    paths = []
    for folder in folders:
        folder = Path(folder)
        if not folder.is_dir():
            raise InputError(f"background folder {folder} does not exist")
        paths += [p for p in folder.rglob("*") if p.suffix.lower() in IMAGE_SUFFIXES and "screenshot" not in p.name]
    return sorted(set(paths))


def build_bank(images, out_path, size: int = 256, per_image: int = 6, seed: int = 0, log=print) -> int:
    """Cut ``per_image`` random square patches of ``size`` px from each image into ``out_path`` (.npz).

    Patches span 25-100% of the image's shorter side, so both coarse layout and fine texture
    appear. Unreadable files and images smaller than ``size`` are skipped (and said). Returns the
    number of patches.
    """
    import cv2

    rng = np.random.default_rng(seed)
    patches, sources = [], []
    for path in images:
        img = cv2.imread(str(path), cv2.IMREAD_COLOR)
        if img is None or min(img.shape[:2]) < size:
            log(f"skipped {path} (unreadable or smaller than {size} px)")
            continue
        img = cv2.cvtColor(img, cv2.COLOR_BGR2RGB)
        h, w = img.shape[:2]
        for _ in range(per_image):
            side = int(min(h, w) * rng.uniform(0.25, 1.0))
            side = max(side, size)
            y, x = rng.integers(0, h - side + 1), rng.integers(0, w - side + 1)
            patches.append(cv2.resize(img[y:y + side, x:x + side], (size, size), interpolation=cv2.INTER_AREA))
            sources.append(str(path))
    if not patches:
        raise InputError(f"no usable background images among {len(images)} file(s)")
    with atomic_path(Path(out_path)) as tmp:
        with open(tmp, "wb") as fh:
            np.savez_compressed(fh, images=np.stack(patches), sources=np.array(sources))
    log(f"wrote {len(patches)} patches of {size} px from {len(set(sources))} images to {out_path}")
    return len(patches)


@dataclass
class BackgroundBank:
    """Photo patches ``(N, S, S, 3)`` uint8 (sRGB)."""

    images: np.ndarray
    path: Path | None = None

    @classmethod
    def load(cls, path) -> "BackgroundBank":
        path = Path(path)
        if not path.is_file():
            raise InputError(f"background bank {path} does not exist (make one with `mirefine backgrounds`)")
        images = load_npz(path, "background bank", required=("images",))["images"]
        if images.ndim != 4 or images.shape[-1] != 3 or images.dtype != np.uint8 or not len(images):
            raise InputError(f"{path}: 'images' must be a non-empty (N, S, S, 3) uint8 array, got {images.shape} {images.dtype}")
        return cls(images, path)

    def __len__(self) -> int:
        return len(self.images)

    def sample(self, rng, size: int | None = None) -> np.ndarray:
        """A random patch as a linear-RGB float32 texture in (0, 1), optionally resized."""
        import cv2

        img = self.images[rng.integers(len(self.images))]
        img = np.rot90(img, int(rng.integers(4)))
        if rng.uniform() < 0.5:
            img = img[:, ::-1]
        if size is not None and size != img.shape[0]:
            img = cv2.resize(np.ascontiguousarray(img), (size, size), interpolation=cv2.INTER_AREA)
        x = img.astype(np.float32) / 255.0
        gray = x.mean(axis=2, keepdims=True)
        x = gray + (x - gray) * rng.uniform(0.4, 1.2)                 # saturation
        x = x * rng.uniform(0.5, 1.1) * rng.uniform(0.85, 1.0, 3)     # brightness, tint
        x = np.clip(x, 0.0, 1.0)
        linear = np.where(x <= 0.04045, x / 12.92, ((x + 0.055) / 1.055) ** 2.4)
        return np.clip(linear, 0.01, 0.95).astype(np.float32)
