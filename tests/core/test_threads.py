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


def test_drjit_threads_sets_and_restores_the_pool():
    import drjit as dr
    import pytest

    from mirefine.core.threads import drjit_threads

    before = dr.thread_count()
    with drjit_threads(1):
        assert dr.thread_count() == 1
    assert dr.thread_count() == before
    with drjit_threads(None):
        assert dr.thread_count() == before
    with pytest.raises(ValueError, match="positive integer"):
        with drjit_threads(0):
            pass
