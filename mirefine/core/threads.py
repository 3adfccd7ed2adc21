"""Thread settings for running torch beside Dr.Jit.

Dr.Jit's LLVM backend uses every core for its kernels. On a small CPU, torch at more than one
thread competes with it: on 2 cores each refinement iteration was seen 3-6x slower at 2 torch
threads than at 1. The CLI and the benchmarks therefore run torch at one thread; library code
does not touch the setting (importing mirefine changes no global state).
"""
from __future__ import annotations

import contextlib
from typing import Iterator


@contextlib.contextmanager
def torch_threads(count: int = 1) -> Iterator[None]:
    """Run the block with ``torch.set_num_threads(count)``, restoring the old value after.

    Example::

        with torch_threads(1):
            result = refiner.refine(...)
    """
    import torch

    if isinstance(count, bool) or int(count) != count or count < 1:
        raise ValueError(f"count must be a positive integer, got {count!r}")
    previous = torch.get_num_threads()
    torch.set_num_threads(int(count))
    try:
        yield
    finally:
        torch.set_num_threads(previous)


@contextlib.contextmanager
def drjit_threads(count: int | None = None) -> Iterator[None]:
    """Run the block with Dr.Jit's thread pool at ``count`` threads (``dr.set_thread_count``),
    restoring the old count after; ``None`` leaves it as it is (every core).

    The forward renders (the start contest, Gauss-Newton's iterations, scoring) give the same
    image at any thread count: each pixel is its own computation. Adam's backward pass through the
    renderer sums gradients with atomic adds, whose order follows the threads, so its poses differ
    in the last bits between thread counts (docs/refinement.md, "The same answer every run")."""
    if count is None:
        yield
        return
    if isinstance(count, bool) or int(count) != count or count < 1:
        raise ValueError(f"count must be a positive integer, got {count!r}")
    import drjit as dr

    previous = dr.thread_count()
    dr.set_thread_count(int(count))
    try:
        yield
    finally:
        dr.set_thread_count(previous)
