"""Network ensembles: probabilities averaged exactly, a drop-in for one network, checkpoints that
cannot be combined refused with both named, inference only."""
from pathlib import Path


def test_checkpoint_argument_one_path_or_an_ensemble():
    import argparse

    from mirefine.cli.options import CheckpointPaths
    from mirefine.nets.checkpoint import checkpoint_label

    ap = argparse.ArgumentParser()
    ap.add_argument("--checkpoint", type=Path, nargs="+", action=CheckpointPaths)
    one = ap.parse_args(["--checkpoint", "a.pt"]).checkpoint
    two = ap.parse_args(["--checkpoint", "a.pt", "b.pt"]).checkpoint
    assert one == Path("a.pt") and two == [Path("a.pt"), Path("b.pt")]
    assert checkpoint_label(one) == "a.pt" and checkpoint_label(two) == ["a.pt", "b.pt"]
