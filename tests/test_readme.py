"""Every ``python`` block of the README runs as written (they are what a new user copies first)."""
import re
from pathlib import Path

import pytest

README = Path(__file__).resolve().parent.parent / "README.md"
BLOCKS = re.findall(r"^```python\n(.*?)^```", README.read_text(), flags=re.S | re.M)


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
