"""What the commands share: argument types, and flags generated from the settings dataclasses.

A settings field has one default and one description, in its dataclass (the field's default and
its entry in the class docstring's ``Attributes:``). :class:`ConfigFlags` turns fields into flags
with that default and that text as help, builds the dataclass from the parsed arguments, and
turns a :class:`mirefine.core.errors.ConfigError` into a message that names the flag.
"""
from __future__ import annotations

import argparse
import dataclasses
import inspect
import re

import numpy as np

from mirefine.core.errors import ConfigError, MirefineError


# ------------------------------------------------------------------------------ argument types
def numbers(count: int, what: str):
    """An argparse type: ``count`` finite numbers separated by spaces or commas, as float64."""
    def parse(text: str) -> np.ndarray:
        parts = text.replace(",", " ").split()
        try:
            values = np.array([float(p) for p in parts], dtype=np.float64)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected {count} numbers ({what}), got {text!r}") from None
        if len(values) != count:
            raise argparse.ArgumentTypeError(f"expected {count} numbers ({what}), got {len(values)}: {text!r}")
        if not np.all(np.isfinite(values)):
            raise argparse.ArgumentTypeError(f"expected finite numbers ({what}), got {text!r}")
        return values
    return parse


def image_size(text: str) -> tuple[int, int]:
    """An argparse type: ``WIDTHxHEIGHT`` in pixels."""
    try:
        w, h = (int(x) for x in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected WIDTHxHEIGHT in pixels, e.g. 640x480, got {text!r}") from None
    if w <= 0 or h <= 0:
        raise argparse.ArgumentTypeError(f"width and height must be > 0, got {text!r}")
    return w, h


def positive_int(text: str) -> int:
    """An argparse type: an integer > 0."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {text!r}") from None
    if value <= 0:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {value}")
    return value


def non_negative_int(text: str) -> int:
    """An argparse type: an integer >= 0."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer >= 0, got {text!r}") from None
    if value < 0:
        raise argparse.ArgumentTypeError(f"expected an integer >= 0, got {value}")
    return value


def non_negative(text: str) -> float:
    """An argparse type: a finite number >= 0."""
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not np.isfinite(v) or v < 0:
        raise argparse.ArgumentTypeError(f"expected a number >= 0, got {text!r}")
    return v


class CheckpointPaths(argparse.Action):
    """``--checkpoint P [P ...]``: one path stays a ``Path``; several become a list, whose networks
    predict as one ensemble (:mod:`mirefine.nets.ensemble`)."""

    def __call__(self, parser, namespace, values, option_string=None):
        setattr(namespace, self.dest, values[0] if len(values) == 1 else list(values))


# ------------------------------------------------------------------------------ common flags
MODELS_HELP = "BOP models folder (obj_XXXXXX.ply, models_info.json)"
SCENE_HELP = "BOP scene folder (rgb/, scene_camera.json; scene_gt.json where ground truth is used)"
OBJ_ID_HELP = "the object's BOP id: its mesh is MODELS/obj_XXXXXX.ply"
SEED_HELP = "random seed: the same seed gives the same result"


def add_overwrite(p, what: str) -> None:
    """``--overwrite``: without it an existing output is refused and left as it is."""
    p.add_argument("--overwrite", action="store_true",
                   help=f"replace {what} if it exists (without this flag an existing output is refused, untouched)")


def add_quiet(p) -> None:
    p.add_argument("--quiet", action="store_true", help="no progress bar")


# ------------------------------------------------------------------ defaults and help from one source
_SENTENCE_END = re.compile(r"(?<!e\.g)(?<!i\.e)(?<!etc)\.(\s|$)")


def field_docs(cls) -> dict[str, str]:
    """Per field of a dataclass, its description from the class docstring's ``Attributes:``
    section (an entry ``name: text`` or ``a, b: text``; indented lines continue it)."""
    doc = inspect.getdoc(cls) or ""
    out: dict[str, str] = {}
    if "Attributes:" not in doc:
        return out
    body = doc.split("Attributes:", 1)[1].splitlines()
    current: list = []
    indent = None
    for line in body:
        if not line.strip():
            continue
        depth = len(line) - len(line.lstrip())
        entry = re.match(r"\s*([A-Za-z_][A-Za-z0-9_]*(?:, [A-Za-z_][A-Za-z0-9_]*)*): (.*)", line)
        if entry and (indent is None or depth <= indent):
            indent = depth
            current = [n.strip() for n in entry.group(1).split(",")]
            for n in current:
                out[n] = entry.group(2).strip()
        elif indent is not None and depth > indent:
            for n in current:
                out[n] += " " + line.strip()
        else:
            break
    return out


def first_sentence(text: str) -> str:
    """The first sentence of a field's description, as plain text (reST markup removed, no final period)."""
    text = re.sub(r":[a-z]+:`~?([^`]+)`", r"\1", text)
    text = text.replace("``", "")
    m = _SENTENCE_END.search(text)
    return (text[:m.start()] if m else text).rstrip(".")


def default_of(owner, name: str):
    """The default of field ``name`` of a dataclass, or of parameter ``name`` of a function."""
    if dataclasses.is_dataclass(owner):
        for f in dataclasses.fields(owner):
            if f.name == name:
                if f.default is not dataclasses.MISSING:
                    return f.default
                if f.default_factory is not dataclasses.MISSING:
                    return f.default_factory()
                raise KeyError(f"{owner.__name__}.{name} has no default")
        raise KeyError(f"{owner.__name__} has no field {name!r}")
    param = inspect.signature(owner).parameters[name]
    if param.default is inspect.Parameter.empty:
        raise KeyError(f"{owner.__name__}({name}) has no default")
    return param.default


def _shown(value) -> str:
    if isinstance(value, (tuple, list)):
        return " ".join(str(v) for v in value) if value else "none"
    return "none" if value is None else str(value)


class ConfigFlags:
    """Flags for fields of the settings dataclass ``cls`` (see the module docstring).

        flags = ConfigFlags(RefineConfig)
        flags.add(parser, "iterations", "--iters", type=int)
        ...
        config = flags.build(args)                 # RefineConfig(iterations=args.iters, ...)
    """

    def __init__(self, cls):
        self.cls = cls
        self.docs = field_docs(cls)
        self.flags: dict[str, tuple] = {}          # field -> (flag, dest, inverted)
        self.converts: dict = {}

    def add(self, parser, field: str, flag: str, *, help: str | None = None, invert: bool = False, convert=None,
            **kwargs):
        """Add ``flag`` for ``field``. ``invert``: a ``--no-...`` switch that sets a boolean field
        to False (a boolean field that defaults to False gets a switch that sets it); ``convert``:
        turns the parsed value into the field's (it may raise
        :class:`mirefine.core.errors.InputError` naming the flag). Other keyword arguments go to
        ``add_argument`` (``type``, ``nargs``, ...)."""
        default = default_of(self.cls, field)
        # A docstring's text is plain prose: its "%" is no argparse format specifier.
        text = help if help is not None else first_sentence(self.docs.get(field, "")).replace("%", "%%")
        dest = flag.lstrip("-").replace("-", "_")
        if invert or (default is False and "type" not in kwargs):      # a switch: off -> on, or on -> off
            parser.add_argument(flag, dest=dest, action="store_true", help=text)
        elif isinstance(default, bool) and "type" not in kwargs:
            raise ValueError(f"{self.cls.__name__}.{field} is boolean: give its --no-... switch (invert=True)")
        else:
            parser.add_argument(flag, dest=dest, default=default, help=f"{text} (default: {_shown(default)})".strip(),
                                action=_GivenStore, **kwargs)
        self.flags[field] = (flag, dest, invert)
        if convert is not None:
            self.converts[field] = convert

    def add_all(self, parser, prefix: str, exclude=()) -> None:
        """A flag ``prefix`` + the field's name with dashes for every number or string field, e.g.
        ``--group-hypotheses`` for ``GroupDetectConfig.hypotheses`` with ``prefix="--group-"``."""
        for f in dataclasses.fields(self.cls):
            default = default_of(self.cls, f.name)
            if f.name in exclude or isinstance(default, bool) or not isinstance(default, (int, float, str)):
                continue
            self.add(parser, f.name, prefix + f.name.replace("_", "-"), type=type(default))

    def values(self, args) -> dict:
        """The fields' values in ``args`` (tuples for several values, as the dataclasses hold them)."""
        out = {}
        for field, (_, dest, invert) in self.flags.items():
            value = getattr(args, dest)
            if invert:
                value = not value
            elif field in self.converts:
                value = self.converts[field](value)
            elif isinstance(value, list):
                value = tuple(value)
            out[field] = value
        return out

    def given(self, args) -> set:
        """The fields whose flags the command line gave (a value flag given at its default too)."""
        seen = getattr(args, _GIVEN, set())
        return {field for field, (_, dest, _inv) in self.flags.items() if dest in seen}

    def build(self, args, **fixed):
        """``cls`` from the parsed ``args`` (and the ``fixed`` fields); a settings error names the flag."""
        with self.naming_flags():
            return self.cls(**self.values(args), **fixed)

    def naming_flags(self):
        return _NamingFlags(self)


_GIVEN = "_mirefine_given_flags"


class _GivenStore(argparse._StoreAction):
    """``store``, and the destination noted as given (:meth:`ConfigFlags.given`)."""

    def __call__(self, parser, namespace, values, option_string=None):
        super().__call__(parser, namespace, values, option_string)
        seen = set(getattr(namespace, _GIVEN, set()))
        seen.add(self.dest)
        setattr(namespace, _GIVEN, seen)


class _NamingFlags:
    """Turns a :class:`ConfigError` of one of the flags' fields into a message naming the flag."""

    def __init__(self, flags: ConfigFlags):
        self.flags = flags

    def __enter__(self):
        return self

    def __exit__(self, kind, exc, tb):
        if isinstance(exc, ConfigError) and exc.config == self.flags.cls.__name__ and exc.field in self.flags.flags:
            raise MirefineError(f"{self.flags.flags[exc.field][0]} {exc.problem}") from None
        return False
