"""Command-line interface: ``mirefine <command> ...`` (``mirefine --help`` lists them).

One module per group of commands (:mod:`.scenes`, :mod:`.refine`, :mod:`.evaluate`, :mod:`.nets`);
their options take their defaults and help texts from the settings dataclasses
(:mod:`.options`). docs/cli.md is generated from this parser (:mod:`.reference`).
"""
from __future__ import annotations

import argparse
import os
import sys

from mirefine.cli import batch, evaluate, nets, predict_settings, refine, report, scenes
from mirefine.cli.options import positive_int
from mirefine.core.errors import Interrupted, MirefineError, OutputExists

#: The commands, in the order ``--help`` lists them.
COMMANDS = (scenes.add_render, refine.add_demo, refine.add_refine, evaluate.add_eval, scenes.add_render_gt,
            scenes.add_cameras_from_gt, nets.add_synth, nets.add_backgrounds, nets.add_train, nets.add_route,
            predict_settings.add_checkpoint_settings, nets.add_autolabel, nets.add_predict, refine.add_pipeline, batch.add_batch, evaluate.add_overlay,
            report.add_report, scenes.add_models_info)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="mirefine", description="multi-view 6-DoF object pose refinement with a differentiable renderer; "
        "`mirefine COMMAND --help` describes a command and its options (docs/cli.md lists them all)")
    parser.add_argument("--threads", type=positive_int, default=None,
                        help="torch threads (default 1 beside Dr.Jit's rendering; every core for `train`)")
    parser.add_argument("--drjit-threads", type=positive_int, default=None,
                        help="Dr.Jit's rendering threads (default: every core; `batch --workers` sets its actors' own)")
    sub = parser.add_subparsers(dest="command", required=True)
    for add in COMMANDS:
        add(sub)
    for command in sub.choices.values():            # --threads also after the subcommand (mirefine eval --threads 2)
        command.add_argument("--threads", type=positive_int, default=argparse.SUPPRESS,
                             help="torch threads (as before the subcommand)")
        command.add_argument("--drjit-threads", type=positive_int, default=argparse.SUPPRESS,
                             help="Dr.Jit's rendering threads (as before the subcommand)")
    return parser


def main(argv=None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    from mirefine.core.threads import drjit_threads, torch_threads

    threads = args.threads
    if threads is None:
        threads = (os.cpu_count() or 1) if args.command == "train" else 1
    from mirefine.core.interrupts import catch_interrupts

    try:
        with torch_threads(threads), drjit_threads(args.drjit_threads), catch_interrupts():
            return args.func(args)
    except Interrupted as exc:      # Ctrl-C in a command that keeps its finished work: what it kept
        print(f"mirefine {args.command}: {exc}", file=sys.stderr)
        return 130
    except KeyboardInterrupt:
        print(f"mirefine {args.command}: interrupted", file=sys.stderr)
        return 130
    except OutputExists as exc:
        print(f"mirefine {args.command}: error: {exc.for_command_line()}", file=sys.stderr)
        return 2
    except MirefineError as exc:
        print(f"mirefine {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:          # the file system refused (permissions, a full disk): say which file
        where = " -> ".join(str(f) for f in (exc.filename, exc.filename2) if f)
        print(f"mirefine {args.command}: error: {where + ': ' if where else ''}{exc.strerror or exc}", file=sys.stderr)
        return 2
