"""``pmpc report``: redraw a demo's report from its traces."""

from __future__ import annotations

import argparse
from pathlib import Path

from pmpc.errors import UserError

NAME = "report"
HELP = "redraw report.png (and metrics) of a demo run from its traces"
DESCRIPTION = """\
TRACE is a demo's output folder (holding sim-trace.jsonl and onboard-*.jsonl),
a --compare folder holding one such folder per controller, or a bare simulator
trace file (`pmpc sim --trace FILE`). The picture goes to TRACE/report.png
(or FILE.png) unless --out says otherwise.
"""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("trace", metavar="TRACE", help="a demo output folder")
    parser.add_argument("--out", help="PNG to write (default TRACE/report.png)")


def run(args: argparse.Namespace) -> int:
    from pmpc_app.demo.report import draw_report, load_run

    folder = Path(args.trace)
    if folder.is_file():  # a bare `pmpc sim --trace FILE`
        out = Path(args.out) if args.out else folder.with_suffix(".png")
        draw_report([load_run(folder)], out)
        print(f"report: {out}")
        return 0
    if not folder.is_dir():
        raise UserError(f"{folder}: no such file or directory (expected a demo folder or a sim trace)")
    folders = [folder] if (folder / "sim-trace.jsonl").exists() else sorted(
        (p for p in folder.iterdir() if (p / "sim-trace.jsonl").exists()),
        key=lambda p: (p.name != "pmpc", p.name))  # the columns in the order pmpc demo --compare draws them
    if not folders:
        raise UserError(f"{folder}: no sim-trace.jsonl in it or in its sub-folders")
    runs = [load_run(f) for f in folders]
    out = Path(args.out) if args.out else folder / "report.png"
    draw_report(runs, out)
    print(f"report: {out}")
    return 0
