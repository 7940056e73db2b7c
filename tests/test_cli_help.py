"""``--help`` texts: every sub-command says what it does, in plain text, and the defaults agree."""

from __future__ import annotations

import argparse
import re
import subprocess
import sys

import pytest

from pmpc_app.cli import build_parser, plain_text
from pmpc.dualstep import DEFAULT_SOLVER

SPHINX = re.compile(r"``|:(?:mod|func|class|meth|data|attr|obj|exc):`")


def _parsers(parser: argparse.ArgumentParser, name: str = "pmpc"):
    """Every parser of the command tree with its full command name."""
    yield name, parser
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for sub_name, sub in action.choices.items():
                yield from _parsers(sub, f"{name} {sub_name}")


PARSERS = dict(_parsers(build_parser()))


@pytest.mark.parametrize("command", ["pmpc keys show", "pmpc keys check", "pmpc config check", "pmpc config show"])
def test_sub_sub_commands_have_a_description(command):
    description = PARSERS[command].description
    assert description and len(description.split()) >= 20
    assert description.strip().splitlines()[0] in PARSERS[command].format_help()


def test_every_command_has_a_description():
    assert [name for name, p in PARSERS.items() if not (p.description or "").strip()] == []


@pytest.mark.parametrize("command", sorted(PARSERS))
def test_help_has_no_sphinx_markup(command):
    text = PARSERS[command].format_help()
    assert not SPHINX.search(text), SPHINX.search(text).group(0)


def test_bench_help_as_a_user_sees_it():
    proc = subprocess.run([sys.executable, "-m", "pmpc", "bench", "--help"], capture_output=True, text=True,
                          timeout=60)
    assert proc.returncode == 0 and "phe baseline" in proc.stdout
    assert "``" not in proc.stdout and ":mod:" not in proc.stdout


def test_plain_text_drops_roles_and_literals():
    assert plain_text("see :mod:`pmpc.crypto.tracked` and ``--x``") == "see pmpc.crypto.tracked and --x"
    assert plain_text(":func:`~pmpc.packing.plan_qp_layout`") == "plan_qp_layout"
    assert plain_text(None) is None


def _default(command: str, dest: str = "solver"):
    return next(a.default for a in PARSERS[command]._actions if a.dest == dest)


def test_solver_defaults_agree_or_say_why():
    assert _default("pmpc provision") == _default("pmpc demo") == DEFAULT_SOLVER
    replicate = next(a for a in PARSERS["pmpc replicate"]._actions if a.dest == "solver")
    assert replicate.default == "pgs" and "thesis" in replicate.help and DEFAULT_SOLVER in replicate.help
