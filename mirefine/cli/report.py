"""``mirefine report``: the offline HTML page of a refine, pipeline or batch run
(:mod:`mirefine.report.page`)."""
from __future__ import annotations

import sys
from pathlib import Path

REPORT_HELP = ("at the end, write the run's HTML page (as `mirefine report` does: RUN_report/ beside RUN.csv, "
               "OUT/report/ for a batch)")


def write_run_report(run_path) -> None:
    """``--report``'s page of a finished run, beside it."""
    from mirefine.report.page import write_report

    write_report(run_path, log=lambda m: print(m, file=sys.stderr))


def cmd_report(args) -> int:
    from mirefine.report.page import write_report

    page = write_report(args.run, args.output, log=lambda m: print(m, file=sys.stderr))
    print(f"wrote {page} (open it in a browser; it needs no server)")
    return 0


def add_report(sub) -> None:
    p = sub.add_parser("report", help="an offline HTML page of a refine, pipeline or batch run: summary, one card "
                                      "per group with the views' outlines, sorting and filtering")
    p.add_argument("run", type=Path, metavar="RUN",
                   help="a refine/pipeline results CSV (with its .json beside it) or a batch output folder")
    p.add_argument("-o", "--output", type=Path, default=None, metavar="DIR",
                   help="the page's folder: DIR/index.html and DIR/img/ (default: RUN_report/ beside RUN.csv, "
                        "OUT/report/ for a batch folder); an earlier report there is replaced, any other folder "
                        "with files is refused")
    p.set_defaults(func=cmd_report)
