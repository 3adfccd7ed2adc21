"""docs/cli.md, generated from the parser: every command, every option, its default and its help.

    python -m mirefine.cli.reference docs/cli.md      # rewrite it (``make docs``)

``tests/cli/test_reference.py`` checks that docs/cli.md is current.
"""
from __future__ import annotations

import argparse
import re
import sys
from pathlib import Path

HEADER = """# Command line reference

Generated from the parser by `python -m mirefine.cli.reference docs/cli.md` (`make docs`); a test
checks that it is current. Every command takes `--threads N` (torch threads; default 1 beside
Dr.Jit's rendering, every core for `train`) before or after its name. Errors print one line
naming the flag, file or field and exit with status 2. An existing output is replaced only with
`--overwrite`. Ctrl-C exits with status 130, and the long commands keep their finished work:
`refine` and `pipeline` their finished groups (`RESULTS.parts/`), `predict` its prediction files,
`synth` its shards, `train` its checkpoint; the same command resumes, other settings are refused
naming the flag. `pipeline` predicts into `pred/` beside its `-o` unless `--pred` says otherwise.
"""


def _cell(text) -> str:
    return str(text).replace("|", "\\|").replace("\n", " ")


def _default(action: argparse.Action) -> str:
    d = action.default
    if action.nargs == 0 or d is None or d is argparse.SUPPRESS or getattr(action, "required", False):
        return ""
    if isinstance(d, (list, tuple)):
        return " ".join(map(str, d))
    return str(d)


def _option(action: argparse.Action) -> tuple[str, str, str, str]:
    names = ", ".join(f"`{s}`" for s in action.option_strings) or f"`{action.dest}`"
    if action.choices:
        value = "{" + ",".join(map(str, action.choices)) + "}"
    elif action.nargs == 0:
        value = ""
    elif isinstance(action.metavar, tuple):
        value = " ".join(action.metavar)
    else:
        value = action.metavar or (action.dest.upper() if action.option_strings else "")
        if action.nargs in ("+", "*"):
            value += " ..."
        elif isinstance(action.nargs, int) and action.nargs > 1:
            value = " ".join([value] * action.nargs)
    required = " (required)" if getattr(action, "required", False) and action.option_strings else ""
    text = re.sub(r"\s*\(default: [^)]*\)$", "", (action.help or "").replace("%%", "%"))   # argparse's escape
    return names, value, _default(action), text + required


def reference(parser: argparse.ArgumentParser | None = None) -> str:
    """The markdown reference of ``parser`` (default: mirefine's)."""
    if parser is None:
        from mirefine.cli import build_parser

        parser = build_parser()
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    helps = {c.dest: c.help for c in sub._choices_actions}
    out = [HEADER]
    out.append("| command | what it does |\n|---|---|")
    out += [f"| [`{name}`](#mirefine-{name}) | {_cell(helps.get(name, ''))} |" for name in sub.choices]
    for name, command in sub.choices.items():
        out.append(f"\n## mirefine {name}\n\n{helps.get(name, '')}\n")
        out.append("| option | value | default | meaning |\n|---|---|---|---|")
        for action in command._actions:
            if isinstance(action, argparse._HelpAction) or "--threads" in action.option_strings:
                continue
            names, value, default, text = _option(action)
            out.append(f"| {names} | {_cell(value)} | {_cell(default)} | {_cell(text)} |")
    return "\n".join(out) + "\n"


def main(argv=None) -> int:
    args = list(sys.argv[1:] if argv is None else argv)
    text = reference()
    if args:
        from mirefine.core.io import atomic_path

        with atomic_path(Path(args[0])) as tmp:
            tmp.write_text(text)
        print(f"wrote {args[0]}")
    else:
        sys.stdout.write(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
