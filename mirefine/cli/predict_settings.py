"""The prediction settings a run takes from the command line and from its checkpoint: the
``--object-detect-scales`` words, :func:`predict_config` (the flags, and the detection scales a
checkpoint records where no flag gives them), and ``mirefine checkpoint-settings``, which shows
and records them (:func:`mirefine.nets.checkpoint.record_predict_settings`)."""
from __future__ import annotations

from pathlib import Path

from mirefine.cli.options import add_overwrite
from mirefine.core.errors import MirefineError


def object_detect_scales(values) -> tuple:
    """``--object-detect-scales`` as ``PredictConfig.object_detect_scales``: ``OBJ=SCALE[,SCALE]``
    words as ``(obj_id, scales)`` pairs."""
    from mirefine.core.errors import InputError

    out = []
    for v in values:
        obj, _, scales = v.partition("=")
        try:
            out.append((int(obj), tuple(float(x) for x in scales.split(","))))
        except ValueError:
            raise InputError(f"--object-detect-scales takes OBJ=SCALE[,SCALE...] words (e.g. 8=0.7), got {v!r}") from None
    return tuple(out)


def predict_config(args, checkpoint=None, log=None):
    """The run's :class:`PredictConfig`: the flags, and for the detection scales the command line
    did not set, those the checkpoint (``checkpoint``, else ``args.checkpoint``, else the bundled
    one) records (:func:`mirefine.nets.checkpoint.read_predict_settings`); ``log`` (default: standard
    error) is told which it took."""
    import sys

    from mirefine.nets.checkpoint import BUNDLED_CHECKPOINT, read_predict_settings
    from mirefine.nets.inference import with_recorded

    flags = args.predict_flags
    cfg = flags.build(args)
    ckpt = checkpoint if checkpoint is not None else (getattr(args, "checkpoint", None) or BUNDLED_CHECKPOINT)
    recorded = read_predict_settings(ckpt)
    given = flags.given(args)
    taken = {k: v for k, v in recorded.items() if k not in given}
    if taken:
        with flags.naming_flags():
            cfg = with_recorded(cfg, recorded, given)
        say = log or (lambda m: print(m, file=sys.stderr))
        say("detection scales recorded in the checkpoint: " + "; ".join(
            f"{flags.flags[k][0]} {_shown_setting(k, v)}" for k, v in taken.items()) + " (a flag given overrides)")
    return cfg


def _shown_setting(name: str, value) -> str:
    if name == "object_detect_scales":
        return " ".join(f"{o}=" + ",".join(f"{x:g}" for x in sc) for o, sc in value)
    return " ".join(f"{x:g}" for x in value)


def cmd_checkpoint_settings(args) -> int:
    from mirefine.core.io import check_output_path
    from mirefine.nets.checkpoint import read_predict_settings, record_predict_settings

    settings = {}
    if args.detect_scales is not None:
        settings["detect_scales"] = tuple(args.detect_scales)
    if args.object_detect_scales is not None:
        settings["object_detect_scales"] = object_detect_scales(args.object_detect_scales)
    if args.output is None:
        if settings or args.clear:
            raise MirefineError("the settings to record need -o/--output: the copy of the checkpoint to write "
                                "(the checkpoint itself is never changed)")
        recorded = read_predict_settings(args.checkpoint)
        print(f"{args.checkpoint}: " + ("; ".join(f"{k} {_shown_setting(k, v)}" for k, v in recorded.items())
                                        if recorded else "no prediction settings recorded"))
        return 0
    if args.clear and settings:
        raise MirefineError("--clear removes the record: give it without --detect-scales/--object-detect-scales")
    if not settings and not args.clear:
        raise MirefineError("nothing to record: give --detect-scales and/or --object-detect-scales (or --clear)")
    check_output_path(args.output, args.overwrite, inputs=[args.checkpoint], what="--output")
    record_predict_settings(args.checkpoint, args.output, settings)
    recorded = read_predict_settings(args.output)               # what a run will read: read back
    print(f"wrote {args.output}: " + ("; ".join(f"{k} {_shown_setting(k, v)}" for k, v in recorded.items())
                                     if recorded else "no prediction settings recorded"))
    return 0


def add_checkpoint_settings(sub) -> None:
    p = sub.add_parser("checkpoint-settings", help="show the prediction settings a checkpoint records, or write a "
                       "copy of it that records the detection scales its objects are found at")
    p.add_argument("checkpoint", type=Path, help="a model.pt of `mirefine train` or a routed checkpoint")
    p.add_argument("--detect-scales", type=float, nargs="+", default=None, metavar="SCALE",
                   help="the detection scales to record (as `mirefine predict --detect-scales`)")
    p.add_argument("--object-detect-scales", nargs="+", default=None, metavar="OBJ=SCALE[,SCALE]",
                   help="objects' own detection scales to record (as `mirefine predict --object-detect-scales`, "
                        "e.g. 5=0.7 8=0.7)")
    p.add_argument("--clear", action="store_true", help="write the copy without any recorded settings")
    p.add_argument("-o", "--output", type=Path, default=None,
                   help="the copy to write (default: only show what the checkpoint records)")
    add_overwrite(p, "the output checkpoint")
    p.set_defaults(func=cmd_checkpoint_settings)
