"""Ctrl-C that takes effect at the next unit of work even where native code swallowed it.

Python raises ``KeyboardInterrupt`` in the main thread at the next bytecode after SIGINT; a native
extension that checks for signals while it waits may take that exception and drop it. Inside
:func:`catch_interrupts` the handler also records the request, and :func:`check_interrupt`, called
between units of work (e.g. a scene's groups), raises it again, so an interrupted run stops at the
latest after the unit it was in.
"""
from __future__ import annotations

import signal
import threading
from contextlib import contextmanager

_requested = threading.Event()


def _handler(signum, frame):
    _requested.set()
    raise KeyboardInterrupt


@contextmanager
def catch_interrupts():
    """Record SIGINT for :func:`check_interrupt` while the block runs (main thread only; elsewhere
    a no-op); the previous handler is restored after it."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = signal.signal(signal.SIGINT, _handler)
    _requested.clear()
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)
        _requested.clear()


def check_interrupt() -> None:
    """Raise ``KeyboardInterrupt`` if SIGINT arrived inside :func:`catch_interrupts` (even if the
    first one was swallowed)."""
    if _requested.is_set():
        raise KeyboardInterrupt
