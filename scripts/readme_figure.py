#!/usr/bin/env python3
"""The README's demo picture, docs/img/brake-compare.png, from a current run.

Usage::

    python3 scripts/readme_figure.py                 # runs the demo below (~2 min), then draws
    python3 scripts/readme_figure.py --from DIR      # draws an existing run of that same demo

The run is ``pmpc demo --scenario brake --compare --key-bits 2048``
(lockstep, the scenario's full length). The picture is the demo's own
report (:func:`pmpc_app.demo.report.build_figure`), drawn at a lower
resolution to keep the repository small, and its PNG text chunks name this
script and the demo command, so ``tests/test_docs.py`` can tell that the
README shows this script's output and not a picture drawn some other way.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "docs" / "img" / "brake-compare.png"
DEMO = ["demo", "--scenario", "brake", "--compare", "--key-bits", "2048"]
SOURCE = "scripts/readme_figure.py"
DPI = 72


def _check_run(folder: Path) -> None:
    """Refuse a folder that is not a run of :data:`DEMO` (another scenario, key size or clock)."""
    for ctl in ("pmpc", "baseline"):
        m = json.loads((folder / ctl / "metrics.json").read_text())
        if m.get("scenario") != "brake" or m.get("realtime"):
            raise SystemExit(f"{folder}: not a lockstep brake --compare run")
    if json.loads((folder / "pmpc" / "metrics.json").read_text()).get("key_bits") != 2048:
        raise SystemExit(f"{folder}: not a 2048-bit run")


def draw(folder: Path, out: Path = OUT) -> None:
    """Draw the run's report into ``out``, stamped with where it came from."""
    sys.path.insert(0, str(ROOT))
    import matplotlib.pyplot as plt

    from pmpc_app.demo.report import build_figure, load_run

    fig = build_figure([load_run(folder / "pmpc"), load_run(folder / "baseline")])
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=DPI, metadata={"Source": SOURCE, "Command": "pmpc " + " ".join(DEMO),
                                        "Software": "matplotlib (pmpc_app.demo.report)"})
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--from", dest="source", type=Path, help="an existing run folder of the same demo")
    args = ap.parse_args(argv)
    if args.source:
        _check_run(args.source)
        draw(args.source)
    else:
        with tempfile.TemporaryDirectory() as tmp:
            run = Path(tmp) / "run"
            subprocess.run([sys.executable, "-m", "pmpc", *DEMO, "--out", str(run), "--quiet"], check=True, cwd=ROOT)
            draw(run)
    print(OUT.relative_to(ROOT))
    return 0


if __name__ == "__main__":
    sys.exit(main())
