"""Exception types of mirefine.

Every error raised for bad input names the argument, file or field at fault and
what was expected, so that a message alone tells the user what to fix.
"""
from __future__ import annotations


class MirefineError(Exception):
    """Base class of all errors raised by mirefine."""


class InputError(MirefineError, ValueError):
    """An argument, file or field holds a value mirefine cannot use.

    Subclasses ``ValueError`` so that generic callers catching ``ValueError`` still work.
    """


class BackendUnavailableError(MirefineError, RuntimeError):
    """The rendering backend (Mitsuba variant, libLLVM, CUDA) cannot be used on this machine."""
