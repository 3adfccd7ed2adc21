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


class OutputExists(InputError):
    """An output (or an earlier run's kept work) is in the way and is only replaced on request.

    The message says how to ask in the caller's own terms: ``overwrite=True`` from Python, and
    ``--overwrite`` from the command line (:meth:`for_command_line`, which the CLI prints).
    """

    def __init__(self, problem: str, remedy: str = "to replace it"):
        self.problem, self.remedy = problem, remedy
        super().__init__(f"{problem}; pass overwrite=True {remedy}")

    def for_command_line(self) -> str:
        return f"{self.problem}; add --overwrite {self.remedy}"


class NothingToRefine(InputError):
    """A scene holds nothing to start a refinement of the object from: no prediction folder, no
    prediction file of the object, or no starting pose for it. The batch command skips such a
    (scene, object) pair with a note; ``mirefine refine`` reports it as an error."""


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


class Interrupted(MirefineError):
    """The run was interrupted (Ctrl-C); the message says what was kept and how to resume.
    The command line exits with status 130 for it."""
