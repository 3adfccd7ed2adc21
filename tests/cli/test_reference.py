"""docs/cli.md is the parser's reference, current: regenerate it with `make docs`."""
from pathlib import Path

from mirefine.cli.reference import reference

DOC = Path(__file__).resolve().parents[2] / "docs" / "cli.md"


def test_docs_cli_is_current():
    assert DOC.read_text() == reference(), "docs/cli.md is out of date: run `make docs`"


def test_every_command_and_option_is_in_the_reference():
    from mirefine.cli import build_parser

    text = reference()
    parser = build_parser()
    sub = next(a for a in parser._actions if a.__class__.__name__ == "_SubParsersAction")
    for name, command in sub.choices.items():
        assert f"## mirefine {name}\n" in text
        for action in command._actions:
            for flag in action.option_strings:
                if flag not in ("-h", "--help", "--threads"):
                    assert f"`{flag}`" in text, (name, flag)
