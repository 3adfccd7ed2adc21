"""mirefine.cli.options: checkpoint arguments, and flags whose default, help and error messages come
from the settings dataclasses."""
from pathlib import Path

import pytest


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


def test_flags_take_their_default_and_help_from_the_settings_and_errors_name_the_flag():
    import argparse

    from mirefine.cli.options import ConfigFlags, field_docs, first_sentence
    from mirefine.core.errors import MirefineError
    from mirefine.refine.config import RefineConfig

    docs = field_docs(RefineConfig)
    assert docs["iterations"].startswith("maximum optimization steps") and "wrong_view_floor" in docs
    assert first_sentence("the crop (:mod:`mirefine.core.crop`), see ``size``. More text.") == \
        "the crop (mirefine.core.crop), see size"
    ap = argparse.ArgumentParser()
    flags = ConfigFlags(RefineConfig)
    flags.add(ap, "render_size", "--crop-size", type=int)
    flags.add(ap, "joint_init", "--no-joint-init", invert=True)
    flags.add(ap, "wrong_view_checks", "--checks", type=int, nargs="+")
    action = next(a for a in ap._actions if "--crop-size" in a.option_strings)
    assert action.default == 128 and action.help.startswith("crop and render resolution") and "(default: 128)" in action.help
    cfg = flags.build(ap.parse_args(["--no-joint-init", "--checks", "5", "9"]))
    assert cfg.render_size == 128 and cfg.joint_init is False and cfg.wrong_view_checks == (5, 9)
    with pytest.raises(MirefineError, match=r"^--crop-size must be an integer >= 8, got 7$"):
        flags.build(ap.parse_args(["--crop-size", "7"]))


def test_every_number_field_can_get_a_prefixed_flag():
    import argparse

    from mirefine.cli.options import ConfigFlags
    from mirefine.nets.group_detect import GroupDetectConfig

    ap = argparse.ArgumentParser()
    flags = ConfigFlags(GroupDetectConfig)
    flags.add_all(ap, "--group-")
    cfg = flags.build(ap.parse_args(["--group-hypotheses", "3", "--group-seed-threshold", "0.4"]))
    assert cfg.hypotheses == 3 and cfg.seed_threshold == 0.4 and cfg.depths == GroupDetectConfig().depths
