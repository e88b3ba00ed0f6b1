"""``pdr convert SOURCE FILE OUT_DIR``: convert a public dataset's file into a walk directory."""

from __future__ import annotations

import argparse

from pdr.data.atomic import check_output_dir, refuse_overwriting
from pdr.data.io import walk_files, write_walk
from pdr.data.pyshoe import read_pyshoe_mat

HELP = "convert a public dataset's recording into a walk directory (pyshoe .mat)"
READERS = {"pyshoe": read_pyshoe_mat}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add SOURCE (the dataset), FILE, OUT_DIR and ``--format``."""
    parser.add_argument(
        "source",
        choices=sorted(READERS),
        help="the dataset: pyshoe = a University of Toronto / pyshoe processed trial .mat",
    )
    parser.add_argument("file", metavar="FILE", help="the recording, e.g. 2017-11-22-11-22-03.mat")
    parser.add_argument(
        "out",
        metavar="OUT_DIR",
        help="walk directory to write (files of an existing walk are replaced)",
    )
    parser.add_argument(
        "--format",
        choices=("csv", "parquet"),
        default="csv",
        help="table format: imu.csv (default) or imu.parquet",
    )


def run(args: argparse.Namespace) -> int:
    """Read the recording and write it as a walk."""
    check_output_dir(args.out)
    refuse_overwriting(walk_files(args.out), [args.file])
    walk = READERS[args.source](args.file)
    write_walk(walk, args.out, fmt=args.format)
    print(
        f"wrote {args.out}: {walk.n_samples} samples, {walk.duration:.2f} s, "
        f"{walk.n_sensors} sensor(s)"
    )
    return 0
