"""Entry point of the ``pdr`` command.

Every module ``pdr/cli/cmd_<name>.py`` is a subcommand: it defines ``HELP`` (one line),
``add_arguments(parser)`` and ``run(args) -> int``. Errors of the user's input
(:class:`pdr.errors.PdrError`) print as ``pdr: error: ...`` and exit with status 2.
"""

from __future__ import annotations

import argparse
import importlib
import pkgutil
import sys
import warnings

import pdr.cli
from pdr.errors import PdrError


def _subcommand_names() -> list[str]:
    names = (m.name for m in pkgutil.iter_modules(pdr.cli.__path__))
    return sorted(n[4:] for n in names if n.startswith("cmd_"))


def build_parser(only: str | None = None) -> argparse.ArgumentParser:
    """The argument parser with every subcommand, or with just ``only`` (a faster start)."""
    parser = argparse.ArgumentParser(
        prog="pdr", description="Pedestrian dead reckoning for foot-mounted IMU arrays."
    )
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for name in [only] if only else _subcommand_names():
        mod = importlib.import_module(f"pdr.cli.cmd_{name}")
        p = sub.add_parser(name, help=mod.HELP, description=mod.HELP)
        mod.add_arguments(p)
        p.set_defaults(_run=mod.run)
    return parser


def _show_warning(message, category, filename, lineno, file=None, line=None):
    print(f"pdr: warning: {message}", file=sys.stderr)


def main(argv: list[str] | None = None) -> int:
    """Run the ``pdr`` command line; returns the exit status."""
    argv = sys.argv[1:] if argv is None else list(argv)
    first = next((a for a in argv if not a.startswith("-")), None)
    only = first if first in _subcommand_names() else None
    args = build_parser(only).parse_args(argv)
    with warnings.catch_warnings():
        warnings.showwarning = _show_warning
        try:
            return int(args._run(args) or 0)
        except PdrError as e:
            print(f"pdr: error: {e}", file=sys.stderr)
            return 2


if __name__ == "__main__":
    sys.exit(main())
