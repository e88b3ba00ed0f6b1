"""``pdr bench``: time the block-tridiagonal solve of the smoother against SuperLU.

The cases, the printed table and the JSON schema of ``--json FILE`` are documented in
:mod:`pdr.bench.blocktri_bench`.
"""

from __future__ import annotations

import argparse

from pdr.bench import blocktri_bench

HELP = "benchmark the smoother's block-tridiagonal solve against scipy's SuperLU"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add ``--quick``, ``--json FILE``, ``--threads`` and ``--device``."""
    blocktri_bench.add_arguments(parser)


def run(args: argparse.Namespace) -> int:
    """Run the benchmark; prints one line per case."""
    return blocktri_bench.main(args)
