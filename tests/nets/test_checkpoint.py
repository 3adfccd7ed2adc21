"""mirefine.nets.checkpoint: files that are not checkpoints are named in one line."""
import pytest

from mirefine.core.errors import InputError


def test_checkpoints_that_are_not_checkpoints_are_named(tmp_path, rgb_scene_writer, default_model):
    import torch

    from mirefine.nets.checkpoint import load_network

    _, _, ckpt, _ = rgb_scene_writer(tmp_path / "s", default_model, seed=1)
    text = tmp_path / "text.pt"
    text.write_text("hello\n")
    with pytest.raises(InputError, match=r"text.pt: not a mirefine network checkpoint \(UnpicklingError"):
        load_network(text)
    state = torch.load(ckpt, weights_only=False)
    state["net_config"]["decoder_width"] = 32                 # settings that the weights do not fit
    torch.save(state, tmp_path / "mismatch.pt")
    with pytest.raises(InputError, match=r"mismatch.pt: its weights do not fit the network its settings describe"):
        load_network(tmp_path / "mismatch.pt")
    state = torch.load(ckpt, weights_only=False)
    key = next(k for k, v in state["model"].items() if v.is_floating_point())
    state["model"][key] = torch.full_like(state["model"][key], float("nan"))
    torch.save(state, tmp_path / "nan.pt")
    with pytest.raises(InputError, match=r"nan.pt: the checkpoint's weights hold NaN or inf"):
        load_network(tmp_path / "nan.pt")
