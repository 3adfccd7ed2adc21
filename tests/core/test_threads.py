"""mirefine.core.threads: the torch thread context manager restores the setting."""
import pytest
import torch

from mirefine.core.threads import torch_threads


def test_torch_threads_restores_the_setting():
    before = torch.get_num_threads()
    with torch_threads(1):
        assert torch.get_num_threads() == 1
    assert torch.get_num_threads() == before
    with pytest.raises(ValueError, match="positive integer"):
        with torch_threads(0):
            pass
