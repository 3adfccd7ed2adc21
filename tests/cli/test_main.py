"""The ``mirefine`` command (mirefine.cli): the console script and ``--threads`` before or after the
subcommand."""
import subprocess
import sys


def test_console_script_help():
    done = subprocess.run([sys.executable, "-m", "mirefine.cli", "--help"], capture_output=True, text=True)
    assert done.returncode == 0 and "render" in done.stdout and "demo" in done.stdout


def test_threads_before_or_after_the_subcommand():
    from mirefine.cli import build_parser

    parser = build_parser()
    base = ["eval", "--models", "m", "--scene", "s", "--results", "r.csv"]
    assert parser.parse_args(base).threads is None
    assert parser.parse_args(["--threads", "2", *base]).threads == 2
    assert parser.parse_args([*base, "--threads", "3"]).threads == 3
