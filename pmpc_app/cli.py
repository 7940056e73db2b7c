"""The ``pmpc`` command line.

Sub-commands are discovered in :mod:`pmpc_app.commands`: every module there that
defines ``NAME``, ``HELP``, ``add_arguments(parser)`` and ``run(args) -> int``
becomes ``pmpc NAME``. Modules are imported only to build the parser, and they
keep their heavy imports inside ``run`` so that ``pmpc --help`` stays fast and
the coordinator host never loads simulator or plotting code.
"""

from __future__ import annotations

import argparse
import importlib
import pkgutil
import re
import sys
from types import ModuleType
from typing import Sequence

from pmpc import __version__
from pmpc.errors import UserError


def _command_modules() -> list[ModuleType]:
    import pmpc_app.commands as pkg

    mods = []
    for info in sorted(pkgutil.iter_modules(pkg.__path__), key=lambda i: i.name):
        if info.name.startswith("_"):
            continue
        mod = importlib.import_module(f"pmpc_app.commands.{info.name}")
        if all(hasattr(mod, a) for a in ("NAME", "HELP", "add_arguments", "run")):
            mods.append(mod)
    return mods


_ROLE = re.compile(r":(?:mod|func|class|meth|data|attr|obj|exc):`(~?)([^`]+)`")
_LITERAL = re.compile(r"``([^`]+)``")


def plain_text(text: str | None) -> str | None:
    """A docstring used as ``--help`` text, without its Sphinx markup.

    Several commands' descriptions are their module docstrings, written for
    the code's readers (``x``, :mod:`x`); a user reading ``--help`` should
    see ``x`` as plain x. ``:func:`~a.b``` shows as b, as Sphinx shows it.
    """
    if not text:
        return text
    text = _ROLE.sub(lambda m: m.group(2).rsplit(".", 1)[-1] if m.group(1) else m.group(2), text)
    return _LITERAL.sub(r"\1", text)


def _plain_help(parser: argparse.ArgumentParser) -> None:
    """:func:`plain_text` on a parser's description and option help, sub-commands included."""
    parser.description = plain_text(parser.description)
    for action in parser._actions:
        if isinstance(action.help, str):
            action.help = plain_text(action.help)
        if isinstance(action, argparse._SubParsersAction):
            for sub in action.choices.values():
                _plain_help(sub)


class _Parser(argparse.ArgumentParser):
    """argparse with exit code 2 and one line for usage errors (its default)."""


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(
        prog="pmpc",
        description=(
            "Privacy-preserving MPC for ROSbot platoons: an untrusted coordinator "
            "solves the platoon's MPC problem over Paillier-encrypted data."
        ),
    )
    parser.add_argument("--version", action="version", version=f"pmpc {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for mod in _command_modules():
        p = sub.add_parser(mod.NAME, help=mod.HELP, description=getattr(mod, "DESCRIPTION", mod.HELP),
                           formatter_class=argparse.RawDescriptionHelpFormatter)
        mod.add_arguments(p)
        p.set_defaults(_run=mod.run)
    _plain_help(parser)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    from pmpc_app.child_lifetime import apply_from_env

    apply_from_env()   # a demo's or a bench's child: end with it
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "_run", None):
        parser.print_help()
        return 2
    try:
        return int(args._run(args) or 0)
    except UserError as exc:
        for line in exc.lines:
            print(f"pmpc {args.command}: error: {line}", file=sys.stderr)
        return exc.code
    except KeyboardInterrupt:
        print(f"pmpc {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
