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


class ConfigError(InputError):
    """A field of a settings dataclass holds a value it cannot take.

    ``config`` and ``field`` name the field (e.g. ``RefineConfig``, ``render_size``) and ``problem``
    says what is wrong (``"must be an integer >= 8, got 7"``), so that a front end can name its own
    spelling of the field: the CLI reports ``--crop-size must be an integer >= 8, got 7``. ``flag``
    adds the command-line spelling to the message for library callers, where one is well known.
    """

    def __init__(self, config: str, field: str, problem: str, flag: str | None = None):
        self.config, self.field, self.problem = config, field, problem
        super().__init__(f"{config}.{field}{f' ({flag})' if flag else ''} {problem}")
