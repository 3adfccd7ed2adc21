"""The ``mirefine`` command (mirefine.cli): the console script, ``python -m mirefine``, help for
every option, and ``--threads`` before or after the subcommand."""
import argparse
import subprocess
import sys

import pytest

from mirefine.cli import build_parser


@pytest.mark.parametrize("module", ["mirefine", "mirefine.cli"])
def test_python_m_runs_the_command(module):
    done = subprocess.run([sys.executable, "-m", module, "--help"], capture_output=True, text=True, check=False)
    assert done.returncode == 0 and "render" in done.stdout and "demo" in done.stdout
    assert "``" not in done.stdout                       # plain text, no reStructuredText markup


def test_every_option_of_every_command_is_explained():
    parser = build_parser()
    subparsers = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    bare = [f"{name} {' / '.join(a.option_strings)}" for name, sub in subparsers.choices.items()
            for a in sub._actions if a.option_strings and not a.help]
    assert bare == []
    assert [c.dest for c in subparsers._choices_actions if not c.help] == []      # `mirefine --help` lists each


def test_help_of_every_command_prints(capsys):
    # Formatting the help runs every option's help text through argparse's "%" formatting, which
    # the check above does not: a bare "%" in a docstring-derived help once crashed `train --help`.
    parser = build_parser()
    subparsers = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    for name in subparsers.choices:
        with pytest.raises(SystemExit) as done:
            parser.parse_args([name, "--help"])
        assert done.value.code == 0, name
        assert f"usage: mirefine {name}" in capsys.readouterr().out


def test_threads_before_or_after_the_subcommand():
    parser = build_parser()
    base = ["eval", "--models", "m", "--scene", "s", "--results", "r.csv"]
    assert parser.parse_args(base).threads is None
    assert parser.parse_args(["--threads", "2", *base]).threads == 2
    assert parser.parse_args([*base, "--threads", "3"]).threads == 3
