"""Selecting and checking the Mitsuba variant: the only place mirefine calls ``mi.set_variant``.

Importing mirefine sets nothing; the first renderer built (or an explicit call of
:func:`use_variant`) selects the variant. Mitsuba's variant is process-global: a program that
also uses Mitsuba for other work should select an AD variant compatible with mirefine.
"""
from __future__ import annotations

import os

from mirefine.core.errors import BackendUnavailableError, InputError

#: The variant mirefine uses unless told otherwise: CPU, autodiff, RGB.
DEFAULT_VARIANT = "llvm_ad_rgb"
#: Variants mirefine's integrator and torch bridge are written for.
SUPPORTED_VARIANTS = ("llvm_ad_rgb", "cuda_ad_rgb")
#: Oldest libLLVM seen to compile Dr.Jit's kernels here (14 and 15 fail with
#: ``LLVM ERROR: Cannot select: f32 = fminimum``, which aborts the process).
MIN_LLVM_VERSION = (17, 0, 0)

LLVM_INSTALL_HINT = ("install a newer libLLVM, e.g. `apt-get install -y libllvm19` on Debian/Ubuntu "
                     "(`make demo` / `make test` do this when run as root), or point DRJIT_LIBLLVM_PATH "
                     "at a libLLVM.so of version >= {min}")


def check_llvm() -> tuple[int, int, int]:
    """Return the libLLVM version Dr.Jit loaded; raise when it is missing or too old.

    Must run before any LLVM kernel compiles: an old libLLVM aborts the process from C++.
    """
    import drjit as dr

    version = tuple(int(x) for x in dr.detail.llvm_version())
    hint = LLVM_INSTALL_HINT.format(min=".".join(map(str, MIN_LLVM_VERSION[:1])))
    if version[0] < 0 or not dr.has_backend(dr.JitBackend.LLVM):
        where = os.environ.get("DRJIT_LIBLLVM_PATH")
        found = f" (DRJIT_LIBLLVM_PATH={where})" if where else ""
        raise BackendUnavailableError(f"Dr.Jit found no usable libLLVM{found}: {hint}")
    if version < MIN_LLVM_VERSION:
        raise BackendUnavailableError(
            f"Dr.Jit loaded libLLVM {'.'.join(map(str, version))}, which is too old for its kernels "
            f"(needs >= {'.'.join(map(str, MIN_LLVM_VERSION))}): {hint}")
    return version


def use_variant(variant: str | None = None):
    """Select and check a Mitsuba variant, register mirefine's plugins, return the ``mitsuba`` module.

    Args:
        variant: ``"llvm_ad_rgb"`` (default, CPU) or ``"cuda_ad_rgb"`` (NVIDIA GPU, when present);
            None: the environment variable ``MIREFINE_VARIANT`` where it is set (so a whole process,
            e.g. a ``mirefine synth`` run on a GPU machine, renders with one variant), else the default.

    Raises:
        InputError: ``variant`` is not one mirefine supports.
        BackendUnavailableError: libLLVM missing or too old, no CUDA device, or Mitsuba lacks
            the variant; the message says what to install.
    """
    from_env = variant is None and bool(os.environ.get("MIREFINE_VARIANT"))
    if variant is None:
        variant = os.environ.get("MIREFINE_VARIANT") or DEFAULT_VARIANT
    if variant not in SUPPORTED_VARIANTS:
        where = "the environment variable MIREFINE_VARIANT" if from_env else "variant"
        raise InputError(f"{where} must be one of {SUPPORTED_VARIANTS}, got {variant!r}")
    try:
        import drjit as dr
        import mitsuba as mi
    except ImportError as exc:  # pragma: no cover - dependency missing from the environment
        raise BackendUnavailableError(f"mitsuba/drjit are not installed ({exc}); run `make demo` "
                                      "or `pip install -e .`") from exc
    if variant.startswith("llvm"):
        check_llvm()
    elif not dr.has_backend(dr.JitBackend.CUDA):
        raise BackendUnavailableError(f"variant {variant!r} needs an NVIDIA GPU with a CUDA driver, "
                                      f"and Dr.Jit found none; use {DEFAULT_VARIANT!r}")
    if variant not in mi.variants():
        raise BackendUnavailableError(f"this Mitsuba build lacks variant {variant!r}; it has {mi.variants()}")
    if mi.variant() != variant:
        mi.set_variant(variant)
    from mirefine.render.integrator import register

    register()
    return mi
