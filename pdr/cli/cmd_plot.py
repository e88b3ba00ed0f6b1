"""``pdr plot WALK DIR``: figures of ``DIR/trajectory.csv`` against the walk's reference."""

from __future__ import annotations

import argparse
import warnings

from pdr.cli.cmd_evaluate import add_align_argument, check_outputs, load_estimate

FIGURES = ("trajectory.png", "errors.png", "biases.png")  # what plot_all may write
HELP = "plot DIR/trajectory.csv vs the walk's reference: trajectory, errors, biases (PNG in DIR)"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add WALK, DIR and ``--align``."""
    parser.add_argument("walk", metavar="WALK", help="walk directory (imu.csv, array.json)")
    parser.add_argument("dir", metavar="DIR", help="folder holding the estimate's trajectory.csv")
    add_align_argument(parser)


def run(args: argparse.Namespace) -> int:
    """Write ``trajectory.png``, ``errors.png`` and ``biases.png`` where they apply; print paths."""
    from pdr.plots import plot_all  # matplotlib (the plot extra) when plotting

    check_outputs(args.walk, args.dir, FIGURES)
    walk, traj = load_estimate(args.walk, args.dir)
    paths = plot_all(walk, traj, args.dir, args.align)
    names = {p.name for p in paths}
    if "errors.png" not in names:
        warnings.warn(
            f"{walk.name} has no reference positions: errors.png not written", stacklevel=2
        )
    if "biases.png" not in names:
        warnings.warn("the trajectory has no bias columns: biases.png not written", stacklevel=2)
    for p in paths:
        print(p)
    return 0
