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
