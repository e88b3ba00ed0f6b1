"""``pdr evaluate WALK DIR``: metrics of ``DIR/trajectory.csv`` against the walk's reference."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from pdr.data.atomic import (
    MANIFEST,
    check_output_dir,
    check_unit,
    refuse_overwriting,
    write_text_atomic,
)
from pdr.data.trajectory import Trajectory
from pdr.data.walk import Walk
from pdr.errors import PdrError

HELP = "compare DIR/trajectory.csv with the walk's reference: print metrics, write metrics.json"
ALIGNMENTS = ("se2", "se3")  # pdr.metrics.ALIGNMENTS, here without importing torch


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add WALK, DIR, ``--align`` and ``--max-time-offset``."""
    parser.add_argument("walk", metavar="WALK", help="walk directory (imu.csv, array.json)")
    parser.add_argument("dir", metavar="DIR", help="folder holding the estimate's trajectory.csv")
    add_align_argument(parser)
    parser.add_argument(
        "--max-time-offset",
        type=float,
        default=0.0,
        metavar="S",
        help="also search the estimate's time shift within ±S seconds (default 0: none)",
    )


def add_align_argument(parser: argparse.ArgumentParser) -> None:
    """Add ``--align se2|se3``."""
    parser.add_argument(
        "--align",
        choices=ALIGNMENTS,
        default="se2",
        help="alignment to the reference: se2 = yaw + translation (default), se3 = rigid 3-D",
    )


def check_outputs(walk_dir: str, out_dir: str, names: tuple[str, ...]) -> None:
    """Refuse bad outputs ``out_dir/<names>`` or a broken estimate, before any work.

    Refused: outputs that cannot be written or that are inputs, and an estimate whose files do
    not match their ``manifest.json`` (an interrupted ``pdr smooth``).
    """
    from pdr.data.io import walk_files

    out = Path(out_dir)
    check_output_dir(out)
    refuse_overwriting([out / n for n in names], [*walk_files(walk_dir), out / "trajectory.csv"])
    if (out / MANIFEST).exists() and (problem := check_unit(out, ("trajectory.csv",))):
        raise PdrError(f"{out}: {problem}: outputs of an interrupted pdr smooth? Run it again")


def load_estimate(walk_dir: str, out_dir: str) -> tuple[Walk, Trajectory]:
    """The walk and ``out_dir/trajectory.csv``, checked to have the same samples."""
    from pdr.data.io import read_walk
    from pdr.data.results import T_TOL, read_trajectory

    walk = read_walk(walk_dir)
    path = Path(out_dir) / "trajectory.csv"
    traj = read_trajectory(path)
    if len(traj.t) != walk.n_samples:
        raise PdrError(f"{path}: {len(traj.t)} rows, the walk has {walk.n_samples} samples")
    dt = np.abs(traj.t - walk.t)
    if dt.max() > T_TOL:
        row = int(np.argmax(dt > T_TOL))
        raise PdrError(f"{path}, column 't', row {row + 1}: {traj.t[row]!r} is not the walk's time")
    return walk, traj


def _fmt(value) -> str:
    if isinstance(value, float):
        return f"{value:.6g}"
    if isinstance(value, list):
        return "[" + ", ".join(_fmt(v) for v in value) + "]"
    return "–" if value is None else str(value)


def run(args: argparse.Namespace) -> int:
    """Evaluate, print one ``key: value`` line per metric, write ``DIR/metrics.json``."""
    from pdr.metrics import evaluate

    if not args.max_time_offset >= 0:
        raise PdrError(f"--max-time-offset must be >= 0 s, got {args.max_time_offset}")
    check_outputs(args.walk, args.dir, ("metrics.json",))
    walk, traj = load_estimate(args.walk, args.dir)
    try:
        metrics = evaluate(walk, traj, args.align, args.max_time_offset)
    except ValueError as e:
        raise PdrError(f"{walk.name}: {e}") from None
    width = max(map(len, metrics))
    for key, value in metrics.items():
        print(f"{key + ':':<{width + 1}} {_fmt(value)}")
    out = Path(args.dir) / "metrics.json"
    write_text_atomic(out, json.dumps(metrics, indent=1) + "\n")
    print(f"wrote {out}")
    return 0
