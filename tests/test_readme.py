"""The README's quickstarts run as written: every ``python`` block, and every ``mirefine`` line of
its ``bash`` blocks (with ``$LMO`` the shared LM-O data; they are what a new user copies first)."""
import re
import shlex
from pathlib import Path

import pytest

README = Path(__file__).resolve().parent.parent / "README.md"
BLOCKS = re.findall(r"^```python\n(.*?)^```", README.read_text(), flags=re.S | re.M)
COMMANDS = [line for block in re.findall(r"^```bash\n(.*?)^```", README.read_text(), flags=re.S | re.M)
            for line in block.splitlines() if line.startswith("mirefine ")]


def test_the_readme_has_python_blocks():
    assert len(BLOCKS) >= 2


@pytest.mark.parametrize("index", range(len(BLOCKS)))
def test_readme_python_block_runs(index):
    code = BLOCKS[index]
    namespace: dict = {}
    exec(compile(code, f"README.md python block {index}", "exec"), namespace)
    if "loss" in namespace and "T" in namespace:            # the renderer's block: a gradient came back
        import torch

        assert torch.isfinite(namespace["T"].grad).all() and namespace["T"].grad.abs().sum() > 0
        assert (namespace["out"].mask.sum(dim=(1, 2)) > 100).all()      # both cameras see the object


@pytest.mark.slow
def test_readme_command_line_quickstart_runs(lmo_dir, tmp_path, monkeypatch):
    from mirefine.cli import main

    assert COMMANDS, "the README has no mirefine command line in a bash block"
    monkeypatch.chdir(tmp_path)                              # its outputs (run/...) land in a fresh folder
    for line in COMMANDS:
        argv = shlex.split(line.replace("$LMO", str(lmo_dir)))[1:]
        assert main(argv) == 0, line
    assert (tmp_path / "run" / "ape.csv").is_file() and (tmp_path / "run" / "ape.json").is_file()
