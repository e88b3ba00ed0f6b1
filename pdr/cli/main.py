"""Entry point of the ``pdr`` command.

Every module ``pdr/cli/cmd_<name>.py`` is a subcommand: it defines ``HELP`` (one line),
``add_arguments(parser)`` and ``run(args) -> int``. Exit statuses (``docs/cli.md``): 0 done,
every walk converged; 2 bad input or usage (:class:`pdr.errors.PdrError`, which includes an
output that cannot be written, and an ``OSError`` naming a file), printed as
``pdr: error: ...``, and a command that needs an optional extra that is not installed
(:mod:`pdr.extras`: ``pdr: error: pdr smooth needs torch, in the 'smooth' extra: pip install
'pdr[smooth]'``); 3 results written but a walk did not converge (the subcommand returns it);
1 anything else, with the traceback.
"""

from __future__ import annotations

import argparse
import importlib
import pkgutil
import sys
import warnings

import pdr.cli
from pdr.errors import PdrError
from pdr.extras import install_hint, missing_extra


def _subcommand_names() -> list[str]:
    names = (m.name for m in pkgutil.iter_modules(pdr.cli.__path__))
    return sorted(n[4:] for n in names if n.startswith("cmd_"))


EPILOG = (
    "exit status: 0 done (every walk converged), 2 bad input or usage (nothing computed) or a "
    "missing extra, 3 results written but a walk did not converge, 1 internal error; see "
    "docs/cli.md"
)


def build_parser(only: str | None = None, arguments: bool = True) -> argparse.ArgumentParser:
    """The argument parser with every subcommand, or with just ``only`` (a faster start).

    ``arguments=False`` leaves the subcommands' own options out (enough for ``pdr --help``,
    which then imports no subcommand's dependencies).
    """
    parser = argparse.ArgumentParser(
        prog="pdr",
        description="Pedestrian dead reckoning for foot-mounted IMU arrays.",
        epilog=EPILOG,
    )
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for name in [only] if only else _subcommand_names():
        mod = importlib.import_module(f"pdr.cli.cmd_{name}")
        p = sub.add_parser(name, help=mod.HELP, description=mod.HELP, epilog=EPILOG)
        if arguments:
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
    try:
        args = build_parser(only, arguments=only is not None).parse_args(argv)
        with warnings.catch_warnings():
            warnings.showwarning = _show_warning
            return int(args._run(args) or 0)
    except PdrError as e:
        print(f"pdr: error: {e}", file=sys.stderr)
        return 2
    except ModuleNotFoundError as e:  # also pdr.extras.MissingExtraError
        module = missing_extra(e)
        if module is None:
            raise
        command = f"pdr {only}" if only else "pdr"
        print(f"pdr: error: {command} needs {install_hint(module)}", file=sys.stderr)
        return 2
    except OSError as e:
        if e.filename is None:
            raise
        print(f"pdr: error: {e.filename}: {e.strerror or e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
