"""Benchmarks, and the process-memory helpers they share (Linux ``/proc``).

:mod:`~pdr.bench.blocktri_bench` (the linear solve), :mod:`~pdr.bench.smoother_bench` (the whole
smoother), :mod:`~pdr.bench.faults` (injected faults), :mod:`~pdr.bench.datasets` (the data sets),
:mod:`~pdr.bench.online_bench` (the fixed-lag smoother).
"""

from __future__ import annotations

import argparse

#: Sections of ``pdr bench`` (:mod:`~pdr.bench.smoother_bench`), and those run by default.
SECTIONS = ("solve", "cli", "smoother", "baselines", "array", "scaling", "batch", "long", "profile",
            "faults", "online")  # fmt: skip
DEFAULT_SECTIONS = ("cli", "smoother", "baselines", "array", "scaling", "batch")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """``pdr bench``'s ``--quick``, ``--json FILE``, ``--threads``, ``--only``, ``--device``.

    Here, not in the benchmark modules, so that ``pdr bench --help`` needs no torch.
    """
    parser.add_argument("--quick", action="store_true", help="a smoke run of about a minute")
    parser.add_argument("--json", metavar="FILE", help="also write the results as JSON")
    parser.add_argument("--threads", type=int, default=1,
                        help="torch threads (default 1, as the smoother)")  # fmt: skip
    parser.add_argument("--only", nargs="+", choices=SECTIONS, metavar="SECTION",
                        help=f"sections to run, of {', '.join(SECTIONS)} (default: "
                        f"{', '.join(DEFAULT_SECTIONS)})")  # fmt: skip
    parser.add_argument(
        "--device", default="cpu", help="torch device of the solve section (the smoother: CPU)"
    )


def rss_mib(field_name: str) -> float:
    """A field (``VmRSS``: resident size, ``VmHWM``: its peak) of ``/proc/self/status``, MiB."""
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith(field_name + ":"):
                return int(line.split()[1]) / 1024
    raise OSError(f"no {field_name} in /proc/self/status")


def reset_peak_rss() -> float:
    """Reset the peak resident size (``VmHWM``) to the current one; returns the current, MiB."""
    with open("/proc/self/clear_refs", "w") as f:
        f.write("5")
    return rss_mib("VmRSS")


def peak_rss_since(base: float) -> float:
    """Peak resident size above ``base`` (from :func:`reset_peak_rss`), MiB."""
    return rss_mib("VmHWM") - base
