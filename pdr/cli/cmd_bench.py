"""``pdr bench``: time the smoother, its baselines, scaling, batching, memory and the solve.

The sections, the printed lines and the JSON schema of ``--json FILE`` (``pdr-bench/2``) are
documented in :mod:`pdr.bench.smoother_bench`; the linear-solve section in
:mod:`pdr.bench.blocktri_bench`, the fault-injection section (``--only faults``) in
:mod:`pdr.bench.faults` and ``docs/faults.md``.
"""

from __future__ import annotations

import argparse

HELP = "benchmark the smoother (convergence, baselines, scaling, batching, memory, solve, faults)"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add ``--quick``, ``--json FILE``, ``--threads``, ``--only`` and ``--device``."""
    from pdr.bench import add_arguments as bench_arguments

    bench_arguments(parser)


def run(args: argparse.Namespace) -> int:
    """Run the benchmark; prints one line per case and the targets."""
    from pdr.bench import smoother_bench

    return smoother_bench.main(args)
